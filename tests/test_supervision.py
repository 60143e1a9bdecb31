"""Issue 18: supervision of multi-process runs and the output that survives failures.

Quick tests here (bookkeeping, the plant's motor-driver watchdog in process, output folders,
--record checks); the multi-process checks (SIGSTOP, kill -9, a rogue second plant) are at
the end, one short launch each.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from fitorobot_msgs_py import JointState, Odometry
from fitorobot_nav.reporting.output import MARKER, mark_as_ours
from fitorobot_nav.runtime.supervision import Liveness, WriterWatch, describe_duplicates

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- liveness and writers

def test_liveness_names_a_silent_node_once_after_its_lease() -> None:
    live = Liveness(("a", "b"), lease_s=1.0)
    assert live.period_s == 0.25
    live.start(0.0)
    for k in range(1, 9):  # a beats every 0.25 s until t = 2; b stops after t = 0.5
        t = 0.25 * k
        live.beat("a", t)
        if t <= 0.5:
            live.beat("b", t)
    assert live.check(1.4) == []  # b silent 0.9 s: within its lease
    hung = live.check(1.6)
    assert [n for n, _ in hung] == ["b"] and hung[0][1] == pytest.approx(1.1)
    assert live.check(5.0, exclude=["a"]) == []  # b reported once; a excluded (e.g. already dead)
    assert live.max_silence["a"] == pytest.approx(0.25)


def test_liveness_refuses_a_non_positive_lease() -> None:
    with pytest.raises(ValueError):
        Liveness(("a",), lease_s=0.0)


def _pub(topic: str, gid: str, part: str, valid: bool = True) -> SimpleNamespace:
    return SimpleNamespace(key=uuid.UUID(gid), participant_key=uuid.UUID(part), topic_name=topic,
                           sample_info=SimpleNamespace(valid_data=valid))


def test_writer_watch_reports_a_second_writer_by_gid_and_forgets_disposed_ones() -> None:
    g1, g2, g3 = (f"00000000-0000-0000-0000-00000000000{k}" for k in (1, 2, 3))
    p1, p2 = "11111111-0000-0000-0000-000000000000", "22222222-0000-0000-0000-000000000000"
    w = WriterWatch()
    w.update([_pub("rt/cmd_vel", g1, p1), _pub("rt/node_status", g2, p1), _pub("rt/node_status", g3, p2)])
    assert w.duplicates() == {}  # /node_status has many writers by design
    w.update([_pub("rt/cmd_vel", g2, p2)])
    dups = w.duplicates()
    assert list(dups) == ["/cmd_vel"] and {x.gid for x in dups["/cmd_vel"]} == {g1, g2}
    line = describe_duplicates(dups)
    assert g1 in line and g2 in line and p2 in line and "\n" not in line
    assert w.duplicates() == {}  # reported once
    w2 = WriterWatch()
    w2.update([_pub("rt/odom", g1, p1), _pub("rt/odom", g2, p2), _pub(None, g2, p2, valid=False)])
    assert w2.duplicates() == {}  # the second writer left before the check


# ---------------------------------------------------------------- the plant's motor drivers

def test_plant_brakes_on_a_stale_track_effort_within_the_timeout() -> None:
    """Defect 1 (the plant drove on at 0.55 m/s on the last effort of a stopped track-loops
    node): with the watchdog the drivers brake at the timeout and the robot stops."""
    from fitorobot_nav.app.launch import RunOptions, build_graph, load_config
    from fitorobot_nav.nodes.common import joint_state_msg, twist_of
    from fitorobot_nav.nodes.registry import node_factory
    from fitorobot_nav.runtime.inproc import InProcTransport

    cfg = load_config()
    graph = build_graph(RunOptions(localization="wheel-odometry"), cfg)
    spec = next(s for s in graph.nodes if s.kind == "plant")
    assert spec.parameters["effort_timeout_s"] == cfg.track_loops.timeout_s == 1.0
    bus = InProcTransport(clock_rate_hz=0, echo_logs=False)
    plant = node_factory("plant")(bus.create_node("plant", spec.parameters))
    src = bus.create_node("frozen_loops")
    pub = src.create_publisher(JointState, "/track_effort")
    src.create_timer(0.02, lambda: pub.publish(joint_state_msg(src.now(), None, None, np.array([0.6, 0.6])))
                     if src.now() < 3.0 else None)  # the track loops stop publishing at t = 3 s
    speeds: list[tuple[float, float]] = []
    rec = bus.create_node("rec")
    rec.create_subscription(Odometry, "/ground_truth/odom", lambda m: speeds.append((rec.now(), twist_of(m)[0])))
    bus.spin_until(6.0)
    assert plant.effort_timeouts == 1
    before = [v for t, v in speeds if 2.5 < t < 3.0]
    assert min(before) > 0.3  # driving (about 0.55 m/s at effort 0.6)
    coast = [v for t, v in speeds if 3.0 < t <= 4.0]
    assert min(coast) > 0.3  # within the timeout: the last effort still holds
    # braking from t = 4.0 (timeout 1.0 s): tau 0.25 s, so below 0.05 m/s about 0.6 s later
    # (measured 0.62 s); the bound: within 2 s of the stop
    stopped = next(t for t, v in speeds if t > 3.0 and abs(v) < 0.05)
    assert stopped <= 3.0 + 2.0, stopped
    assert max(abs(v) for t, v in speeds if t > 5.0) < 0.05


# ---------------------------------------------------------------- multi-process (DDS)

class _Launch:
    """``fitorobot-nav launch --transport dds`` in a subprocess on a free domain, its lines
    collected with their wall times."""

    def __init__(self, tmp: Path, duration: float, *extra: str) -> None:
        from fitorobot_nav.runtime.dds import free_domain

        self.domain = free_domain(100, 230)
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain),
                        PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.env.pop("CYCLONEDDS_URI", None)
        self.out = tmp / "out"
        self.proc = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "launch", "--duration", str(duration),
                                      "--out", str(self.out), *extra], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, env=self.env, cwd=ROOT)
        self.lines: list[tuple[float, str]] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in iter(self.proc.stdout.readline, b""):
            self.lines.append((time.monotonic(), raw.decode("utf-8", "replace").rstrip()))

    def wait_for(self, pattern: str, timeout: float = 180.0) -> tuple[float, re.Match[str]]:
        limit = time.monotonic() + timeout
        while time.monotonic() < limit:
            for t, line in list(self.lines):
                m = re.search(pattern, line)
                if m:
                    return t, m
            if self.proc.poll() is not None and not self.reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"{pattern!r} not seen:\n" + self.text()[-3000:])

    def pid(self, node: str) -> int:
        return int(self.wait_for(rf"started {node} \(\w+\), pid (\d+)")[1].group(1))

    def finish(self, timeout: float = 120.0) -> int:
        try:
            rc = self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        self.reader.join(timeout=5)
        return rc

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)


def test_sigstop_of_a_node_is_named_within_two_leases_the_robot_brakes_and_the_run_fails(tmp_path: Path) -> None:
    """Defects 1, 2 and 4: SIGSTOP of the track loops during launch --transport dds. Before:
    the plant drove on at 0.55 m/s, exit 0, status ok, the bag renamed complete. Now: the
    node is named within 2 x lease (lease 1 s; measured 1.0-1.1 s for each of the six
    nodes), the plant's drivers brake (speed < 0.05 m/s 1.4-1.7 s after the stop), exit 1,
    summary status failed with the node named and the clock's true time, the bag kept as
    .part, and replay reads it to the stop and says it is incomplete (exit 3)."""
    bag = tmp_path / "run.mcap"
    launch = _Launch(tmp_path, 12.0, "--record", str(bag))
    try:
        pid = launch.pid("track_loops")
        launch.wait_for(r"all 6 nodes up")
        time.sleep(1.5)
        t_stop = time.monotonic()
        os.kill(pid, signal.SIGSTOP)
        t_named, m = launch.wait_for(r"node 'track_loops' hung: no heartbeat for ([\d.]+) s \(lease 1 s\) at t = ([\d.]+) s")
        rc = launch.finish()
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except (ProcessLookupError, UnboundLocalError):
            pass
    assert t_named - t_stop < 2.0, t_named - t_stop  # 2 x the default lease, at rate 1
    assert rc == 1, launch.text()[-2000:]
    sim_stop = float(m.group(2)) - float(m.group(1))  # the last beat: at most one period before the stop
    summary = json.loads((launch.out / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert any("track_loops" in r for r in summary["status_reasons"])
    assert 12.0 - summary["sim_time_s"] > 3.0  # the true time the clock reached, not the planned 12 s
    rows = (launch.out / "trajectory.csv").read_text().splitlines()
    head = rows[0].split(",")
    t_col, v_col = head.index("t"), head.index("v_x_true")
    table = [(float(r.split(",")[t_col]), float(r.split(",")[v_col])) for r in rows[1:]]
    stopped = next(t for t, v in table if t > sim_stop and abs(v) < 0.05)
    assert stopped - sim_stop <= 2.0 + 0.25, (sim_stop, stopped)  # + one heartbeat period of uncertainty
    assert not bag.exists() and (tmp_path / "run.mcap.part").is_file()
    rp = subprocess.run([sys.executable, "-m", "fitorobot_nav", "replay", str(tmp_path / "run.mcap.part"), "--fast",
                         "--quiet", "--out", str(tmp_path / "replay")], capture_output=True, text=True,
                        env=launch.env, cwd=ROOT, timeout=120)
    assert rp.returncode == 3, rp.stderr
    assert "incomplete" in rp.stderr and ".part" in rp.stderr
    rsum = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert rsum["bag"]["last_log_time_s"] == pytest.approx(summary["sim_time_s"], abs=0.1)


def test_a_second_plant_on_the_domain_is_reported_by_gid_and_fails_the_run(tmp_path: Path) -> None:
    """Defect 7: a second plant under another name joined a live run unnoticed (37 m in 10 s,
    exit 0). Now DDS publication matching sees two writers on the plant's topics."""
    launch = _Launch(tmp_path, 40.0)
    rogue = None
    try:
        launch.wait_for(r"all 6 nodes up")
        params = yaml.safe_load((launch.out.parent / next(p.name for p in launch.out.parent.iterdir()
                                                           if ".partial-" in p.name) / "nodes" / "plant.yaml").read_text())
        rogue_file = tmp_path / "rogue.yaml"
        rogue_file.write_text(yaml.safe_dump({"plant_rogue": params["plant"]}))
        rogue = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "node", "plant", "--name", "plant_rogue",
                                  "--params-file", str(rogue_file)], env=launch.env, cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _, m = launch.wait_for(r"second writer on a single-writer topic: (.*)", timeout=90)
        rc = launch.finish()
    finally:
        if rogue is not None:
            rogue.send_signal(signal.SIGINT)
            try:
                rogue.wait(timeout=20)
            except subprocess.TimeoutExpired:
                rogue.kill()
                rogue.wait()
    assert re.search(r"/\S+ has 2 writers: gid [0-9a-f-]{36} \(participant [0-9a-f-]{36}\), gid [0-9a-f-]{36}",
                     m.group(1)), m.group(1)
    assert rc == 1
    summary = json.loads((launch.out / "summary.json").read_text())
    assert summary["status"] == "failed" and any("second writer" in r for r in summary["status_reasons"])


