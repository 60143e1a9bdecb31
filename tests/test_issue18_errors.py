"""Issue 18's numbered defects 3, 5, 6, 9, 10 and 12: each reproduced, each now one line with
the exit code of the table (README "Exit status"), or the output kept as it should be."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fitorobot_nav.app import cli
from fitorobot_nav.params import ConfigError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "bags" / "circle_vo-vc_gravel_6s.mcap"


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ---------------------------------------------------------------- 9: the environment

@pytest.mark.parametrize("value", ["-1", "233", "300", "abc"])
@pytest.mark.parametrize("command", ["launch", "run", "node"])
def test_bad_ros_domain_id_is_one_line_exit_2(value: str, command: str, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", value)
    argv = {"launch": ["launch", "--duration", "1", "--out", str(tmp_path / "o")],
            "run": ["run", "--transport", "dds", "--duration", "1", "--quiet", "--out", str(tmp_path / "o")],
            "node": ["node", "track_loops"]}[command]
    rc, _, err = _cli(argv, capsys)
    line = _one_line(err)
    assert rc == 2 and f"ROS_DOMAIN_ID={value}" in line.replace("'", "") and "0..232" in line, line
    assert not (tmp_path / "o").exists()


def test_transport_rclpy_without_ros2_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "rclpy", None)  # no ROS 2, even where the ros2 extra is installed
    rc, _, err = _cli(["run", "--transport", "rclpy", "--duration", "1", "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "needs ROS 2" in _one_line(err)
    from fitorobot_nav.runtime.rclpy_backend import _rclpy

    with pytest.raises(ConfigError, match="needs ROS 2"):  # the backend itself (node processes)
        _rclpy()


# ---------------------------------------------------------------- 5, 9, 12: --record

def test_record_path_is_checked_before_anything_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """Defect 5: a bad --record was found after the whole run, and the output thrown away;
    defect 9: `launch --record /proc/x.mcap` started six nodes first; defect 12: --record
    overwrote an existing bag silently."""
    out = tmp_path / "out"
    (tmp_path / "adir").mkdir()
    old = tmp_path / "old.mcap"
    old.write_bytes(b"an earlier bag")
    cases = [(["run", "--record", str(tmp_path / "adir")], "is a directory"),
             (["run", "--record", str(out)], "inside the output folder"),
             (["run", "--record", str(out / "x.mcap")], "inside the output folder"),
             (["run", "--record", str(old)], "--overwrite"),
             (["launch", "--record", "/proc/x.mcap"], "cannot write in /proc"),
             (["launch", "--transport", "inproc", "--record", str(old)], "--overwrite")]
    from fitorobot_nav.app import launch

    def never(*_a: object, **_k: object) -> None:
        raise AssertionError("the run started before --record was checked")

    # refused up front: nothing may be built or simulated (in process or as node processes)
    with monkeypatch.context() as m:
        for name in ("build_graph", "run", "run_processes"):
            m.setattr(launch, name, never)
        for argv, words in cases:
            rc, stdout, err = _cli([*argv, "--out", str(out), "--duration", "30"]
                                   + (["--quiet"] if argv[0] == "run" else []), capsys)
            assert rc == 2 and words in _one_line(err), (argv, err)
            assert "started" not in stdout + err and not out.exists(), argv
    assert old.read_bytes() == b"an earlier bag"
    rc, _, err = _cli(["run", "--duration", "1", "--quiet", "--out", str(out), "--record", str(old), "--overwrite",
                       "--localization", "wheel-odometry"], capsys)
    assert rc == 0, err
    assert old.read_bytes()[:8] == b"\x89MCAP0\r\n"


# ---------------------------------------------------------------- 3, 6, 12: output folders

def test_a_failed_run_never_replaces_a_complete_earlier_output(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """Defect 6: `run --transport dds` raised RuntimeError (a traceback, exit 1) on a dead node
    and deleted the node logs with the partial folder; defect 3: a partial run replaced a
    complete earlier summary. The supervisor's outcome is stubbed here (the real one is in
    tests/test_supervision.py and test_dds_launch.py): a failed run exits 1 with one line per
    reason, its summary and node logs are kept beside the complete output, not over it."""
    from fitorobot_nav.app import launch
    from fitorobot_nav.app.launcher import Outcome

    def failed(plan: Any, **kw: Any) -> tuple[Outcome, None]:
        plan.work_dir.mkdir(parents=True)
        (plan.work_dir / "controller.log").write_text("the controller's last words\n")
        return Outcome(status="failed", reasons=["node 'controller' died (exit code -9) at t = 3.70 s"],
                       sim_time_s=5.2), None

    monkeypatch.setattr(launch, "run_processes", failed)
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"status": "ok", "sim_time_s": 10.0}))
    from fitorobot_nav.reporting.output import mark_as_ours

    mark_as_ours(out)  # an earlier run of ours
    for command in (["run", "--quiet"], ["launch"]):
        rc, stdout, err = _cli([*command, "--transport", "dds", "--duration", "10", "--out", str(out)], capsys)
        assert rc == 1 and "Traceback" not in err, err
        assert [ln for ln in err.splitlines() if "died" in ln] == [
            f"fitorobot-nav {command[0]}: failed: node 'controller' died (exit code -9) at t = 3.70 s"]
        assert json.loads((out / "summary.json").read_text()) == {"status": "ok", "sim_time_s": 10.0}
        kept = tmp_path / "out.incomplete"
        s = json.loads((kept / "summary.json").read_text())
        assert s["status"] == "failed" and s["sim_time_s"] == 5.2 and "died" in s["status_reasons"][0]
        assert (kept / "nodes" / "controller.log").read_text() == "the controller's last words\n"
        assert str(kept) in stdout
    # no complete output there: the failed run's files go to --out itself
    fresh = tmp_path / "fresh"
    rc, _, _ = _cli(["launch", "--duration", "10", "--out", str(fresh)], capsys)
    assert rc == 1 and json.loads((fresh / "summary.json").read_text())["status"] == "failed"


def test_stale_partial_folders_of_killed_runs_are_cleaned_and_outputs_are_not_0700(tmp_path: Path) -> None:
    """Defect 12: kill -9 left `.partial-*` folders forever; output folders were 0700."""
    from fitorobot_nav.reporting.output import OutputFolder

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer runs
    stale = tmp_path / f".out.partial-{dead.pid}-abcd1234"
    live = tmp_path / f".out.partial-{os.getppid()}-efgh5678"  # a concurrent run's, still going
    for d in (stale, live):
        d.mkdir()
        (d / "summary.json").write_text("{}")
    with OutputFolder(tmp_path / "out") as out:
        assert not stale.exists() and live.exists()
        (out.path / "summary.json").write_text("{}")
        folder = out.commit()
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o777 & ~umask != 0o700


# ---------------------------------------------------------------- 9, 10: replay

def _rewrite(src: Path, dst: Path, edit: Any, metadata_edit: Any = None) -> None:
    """A copy of bag ``src`` as another tool might have written it: ``edit(topic, schema, data)``
    returns (schema class, data) or None to leave the message out."""
    from fitorobot_nav.bags import BagReader, BagWriter, ros2

    reader = BagReader(src).scan_head()
    meta = {k: dict(v) for k, v in reader.metadata.items()}
    if metadata_edit is not None:
        metadata_edit(meta)
    w = BagWriter(dst, profile="ros2", metadata=meta)
    channels: dict[str, int] = {}
    for m in reader.messages():
        got = edit(m.topic, m.schema_name, m.data)
        if got is None:
            continue
        cls, data = got
        if m.topic not in channels:
            name, enc, text = ros2.schema_of(cls)
            channels[m.topic] = w.add_channel(m.topic, name, enc, text, "cdr", {"offered_qos_profiles": ""})
        w.write(channels[m.topic], m.log_time_ns, m.publish_time_ns, data)
    w.close()



def test_replay_of_foreign_bags_says_what_is_wrong(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Defects 9 and 10: bags written by other tools gave tracebacks or exit 0 with nothing
    replayed. Now: no topic the localiser needs -> exit 2 before replaying; a wrong schema or
    undecodable CDR -> reported per topic as errors, exit 3; unusable metadata -> exit 2."""
    import fitorobot_msgs_py as fm

    def keep(topic: str, schema: str, data: bytes) -> tuple[type, bytes]:
        return fm.get_type(schema), data

    cases: dict[str, tuple[Any, Any, int, list[str]]] = {
        "no needed topic": (lambda t, s, d: keep(t, s, d) if t in ("/clock", "/cmd_vel") else None, None, 2,
                            ["none of the topics", "/joint_states"]),
        "wrong schema": (lambda t, s, d: (fm.Twist, d) if t == "/joint_states" else keep(t, s, d), None, 3,
                         ["on /joint_states could not be decoded", "expected 'sensor_msgs/msg/JointState'"]),
        "undecodable cdr": (lambda t, s, d: (fm.get_type(s), d[:12]) if t == "/groundcam/image_raw" else keep(t, s, d),
                            None, 3, ["messages on /groundcam/image_raw could not be decoded (not valid CDR)"]),
        "bad metadata": (keep, lambda meta: meta["fitorobot_nav"].update(parameters="{not json"), 2,
                         ["metadata cannot rebuild the recorded run"]),
        "no localiser parameters": (keep, lambda meta: meta["fitorobot_nav"].update(parameters="{}"), 2,
                                    ["missing key 'robot'"]),
    }
    for name, (edit, meta, code, words) in cases.items():
        bag = tmp_path / f"{name.replace(' ', '_')}.mcap"
        _rewrite(SHIPPED, bag, edit, meta)
        rc, _, err = _cli(["replay", str(bag), "--fast", "--quiet", "--out", str(tmp_path / "rp")], capsys)
        assert rc == code and "Traceback" not in err, (name, rc, err)
        for w in words:
            assert w in err, (name, w, err)
        if code == 2:
            _one_line(err)


