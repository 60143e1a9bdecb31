"""A mixed launch: the plant and the controller on rclpy (Fast DDS), the other nodes on our Cyclone
DDS backend, in a network namespace this test makes (lo with multicast: one host, Jazzy's default
discovery on both sides). The run completes with a summary whose tracking is the closed loop's
(the controller's commands reached the plant through Fast DDS <-> Cyclone)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rclpy_support import need_rclpy
from test_jazzy_discovery import _default_env
from test_ros_network import Namespaces, _netns_or_skip

ROOT = Path(__file__).resolve().parents[1]


def test_mixed_launch_rclpy_and_dds_nodes_run_the_scenario(tmp_path: Path) -> None:
    need_rclpy()
    _netns_or_skip()
    from fitorobot_nav.runtime.ros2_msgs import ensure_messages

    ensure_messages()  # fitorobot_msgs for the rclpy nodes, on the environment they inherit
    nss = Namespaces("mx", 1, lo_multicast=True)
    env = _default_env(FITOROBOT_NAV_NODE_TRANSPORTS="plant=rclpy,controller=rclpy")
    try:
        r = subprocess.run(["ip", "netns", "exec", nss.names[0], sys.executable, "-m", "fitorobot_nav", "launch",
                            "--transport", "dds", "--duration", "8", "--lease", "5", "--out", str(tmp_path / "run")],
                           capture_output=True, text=True, env=env, cwd=ROOT, timeout=400)
    finally:
        nss.close()
    log = r.stdout + r.stderr
    nodes = tmp_path / "run" / "nodes"
    # a node slow to stop leaves its threads' stacks in its log (the launcher's STOP_DUMP_MARGIN_S)
    tails = {p.name: p.read_text(errors="replace")[-2500:] for p in sorted(nodes.glob("*.log"))} if nodes.is_dir() else {}
    # a finished run: 0 ok, 3 degraded (the tube certificate), 4 timed out (8 s end before the goal)
    assert r.returncode in (0, 3, 4), (log[-4000:], tails)
    assert "node plant (plant) up on rclpy" in log and "node controller (controller) up on rclpy" in log, log[-4000:]
    assert "node localiser (localiser) up on dds" in log
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    # measured (8 s of the default run, merged main of 22 Dec 07:10): 4.3 m driven, mean |e_y| 0.25 m
    # (the all-dds launch: 4.5 m, 0.10 m); a loop that does not close drives nowhere
    assert s["distance_m"] > 2.0 and s["tracking"]["mean_abs_ey_m"] < 0.75, (s["distance_m"], s["tracking"])
    assert s["inputs"]["stale_ticks"]["estimate"] == 0, s["inputs"]  # the estimate (dds) reached the controller (rclpy)