def test_ctrl_c_on_launch_keeps_a_complete_earlier_output_and_the_part_bag(tmp_path: Path) -> None:
    """Defect 3: Ctrl-C on `launch` replaced a complete earlier summary.json with the partial
    run, marked ok. Now: exit 130, the earlier output untouched, the partial run beside it
    (status interrupted, its node logs), the bag kept as .part; no traceback."""
    out = tmp_path / "out"
    out.mkdir()
    earlier = json.dumps({"status": "ok", "sim_time_s": 30.0})
    (out / "summary.json").write_text(earlier)
    mark_as_ours(out)  # an earlier run of ours
    bag = tmp_path / "run.mcap"
    launch = _Launch(tmp_path, 30.0, "--record", str(bag))
    launch.wait_for(r"all 6 nodes up")
    time.sleep(1.0)
    launch.proc.send_signal(signal.SIGINT)
    rc = launch.finish()
    text = launch.text()
    assert rc == 130 and "Traceback" not in text, text[-3000:]
    assert (out / "summary.json").read_text() == earlier and sorted(p.name for p in out.iterdir()) == [MARKER, "summary.json"]
    kept = tmp_path / "out.incomplete"
    s = json.loads((kept / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["sim_time_s"] < 10.0
    assert (kept / "nodes" / "controller.log").is_file()
    assert not bag.exists() and (tmp_path / "run.mcap.part").is_file()


def test_ctrl_c_while_the_nodes_start_gives_no_tracebacks(tmp_path: Path) -> None:
    """Defect 12: ~100 lines of KeyboardInterrupt tracebacks when a launch stopped during its
    nodes' start-up (a second launch on a busy domain; Ctrl-C): SIGINT reached node processes
    inside their imports. Nodes that have not reported get SIGTERM instead."""
    launch = _Launch(tmp_path, 30.0)
    launch.wait_for(r"started evaluation")
    time.sleep(0.3)  # the nodes are importing
    launch.proc.send_signal(signal.SIGINT)
    rc = launch.finish()
    text = launch.text()
    assert rc == 130 and "interrupted (Ctrl-C) during start-up" in text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    assert len(text.splitlines()) < 40, text