def test_replay_rate_out_of_range_and_the_shipped_bags_reproduce_in_full(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Defect 9: `replay --rate 1e-300` gave a traceback; defect 10: the shipped square bag
    replayed 0 of its 1000 /slip (it lacked /radar/velocity) and exited 0. The check that now
    makes such a replay exit 3 is replay_problems; the bag is re-recorded."""
    from fitorobot_nav.app.replay import replay_problems

    for rate in ("1e-300", "0", "nan", "1e9"):
        rc, _, err = _cli(["replay", str(SHIPPED), "--rate", rate, "--quiet", "--out", str(tmp_path)], capsys)
        assert rc == 2 and "--rate" in _one_line(err) and "[0.001, 1000]" in err, (rate, err)
    square = ROOT / "bags" / "square_wheel-odometry_grass_20s.mcap"
    rc, _, err = _cli(["replay", str(square), "--fast", "--quiet", "--out", str(tmp_path / "sq")], capsys)
    assert rc == 0, err
    s = json.loads((tmp_path / "sq" / "summary.json").read_text())
    # /slip from the radar + gyro slip filter: one per 0.2 s window (99 in the 20 s bag)
    n = s["reproduction"]["slip"]["recorded"]
    assert s["reproduction"]["slip"]["replayed"] == n and n >= 90
    s["reproduction"]["slip"]["replayed"], s["replay"]["missing_topics"] = 0, ["/radar/velocity"]
    assert replay_problems(s) == [
        "the bag has no messages on /radar/velocity, which the replayed localiser (wheel-odometry) needs: "
        "its result is not a replay of wheel-odometry",
        f"/slip: replayed 0 of the {n} recorded messages (missing from the bag: /radar/velocity)"]


# ---------------------------------------------------------------- 9, 12: node

def test_node_parameter_files_help_and_section_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Defect 9: malformed YAML in --params-file gave a traceback; defect 12: a file whose
    section is another node's ran the node on its defaults; `node --help` failed."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("track_loops: {ros__parameters: {rate_hz: [1, }\n")
    rc, _, err = _cli(["node", "track_loops", "--params-file", str(bad)], capsys)
    assert rc == 2 and "is not valid YAML" in _one_line(err) and str(bad) in err
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({"planner": {"ros__parameters": {"rate_hz": 5.0}}}))
    rc, _, err = _cli(["node", "track_loops", "--params-file", str(other)], capsys)
    assert rc == 2 and "no section for node 'track_loops' (has: planner)" in _one_line(err)
    with pytest.raises(SystemExit) as exc:
        cli.main(["node", "--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and "usage: fitorobot-nav node" in out and "--params-file" in out


def test_node_on_sim_time_says_it_waits_for_the_clock(tmp_path: Path) -> None:
    """Defect 12: a node waited forever without a word for a /clock that never came."""
    from fitorobot_nav.app.launcher import CLOCK_WAIT_NOTICE_S
    from fitorobot_nav.runtime.dds import free_domain

    pfile = tmp_path / "p.yaml"
    pfile.write_text(yaml.safe_dump({"track_loops": {"ros__parameters": {"use_sim_time": True}}}))
    env = dict(os.environ, ROS_DOMAIN_ID=str(free_domain(100, 230)),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "node", "track_loops", "--params-file", str(pfile)],
                            env=env, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)  # type: ignore[union-attr]
    reader.start()
    limit = time.monotonic() + CLOCK_WAIT_NOTICE_S + 30
    while time.monotonic() < limit and not any("no /clock" in ln for ln in lines):
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    rc = proc.wait(timeout=20)
    reader.join(timeout=5)
    notice = [ln for ln in lines if "no /clock" in ln]
    assert notice and "use_sim_time" in notice[0] and "ROS_DOMAIN_ID=" in notice[0], lines
    assert rc == 0 and "Traceback" not in "".join(lines)


def test_controller_input_age_counts_from_the_node_start_not_the_epoch() -> None:
    """Defect 12: a node on the wall clock called a missing input '1797480009 s old'."""
    from fitorobot_nav.app.launch import RunOptions, build_graph, load_config
    from fitorobot_nav.nodes.registry import node_factory
    from fitorobot_nav.runtime.inproc import InProcTransport

    class WallClockNode:  # the in-process node seen through a wall clock (epoch seconds)
        def __init__(self, inner: Any) -> None:
            self._inner = inner

        def __getattr__(self, name: str) -> Any:
            return getattr(self._inner, name)

        def now(self) -> float:
            return 1.8e9 + self._inner.now()

    graph = build_graph(RunOptions(controller="fl"), load_config())
    spec = next(s for s in graph.nodes if s.kind == "controller")
    bus = InProcTransport(clock_rate_hz=0, echo_logs=False)
    node = WallClockNode(bus.create_node("controller", spec.parameters))
    node_factory("controller")(node)
    bus.spin_until(3.0)
    warns = [m for _, n, lvl, m in bus.logs if lvl == "warn" and "stale" in m]
    assert warns, bus.logs
    ages = [float(m.split(": ")[1].split(" s old")[0]) for m in warns]
    assert all(1.0 < a < 3.0 for a in ages), warns  # seconds since the node started


# ---------------------------------------------------------------- 9: sizes and counts

def _png_header(w: int, h: int) -> bytes:
    ihdr = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    chunk = b"IHDR" + ihdr
    idat = b"IDAT" + zlib.compress(b"\0" * 17)
    return (b"\x89PNG\r\n\x1a\n" + len(ihdr).to_bytes(4, "big") + chunk + zlib.crc32(chunk).to_bytes(4, "big")
            + (len(idat) - 4).to_bytes(4, "big") + idat + zlib.crc32(idat).to_bytes(4, "big")
            + b"\0\0\0\0IEND" + zlib.crc32(b"IEND").to_bytes(4, "big"))


def _jpeg_claiming(w: int, h: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.full((16, 16), 128, np.uint8))
    data = bytearray(buf.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = h.to_bytes(2, "big") + w.to_bytes(2, "big")
    return bytes(data)


@pytest.mark.parametrize("kind,w,h", [("png", 12000, 12000), ("png", 40000, 40000), ("jpg", 12000, 12000)])
def test_oversized_texture_is_refused_from_its_header(kind: str, w: int, h: int, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """Defect 9: a 12000 x 12000 texture took 7.4 GB then MemoryError, 40000 x 40000 a
    cv2.error. The files here only claim the size in their header: a decoder would fail or
    allocate, the header check refuses them first (exit 2, one line)."""
    import cv2

    from fitorobot_nav.core.sim import textures

    path = tmp_path / f"big.{kind}"
    path.write_bytes(_png_header(w, h) if kind == "png" else _jpeg_claiming(w, h))
    try:  # the size from the header alone (above twice Pillow's own limit it refuses to say)
        assert textures.image_size(str(path)) == (w, h)
    except ValueError as exc:
        assert w * h > 2 * 89_478_485 and "too large" in str(exc)

    def no_decoding(*a: Any, **k: Any) -> None:
        raise AssertionError("decoded")

    monkeypatch.setattr(cv2, "imread", no_decoding)
    with pytest.raises(ValueError, match=f"{w} x {h} px|too large"):
        textures.read_texture_image(str(path))
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"plant": {"ros__parameters": {"cameras": {"ground_texture_image": str(path)}}}}))
    rc, _, err = _cli(["run", "--config", str(cfg), "--duration", "1", "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and ("above the limit" in err or "too large" in err) and "Mpx" in _one_line(err)


def test_vo_speed_frames_zero_and_printed_paths_are_final(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Defect 9: `experiment vo-speed --frames 0` gave a traceback; defect 12: vo-speed and
    design.json gave `.partial-*` paths that no longer existed."""
    rc, _, err = _cli(["experiment", "vo-speed", "--frames", "0", "--out", str(tmp_path / "v")], capsys)
    assert rc == 2 and "--frames 0 out of range" in _one_line(err)
    rc, out, err = _cli(["experiment", "vo-speed", "--frames", "2", "--terrain", "gravel", "--speeds", "0.5",
                         "--quiet", "--out", str(tmp_path / "v")], capsys)
    assert rc == 0, err
    assert ".partial-" not in out + err and str(tmp_path / "v") in out
    rc, out, err = _cli(["design", "lmi", "--out", str(tmp_path / "d")], capsys)
    assert rc == 0, err
    design = json.loads((tmp_path / "d" / "design.json").read_text())
    assert ".partial-" not in json.dumps(design) + out and (tmp_path / "d" / design["figure"]).is_file()


def test_launch_degraded_exits_3_like_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """Defect 12: `launch` exited 0 on a degraded run where `run` exits 3."""
    from fitorobot_nav.app import launch

    cfg = launch.load_config()
    stale = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, rate_hz=0.1))  # as test_hardening
    monkeypatch.setattr(launch, "load_config", lambda *a, **k: stale)
    rc, _, err = _cli(["launch", "--transport", "inproc", "--duration", "12", "--out", str(tmp_path / "o")], capsys)
    assert rc == 3 and "run degraded" in err
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == "degraded"


