"""The versions of the numerical packages a run used, for summary.json (`versions`): a run's
figures depend on them (BLAS, solvers, OpenCV's matchers), and requirements.lock pins them."""

from __future__ import annotations

from importlib import metadata

#: distributions whose versions can move a run's figures
NUMERICAL = ("numpy", "scipy", "cvxpy", "clarabel", "osqp", "opencv-python-headless", "cyclonedds")


def numerical_versions() -> dict[str, str | None]:
    """{distribution: version} (None where it is not installed)."""
    out: dict[str, str | None] = {}
    for name in NUMERICAL:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
