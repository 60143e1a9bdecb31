"""Issue 10's reproductions: user errors exit 2 with a message naming the key(s), never
a traceback; stale inputs are detected and marked; summary.json never holds NaN; the
output folder only ever holds one complete run; Ctrl-C exits 130 and writes nothing."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fitorobot_nav.app import cli
from fitorobot_nav.app.launch import RunOptions, config_dir, load_config, run
from fitorobot_nav.reporting.output import MARKER, OutputFolder, json_safe, mark_as_ours, write_json

ROOT = Path(__file__).resolve().parents[1]


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.err


def _cfg(tmp_path: Path, text: str) -> str:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return str(p)


# (overlay YAML, words the message must contain)
BAD_CONFIGS = [
    ("controller:\n  ros__parameters:\n    period_s: 1.5\n", ["controller.period_s", "track_loops.timeout_s"]),
    ("plant:\n  ros__parameters:\n    sensor_rate_hz: 1000\n    plant:\n      dt: 0.1\n",
     ["plant.sensor_rate_hz", "plant.plant.dt"]),
    ("plant:\n  ros__parameters:\n    sensor_rate_hz: 30\n", ["plant.sensor_rate_hz", "plant.plant.dt", "nearest"]),
    ("planner:\n  ros__parameters:\n    rate_hz: 0.1\n", ["planner.rate_hz", "controller.input_timeout_s"]),
    ("plant:\n  ros__parameters:\n    cameras:\n      frame_period_s: 0.01\n    plant:\n      dt: 0.02\n"
     "    sensor_rate_hz: 50\n", ["plant.cameras.frame_period_s", "plant.plant.dt"]),
    ("lmi_controller:\n  ros__parameters:\n    slip_range: [.nan, 0.25]\n", ["lmi_controller.slip_range[0]", "finite"]),
    ("lmi_controller:\n  ros__parameters:\n    q_l: [.nan, 1, 0.1]\n", ["lmi_controller.q_l[0]", "finite"]),
    ("plant:\n  ros__parameters:\n    cameras:\n      ground_effects:\n        body_shadow_rect_m: [.nan, 0, 0.1, 0.1]\n",
     ["body_shadow_rect_m[0]", "finite"]),
    ("lmi_controller:\n  ros__parameters:\n    e_max: [.inf, 0.5]\n", ["lmi_controller.e_max[0]", "finite"]),
    ("robot: {ros__parameters: [1, 2]}\n", ["robot.ros__parameters", "mapping"]),
    ("robot: [1, 2]\n", ["section 'robot'"]),
    ("localiser:\n  ros__parameters:\n    vo:\n      ground_camera: {width: 4096, height: 4096}\n",
     ["localiser.vo.ground_camera", "texture period"]),
    ("localiser:\n  ros__parameters:\n    vo:\n      pan_camera: {height: 4000}\n",
     ["localiser.vo.pan_camera", "panorama"]),
]


@pytest.mark.parametrize(("text", "words"), BAD_CONFIGS, ids=[w[0] for _, w in BAD_CONFIGS])
def test_bad_configuration_exits_2_naming_the_keys(text: str, words: list[str], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _cli(["run", "--config", _cfg(tmp_path, text), "--duration", "0.5", "--quiet",
                    "--out", str(tmp_path / "out")], capsys)
    assert rc == 2, err
    assert err.startswith("fitorobot-nav: error: ") and "Traceback" not in err
    for w in words:
        assert w in err, err
    assert not (tmp_path / "out").exists()  # nothing written, not even an empty folder
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name]


def test_unreadable_config_files_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "adir").mkdir()
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00bad")
    for path, words in ((tmp_path / "adir", "is a directory"), (tmp_path / "bin.yaml", "not UTF-8"),
                        (tmp_path / "missing.yaml", "does not exist")):
        rc, err = _cli(["run", "--config", str(path), "--quiet", "--out", str(tmp_path / "o")], capsys)
        assert rc == 2 and words in err, err


@pytest.mark.parametrize(("edit", "key"), [
    (("v_r: 0.6", "v_r: .nan"), "segments[0].v_r"),
    (("accel: 0.5", "accel: .nan"), "scenario circle.accel"),
    (("accel: 0.5", "accel: 0.5\nstart_pose: [.nan, 0, 0]"), "scenario circle.start_pose[0]"),
    (("accel: 0.5", "accel: 0.5\nspeed: 3"), "unknown parameter 'scenario circle.speed'"),
    (("v_r: 0.6", "v_r: fast"), "segments[0].v_r"),
])
def test_scenario_files_are_validated(edit: tuple[str, str], key: str, tmp_path: Path,
                                      monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    cdir = tmp_path / "config"
    shutil.copytree(config_dir(), cdir)
    sc = cdir / "scenarios" / "circle.yaml"
    sc.write_text(sc.read_text().replace(*edit))
    monkeypatch.setenv("FITOROBOT_NAV_CONFIG_DIR", str(cdir))
    rc, err = _cli(["run", "--duration", "0.5", "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and key in err, err


def test_terrain_files_are_validated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    cdir = tmp_path / "config"
    shutil.copytree(config_dir(), cdir)
    t = cdir / "terrains" / "gravel.yaml"
    first_key = next(line.split(":")[0] for line in t.read_text().splitlines()
                     if line and not line.startswith("#") and ":" in line and line.split(":")[1].strip()[:1].isdigit())
    t.write_text(t.read_text().replace(f"{first_key}:", f"{first_key}: .nan #", 1))
    monkeypatch.setenv("FITOROBOT_NAV_CONFIG_DIR", str(cdir))
    rc, err = _cli(["run", "--duration", "0.5", "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and first_key in err and "finite" in err, err


@pytest.mark.parametrize(("argv", "words"), [
    (["run", "--duration", "0.01"], ["--duration 0.01", "evaluation.rate_hz"]),
    (["run", "--duration", "0"], ["--duration 0"]),
    (["run", "--initial-error", "0", "0", "100"], ["--initial-error 0 0 100 ", "90 deg"]),
    (["run", "--seed", "-1"], ["--seed -1"]),
    (["experiment", "ekm-vs-ckm", "--seed", "-1"], ["--seed -1"]),
    (["experiment", "ekm-vs-ckm", "--jobs", "0"], ["--jobs 0"]),
])
def test_bad_options_exit_2(argv: list[str], words: list[str], tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _cli([*argv, "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2, err
    for w in words:
        assert w in err, err


def test_out_is_checked_before_simulating(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import fitorobot_nav.app.launch as launch

    def no_sim(*a: object, **k: object) -> None:
        raise AssertionError("simulated although --out is unusable")

    monkeypatch.setattr(launch, "run", no_sim)
    f = tmp_path / "afile"
    f.write_text("x")
    rc, err = _cli(["run", "--quiet", "--out", str(f)], capsys)
    assert rc == 2 and "exists and is not a directory" in err, err
    rc, err = _cli(["run", "--quiet", "--out", str(f / "sub")], capsys)
    assert rc == 2 and "cannot write there" in err, err


def test_stale_reference_is_detected_counted_and_marks_the_run(tmp_path: Path) -> None:
    # the load-time check refuses planner.rate_hz 0.1; build the config past it to see what a
    # run with a stale reference reports (as any other cause of stale inputs would)
    cfg = load_config()
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, rate_hz=0.1))
    r = run(RunOptions(localization="ground-truth", duration=12.0), cfg=cfg)
    s = r.summary
    inp = s["inputs"]
    # reference published at t = 0 and 10 s; stale (> 1 s old) from 1 s to 10 s and after 11 s:
    # 9.35 of 12 s of ticks at Ts = 0.35 s -> about 26 of 34 ticks
    assert 20 <= inp["stale_ticks"]["reference"] <= 30, inp
    assert inp["stale_ticks"]["estimate"] == 0 and inp["idle_fraction"] > 0.5, inp
    assert s["status"] == "degraded" and "reference stale" in s["status_reasons"][0], s["status_reasons"]
    assert cli._run_status(s) == 3


def test_default_run_is_ok_and_counts_no_stale_inputs() -> None:
    # FL: a 3 s MPC run is all start transient, whose mismatch leaves W (degraded by the tube
    # certificate, issue 15; tests/test_signed_slip.py)
    s = run(RunOptions(localization="ground-truth", duration=3.0, controller="fl")).summary
    assert s["status"] == "ok" and s["status_reasons"] == []
    assert sum(s["inputs"]["stale_ticks"].values()) == 0 and s["inputs"]["controller_ticks"] == 8


def test_evaluation_drops_non_finite_messages() -> None:
    from fitorobot_msgs_py import Odometry
    from fitorobot_nav.core.models import RobotParams
    from fitorobot_nav.nodes.common import odometry_msg
    from fitorobot_nav.nodes.evaluation_node import EvaluationNode, EvaluationParams
    from fitorobot_nav.runtime.api import make_transport

    bus = make_transport("inproc")
    ev = EvaluationNode(bus.create_node("evaluation"), EvaluationParams(), RobotParams())
    pub = bus.create_node("src").create_publisher(Odometry, "/ground_truth/odom")
    pub.publish(odometry_msg(0.0, np.array([np.nan, 0.0, 0.0]), 0.0, 0.0))
    pub.publish(odometry_msg(0.0, np.array([1.0, 0.0, 0.0]), 0.0, 0.0))
    bus.spin_until(0.01)
    assert ev.rejected.count == 1
    assert len(ev._gt.ns) == 1  # only the finite message was kept


def test_summary_json_never_holds_nan(tmp_path: Path) -> None:
    data = {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64("nan"), "d": np.array([1.0, np.nan]),
            "e": (np.int64(3), np.bool_(True))}
    assert json_safe(data) == {"a": None, "b": [1.0, None], "c": None, "d": [1.0, None], "e": [3, True]}
    p = write_json(tmp_path / "s.json", data)
    assert "NaN" not in p.read_text() and json.loads(p.read_text())["a"] is None


def test_output_folder_replaces_whole_runs_and_discards_failed_ones(tmp_path: Path) -> None:
    target = tmp_path / "run"
    with OutputFolder(target) as out:
        (out.path / "old.txt").write_text("1")
        out.commit()
    with pytest.raises(RuntimeError), OutputFolder(target) as out:
        (out.path / "half.txt").write_text("2")
        raise RuntimeError("failed half-way")
    assert sorted(p.name for p in target.iterdir() if p.name != MARKER) == ["old.txt"]  # untouched by the failed run
    a, b = OutputFolder(target), OutputFolder(target)  # two concurrent runs into one folder
    (a.path / "a1").write_text("a")
    (b.path / "b1").write_text("b")
    (a.path / "a2").write_text("a")
    a.commit()
    (b.path / "b2").write_text("b")
    b.commit()
    assert sorted(p.name for p in target.iterdir() if p.name != MARKER) == ["b1", "b2"]  # one complete run, never mixed
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no temporary or set-aside folders left


def test_ctrl_c_exits_130_with_one_line_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("{}")  # the previous run (ours: the marker)
    mark_as_ours(out)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    p = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "run", "--quiet", "--localization", "ground-truth",
                          "--duration", "600", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=tmp_path,
                         # a shell without job control starts background jobs with SIGINT ignored,
                         # and the child would inherit that: give it the default disposition
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(4.0)
    p.send_signal(signal.SIGINT)  # one Ctrl-C is enough, also inside an OSQP solve (test_mpc.py)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines() == [f"fitorobot-nav: interrupted: nothing written; {out} left as it was"], err
    assert sorted(f.name for f in out.iterdir()) == [MARKER, "summary.json"] and (out / "summary.json").read_text() == "{}"
    assert [f.name for f in tmp_path.iterdir()] == ["run"]


def test_ctrl_c_during_start_up_still_exits_130(tmp_path: Path) -> None:
    # A Ctrl-C that lands in code run by exec of a string (the dataclass and message-checker
    # factories at start-up: 5 of 16 interrupts sent 0.3-0.65 s after start) was handled, but
    # CPython then ended a ``python -m`` process by SIGINT (status -2 to a parent, not 130).
    pkg = tmp_path / "ctrlc_at_start"
    pkg.mkdir()
    (pkg / "__main__.py").write_text(
        "from fitorobot_nav.app import cli\n"
        "def parser(*_):\n"
        "    exec('raise KeyboardInterrupt')  # as when the signal lands in a dataclass factory\n"
        "cli.build_parser = parser\n"
        "raise SystemExit(cli.main(['run']))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", pkg.name], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=120)
    assert p.returncode == 130, (p.returncode, p.stderr)
    assert p.stderr.strip().splitlines() == ["fitorobot-nav: interrupted: nothing written"], p.stderr


def test_ctrl_c_while_the_command_is_imported_is_one_line_and_130() -> None:
    # before cli.main's own handler exists (the first tens of ms after the interpreter's own
    # start-up), python -m fitorobot_nav printed a KeyboardInterrupt traceback
    code = ("import runpy, sys\n"
            "class Interrupt:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'fitorobot_nav.app.cli':\n"
            "            raise KeyboardInterrupt  # Ctrl-C while the command's module is imported\n"
            "sys.meta_path.insert(0, Interrupt())\n"
            "runpy.run_module('fitorobot_nav', run_name='__main__')\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 130, (p.returncode, p.stderr)
    assert p.stderr.strip().splitlines() == ["fitorobot-nav: interrupted: nothing written"], p.stderr


def test_sigterm_stops_an_experiment_and_its_workers_and_writes_nothing(tmp_path: Path) -> None:
    """SIGTERM to the command (a supervisor, `kill`, a closed session) ends it like Ctrl-C: exit
    143, one line, no temporary folder, and no worker process left (the default action killed
    the parent alone and left its spawn workers running, found after a `pkill`)."""
    out = tmp_path / "exp"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    p = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "experiment", "controllers", "--quiet", "--jobs", "2",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         cwd=tmp_path, start_new_session=True)  # its own process group: the workers join it
    time.sleep(8.0)  # the pool is up and running
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143, err
    assert err.strip().splitlines()[-1] == f"fitorobot-nav: terminated: nothing written; {out} left as it was", err
    assert [f.name for f in tmp_path.iterdir()] == []
    deadline = time.monotonic() + 30  # a guard, not a speed check: the workers are terminated, then reaped
    alive = True
    while alive and time.monotonic() < deadline:
        try:
            os.killpg(p.pid, 0)  # any process left in the command's group?
            time.sleep(0.2)
        except ProcessLookupError:
            alive = False
    assert not alive, "a worker process outlived the terminated experiment"


def test_design_lmi_infeasible_prints_the_diagnosis_and_leaves_no_stale_figure(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "design"
    out.mkdir()
    (out / "lmi_ellipsoid.png").write_bytes(b"old figure")
    mark_as_ours(out)  # an earlier design of ours
    # the book's common-S form: its diagnosis is quick (the default's 256-pair problem takes ~4 s a solve)
    cfg = _cfg(tmp_path, "lmi_controller:\n  ros__parameters:\n    e_max: [0.01, 0.01]\n    lyapunov: common\n"
                         "    slip_range: [0.0, 0.25]\n")
    rc, err = _cli(["design", "lmi", "--config", cfg, "--no-cache", "--out", str(out)], capsys)
    assert rc == 2, err
    assert "not solved" in err and "diagnosis" in err and "psi_scale_max" in err, err
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "design.json"]
    assert json.loads((out / "design.json").read_text())["status"] != "optimal"


def test_progress_bar_honours_its_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    import tqdm

    refreshes: list[float] = []

    class Bar:
        def __init__(self, *a: object, **k: object) -> None:
            self.n = 0.0

        def refresh(self) -> None:
            refreshes.append(self.n)

        def close(self) -> None:
            pass

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    update = cli._progress_bar("x", mininterval=3600.0)
    for k in range(1, 201):  # 200 calls (every 0.5 sim s of a 100 s run), all within a second
        update(0.5 * k, 100.0)
    assert refreshes == [0.5, 100.0]  # the first, then only the final one
