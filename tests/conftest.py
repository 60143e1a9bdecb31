import os

import matplotlib
from hypothesis import settings

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

# No per-example deadline (shared, noisy machines); on CI the examples are derived from
# the test itself (derandomize) so a submission's result does not depend on luck. Locally
# hypothesis keeps exploring new examples.
settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")

# DDS in the tests stays on lo, without multicast (runtime/discovery.py): the default is Jazzy's
# (multicast on the host's network). Tests of the default remove this in namespaces they make.
os.environ.setdefault("FITOROBOT_NAV_DISCOVERY", "loopback")


def count_colour(png, rgb, tol=0.15):
    """Pixels of a PNG within ``tol`` of the colour ``rgb`` (0-1): a figure's curves are there
    (a PNG that merely exists, or a blank one, has none)."""
    import matplotlib.image
    import numpy as np

    img = matplotlib.image.imread(str(png))[..., :3]
    return int(np.sum(np.all(np.abs(img - np.asarray(rgb, dtype=float)) < tol, axis=-1)))


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def default_run():
    """The default `fitorobot-nav run` (circle, MPC, gravel, seed 0) in process, once per session,
    with the tube certificate's steps by time (fitorobot_nav.app.doc_figures.measure): the
    docs' default-run figures are checked against it, and the issue targets too."""
    from fitorobot_nav.app.doc_figures import measure
    from fitorobot_nav.app.launch import RunOptions

    return measure(RunOptions())
