"""The run's figures: drawn by forked helpers (one per figure), or here when a helper is gone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import count_colour

from fitorobot_nav.reporting import figure_worker
from fitorobot_nav.reporting.figure_worker import BackgroundFigures


def _table(n: int = 200) -> dict[str, np.ndarray]:
    t = np.linspace(0.0, 10.0, n)
    cols = {"t": t, "x_ref": np.cos(t), "y_ref": np.sin(t), "x_true": 1.02 * np.cos(t), "y_true": 1.02 * np.sin(t),
            "x_est": np.cos(t), "y_est": 1.01 * np.sin(t), "e_x": 0.01 * t, "e_y": -0.01 * t, "e_th": 0.001 * t}
    for side in ("r", "l"):
        cols |= {f"v_{side}_ref": 0.5 + 0 * t, f"v_{side}_cmd": 0.55 + 0 * t, f"v_{side}_meas": 0.52 + 0 * t}
    return cols


def test_names_and_groups_are_the_plot_modules():
    from fitorobot_nav.reporting.plots import RUN_FIGURES

    assert figure_worker.FIGURE_NAMES == tuple(RUN_FIGURES)
    assert sorted(n for g in figure_worker.GROUPS for n in g) == sorted(RUN_FIGURES)


def test_the_parent_never_imports_matplotlib():
    # the point of the helpers: a run's own process does not pay matplotlib's import
    import inspect

    code = ("import sys, numpy as np; from pathlib import Path; import tempfile\n"
            + inspect.getsource(_table) +
            "from fitorobot_nav.reporting.figure_worker import BackgroundFigures\n"
            "d = tempfile.mkdtemp()\n"
            "with BackgroundFigures() as f: paths = f.draw(_table(), Path(d), 't')\n"
            "print(sorted(p.name for p in paths), 'matplotlib' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['errors.png', 'track_speeds.png', 'trajectory.png'] False"


def test_helpers_draw_every_figure_in_order(tmp_path):
    with BackgroundFigures() as figs:
        paths = figs.draw(_table(), tmp_path, "circle")
    assert [p.name for p in paths] == list(figure_worker.FIGURE_NAMES)
    # each shows its curves (the same colours as test_cli's contract)
    for png, colour in (("trajectory.png", (0.0, 0.0, 1.0)), ("errors.png", (0.12, 0.47, 0.71)),
                        ("track_speeds.png", (1.0, 0.0, 0.0))):
        assert count_colour(tmp_path / png, colour) > 200, png


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the helpers need fork")
def test_a_dead_helper_means_its_figures_are_drawn_here(tmp_path):
    figs = BackgroundFigures()
    try:
        time.sleep(0.1)
        os.kill(figs._proc.pid, signal.SIGKILL)  # the first helper, before it forked the second
        figs._proc.join(5)
        paths = figs.draw(_table(), tmp_path, "circle")
    finally:
        figs.close()
    assert sorted(p.name for p in paths) == sorted(figure_worker.FIGURE_NAMES)
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_a_failing_figure_is_an_error_not_a_missing_file(tmp_path):
    table = _table()
    del table["e_th"]  # errors.png needs it
    with BackgroundFigures() as figs, pytest.raises(RuntimeError, match="drawing the figures failed: KeyError"):
        figs.draw(table, tmp_path, "circle")


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the helpers need fork")
def test_no_helper_outlives_a_run_that_draws_nothing():
    # a run that fails or is interrupted closes the helpers without figures: all end (the
    # further ones are the first one's children, so the parent cannot wait for them: they must see EOF)
    code = ("import time, os\n"
            "from fitorobot_nav.reporting.figure_worker import BackgroundFigures\n"
            "f = BackgroundFigures(); time.sleep(2.0); f.close(); print('closed', flush=True)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # communicate() returns only when every process holding the pipes (the helpers too) is gone
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0 and out.strip() == "closed", err
