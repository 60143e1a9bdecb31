"""Issue 23 done-when over DDS: during `launch --transport dds --path ...`, a /plan and then a
/goal_pose from a DDS publisher of our own (loopback, its own domain) change the robot's
course without a jump in the reference, and the robot reaches the new goal within the goal
checker's tolerance. One launch (the LMI controller), about a minute of wall time; the tube
MPC's preview after a re-plan is tested in process (test_planning_paths.py)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from dds_support import dds_launch


def test_plan_then_goal_pose_over_dds_change_the_course_without_a_jump(tmp_path: Path) -> None:
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    import fitorobot_msgs_py as fm

    path = tmp_path / "straight.yaml"
    path.write_text("- [0, 0, 0.4]\n- [12, 0]\n")
    out = tmp_path / "out"
    goal = (3.0, 5.0, math.pi)
    with dds_launch(["--path", str(path), "--duration", "50", "--controller", "lmi", "--out", str(out)]) as launch:
        proc, dp, qos = launch.proc, launch.dp, launch.qos
        odom = DataReader(dp, Topic(dp, "rt/odom", fm.Odometry), qos)
        w_plan = DataWriter(dp, Topic(dp, "rt/plan", fm.Path), qos)
        w_goal = DataWriter(dp, Topic(dp, "rt/goal_pose", fm.PoseStamped), qos)

        def sim_time_at_least(t_s: float, limit_s: float = 240.0) -> None:
            end = time.monotonic() + limit_s
            while time.monotonic() < end and proc.poll() is None:
                ms = [m for m in odom.take(N=100) if isinstance(m, fm.Odometry)]
                if ms and ms[-1].header.stamp.sec + 1e-9 * ms[-1].header.stamp.nanosec >= t_s:
                    return
                time.sleep(0.05)
            raise AssertionError(f"no /odom up to t = {t_s:g} s\n{launch.tail()}")

        sim_time_at_least(4.0)
        assert w_plan.get_matched_subscriptions() and w_goal.get_matched_subscriptions()
        # a new path: on to (4, 0), then a left bend up to (8, 4)
        plan = fm.Path(header=fm.Header(frame_id="world"))
        for x, y in ((0.0, 0.0), (4.0, 0.0), (6.0, 1.0), (7.5, 2.5), (8.0, 4.0)):
            p = fm.PoseStamped(header=fm.Header(frame_id="world"))
            p.pose.position.x, p.pose.position.y = x, y
            plan.poses.append(p)
        w_plan.write(plan)
        sim_time_at_least(12.0)
        g = fm.PoseStamped(header=fm.Header(frame_id="world"))
        g.pose.position.x, g.pose.position.y = goal[0], goal[1]
        g.pose.orientation = fm.quaternion_from_yaw(goal[2])
        w_goal.write(g)
        rc = proc.wait(timeout=300)
    text = launch.text()
    assert rc == 0, text[-3000:]
    s = json.loads((out / "summary.json").read_text())
    nav = s["navigation"]
    assert nav["replans"] == 2 and nav["refused_plans"] == 0, nav
    assert nav["outcome"] == "goal_reached", nav
    assert nav["goal"] == [goal[0], goal[1], goal[2]] or np.allclose(nav["goal"], goal, atol=1e-3)
    # within the goal checker's tolerance (0.25 m, 0.25 rad) of the goal, by the truth
    assert nav["final_position_error_m"] <= 0.25 and nav["final_heading_error_deg"] <= math.degrees(0.25), nav
    # the course changed: the robot went north of the original straight (y = 0)
    tr = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert tr["y_true"].max() > 3.0
    # no jump in the reference: between 20 Hz samples it moves by its speed (<= 0.9 m/s x 0.05 s)
    step = np.hypot(np.diff(tr["x_ref"]), np.diff(tr["y_ref"]))
    assert step.max() < 0.06, step.max()
    v = 0.5 * (tr["v_r_ref"] + tr["v_l_ref"])
    assert np.abs(np.diff(v)).max() < 0.05  # accel 0.5 m/s^2 x 0.05 s = 0.025 m/s per sample
