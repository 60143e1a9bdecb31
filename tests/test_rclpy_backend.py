"""The rclpy backend against the real rclpy (Jazzy, PyPI, Fast DDS) and real rclpy clients of our
DDS nodes, in this process on Jazzy's localhost-only range (tests/rclpy_support.py: nothing
leaves the host). Each defect issue 30 listed has its case here or in tests/test_conformance.py
(destroyed node error type, sim-time catch-up, now_ns / clock_seen with no node).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from rclpy_support import localhost_only, need_rclpy  # noqa: F401  (localhost_only: a fixture)

from fitorobot_msgs_py import JointState, Twist
from fitorobot_nav.runtime.api import QoS, make_transport

WAIT_S = 20.0  # a bound for discovery on a loaded machine, not a speed assertion


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch, localhost_only: None) -> int:  # noqa: F811
    from fitorobot_nav.runtime.dds import free_domain

    need_rclpy()
    d = free_domain(100, 230)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    return d


def _spin(transports: list[Any], cond: Any, timeout_s: float = WAIT_S, clients: list[Any] = ()) -> bool:
    limit = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < limit:
        for tr in transports:
            tr.spin_once(0.01)
        for c in clients:
            c.executor.spin_once(timeout_sec=0.01)
    return bool(cond())


class RclpyClient:
    """A plain rclpy node of its own context: what a ROS 2 user's script is."""

    def __init__(self, name: str, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def test_rclpy_own_parameters_stay_out_and_set_is_refused(domain: int) -> None:
    """Every Jazzy node declares use_sim_time and start_type_description_service: the factory
    gets neither as one of its parameters (params.py refuses unknown keys); `ros2 param set`
    (rclpy's parameter client here) is answered unsuccessful with the reason, the value kept."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from fitorobot_nav.nodes.registry import node_factory

    tr = make_transport("rclpy", echo_logs=False)
    client = RclpyClient("param_client", domain)
    try:
        node = tr.create_node("track_loops", {"rate_hz": 25.0, "robot": {"b": 0.6}})
        assert "start_type_description_service" in node.ros._parameters  # rclpy declared it
        assert "start_type_description_service" not in node.parameters
        loops = node_factory("track_loops")(node)  # would raise on an unknown key
        assert loops.params.rate_hz == 25.0 and loops.robot.b == 0.6
        pc = AsyncParameterClient(client.node, "track_loops")
        assert _spin([tr], lambda: pc.services_are_ready(), clients=[client])
        fut = pc.set_parameters([Parameter("rate_hz", value=50.0)])
        assert _spin([tr], fut.done, clients=[client])
        result = fut.result().results[0]
        assert not result.successful and "read once when the node starts" in result.reason
        fut = pc.get_parameters(["rate_hz", "robot.b"])
        assert _spin([tr], fut.done, clients=[client])
        assert [v.double_value for v in fut.result().values] == [25.0, 0.6]
    finally:
        client.close()
        tr.shutdown()


def test_graph_qos_is_read_as_enums(domain: int) -> None:
    """A best-effort, transient-local writer is reported so (the IntEnum policies compared as
    enums; the old `"BEST_EFFORT" in str(...)` read every writer as reliable)."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from fitorobot_nav.runtime.rclpy_backend import qos_from_rclpy

    q = qos_from_rclpy(QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert q == QoS(depth=5, reliability="best_effort", durability="transient_local")
    tr = make_transport("rclpy", echo_logs=False)
    try:
        n = tr.create_node("writer")
        n.create_publisher(JointState, "/joint_states", QoS(depth=5, reliability="best_effort"))
        n.create_publisher(Twist, "/cmd_vel")
        assert _spin([tr], lambda: {i.name for i in n.get_topic_names_and_types()} >= {"/joint_states", "/cmd_vel"})
        rows = {i.name: i for i in tr.publications()}
        assert rows["/joint_states"].qos.reliability == "best_effort"
        assert rows["/joint_states"].type_name == "sensor_msgs/msg/JointState"
        assert rows["/cmd_vel"].qos == QoS()
    finally:
        tr.shutdown()


def test_launcher_recorder_on_rclpy(domain: int, tmp_path: Path) -> None:
    """launch --record's recorder on the rclpy transport (publications() per writer; the launcher
    no longer evaluates getattr(bus, "publications", bus.topics) eagerly)."""
    from mcap.reader import make_reader

    from fitorobot_nav.app.launcher import _start_recorder

    tr = make_transport("rclpy", echo_logs=False)
    try:
        n = tr.create_node("talker")
        pub = n.create_publisher(Twist, "/cmd_vel")
        assert _spin([tr], lambda: any(i.name == "/cmd_vel" for i in tr.publications()))
        rec = _start_recorder(tr, tmp_path / "r.mcap", {"test": 1}, lambda s: None)
        got = [0]

        def publish_and_count() -> bool:
            pub.publish(Twist())
            got[0] += 1
            return got[0] >= 20

        assert _spin([tr], publish_and_count)
        _spin([tr], lambda: False, timeout_s=0.5)
        rec.close()
    finally:
        tr.shutdown()
    with open(tmp_path / "r.mcap", "rb") as f:
        msgs = [(c.topic, s.name) for s, c, _ in make_reader(f).iter_messages()]
    assert msgs and all(m == ("/cmd_vel", "geometry_msgs/msg/Twist") for m in msgs)


def test_a_signal_mid_callback_stops_the_spin_after_the_callback(domain: int) -> None:
    """SIGINT while a timer callback runs: the callback finishes (rclpy's own signal handlers are
    not installed, no KeyboardInterrupt lands inside it) and spin() returns."""
    tr = make_transport("rclpy", echo_logs=False)
    old = signal.signal(signal.SIGINT, lambda s, f: tr.stop())
    try:
        n = tr.create_node("busy")
        done: list[str] = []

        def tick() -> None:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs here, between bytecodes of this callback
            done.append("finished")

        n.create_timer(0.01, tick)
        tr.spin()
        assert done == ["finished"] and tr.stopped
    finally:
        signal.signal(signal.SIGINT, old)
        tr.shutdown()


def test_an_rclpy_publisher_drives_our_track_loops_over_cmd_vel(domain: int) -> None:
    """A ROS 2 user's rclpy script (geometry_msgs.msg.Twist on /cmd_vel) drives our track loops
    on the DDS backend; an rclpy subscriber of /track_loops/status (fitorobot_msgs built for
    rclpy from our .msg files) reads the set-points v +- b/2 omega (eq. of track_speeds), then
    the brake once the commands stop for timeout_s."""
    from geometry_msgs.msg import Twist as RosTwist

    from fitorobot_nav.nodes.registry import node_factory
    from fitorobot_nav.runtime.rclpy_backend import ros_message_class

    b = 0.6
    dds = make_transport("dds", echo_logs=False)
    client = RclpyClient("teleop", domain)
    try:
        node_factory("track_loops")(dds.create_node("track_loops", {"rate_hz": 50.0, "timeout_s": 0.5,
                                                                    "robot": {"b": b, "v_max": 2.0}}))
        Status = ros_message_class(__import__("fitorobot_msgs_py").TrackLoopStatus)
        status: list[Any] = []
        client.node.create_subscription(Status, "/track_loops/status", status.append, 10)
        pub = client.node.create_publisher(RosTwist, "/cmd_vel", 10)
        cmd = RosTwist()
        cmd.linear.x, cmd.angular.z = 0.5, 0.4

        def driven() -> bool:
            pub.publish(cmd)
            return any(not s.braking and s.setpoint_right > 0 for s in status)

        assert _spin([dds], driven, clients=[client]), f"{len(status)} status messages, none driven"
        last = [s for s in status if not s.braking][-1]
        assert last.setpoint_right == pytest.approx(0.5 + b / 2 * 0.4)
        assert last.setpoint_left == pytest.approx(0.5 - b / 2 * 0.4)
        assert _spin([dds], lambda: bool(status) and status[-1].braking, clients=[client])
        assert status[-1].command_timeouts == 1 and status[-1].setpoint_right == 0.0
    finally:
        client.close()
        dds.shutdown()