def test_design_lmi_diagnosis_says_what_failed() -> None:
    """Defect 12: `design lmi` infeasible while its diagnosis listed every family "optimal"
    (the solver status of the problem *without* that family)."""
    from fitorobot_nav.app.experiments.design_lmi import explain_infeasibility

    fams = ["stability_4_19", "input_right_4_30", "input_left_4_31", "state_4_36", "psi_4_39"]
    all_ok = explain_infeasibility({"status": "infeasible", "feasibility_status": "infeasible",
                                    "drop_one": dict.fromkeys(fams, "optimal"), "culprits": fams,
                                    "culprit_pairs": [], "psi_scale_max": 0.5, "geometric_psi_in_e": True})
    assert "drop_one" not in all_ok and all(all_ok["feasible_without"].values())
    assert "feasible with any one of them left out" in all_ok["verdict"] and "0.5 x psi" in all_ok["verdict"]
    numeric = explain_infeasibility({"status": "solver_error", "feasibility_status": "optimal",
                                     "drop_one": dict.fromkeys(fams, "optimal"), "culprits": fams,
                                     "culprit_pairs": [], "psi_scale_max": 1.0, "geometric_psi_in_e": True})
    assert "minimisation of mu failed" in numeric["verdict"] and "not the constraints" in numeric["verdict"]
