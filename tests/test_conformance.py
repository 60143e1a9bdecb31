"""One conformance suite over every backend: inproc (QoS honoured), dds, rclpy (the real rclpy
from PyPI: skipped where it is not installed, failed on CI, tests/rclpy_support.py).

publish/subscribe, QoS depth and reliability, timers (create, cancel, destroy), parameters,
the clock (use_sim_time: /clock drives timers), shutting one node down. DDS runs on the
loopback interface on a domain unlikely to collide (ROS_DOMAIN_ID set per test). No
wall-clock assertions: waits are bounded by generous timeouts, counts on sim time are exact.
"""

from __future__ import annotations

import time

import pytest
from rclpy_support import rclpy_param

from fitorobot_msgs_py import Clock, Twist, time_from_nanoseconds
from fitorobot_nav.runtime.api import QoS, make_transport

BACKENDS = ["inproc", "dds", rclpy_param()]
#: backends on DDS, for the cases inproc has no counterpart of (/clock from another process)
DDS_BACKENDS = ["dds", rclpy_param()]
WAIT_S = 20.0  # generous bound for anything that needs discovery on a loaded machine


def _twist(x: float) -> Twist:
    m = Twist()
    m.linear.x = float(x)
    return m


class Harness:
    """Backend-neutral driving of a graph of nodes."""

    def __init__(self, kind: str, use_sim_time: bool = False) -> None:
        self.kind, self.use_sim_time = kind, use_sim_time
        if kind == "inproc":
            self.bus = make_transport("inproc", clock_rate_hz=100.0 if use_sim_time else 0, qos="honoured",
                                      echo_logs=False)
            self.transports = [self.bus, self.bus]
        else:
            self.transports = [make_transport(kind, use_sim_time=use_sim_time, echo_logs=False) for _ in range(2)]
        self._clock = None

    def node(self, k: int, name: str, parameters=None):
        return self.transports[k].create_node(name, parameters)

    def spin_until(self, cond, timeout_s: float = WAIT_S) -> bool:
        if self.kind == "inproc":
            t = self.bus.create_node("_probe").now()
            while not cond() and t < timeout_s + 100:
                t += 0.01
                self.bus.spin_until(t)
            return bool(cond())
        limit = time.monotonic() + timeout_s
        while not cond() and time.monotonic() < limit:
            for tr in self.transports:
                tr.spin_once(0.01)
        return bool(cond())

    def spin_one(self, k: int, wall_s: float) -> None:
        """Let only transport k handle its queue for a while (others not spun)."""
        if self.kind == "inproc":
            self.bus.spin_until(self.bus.create_node("_probe").now() + 0.05)
            return
        limit = time.monotonic() + wall_s
        while time.monotonic() < limit:
            self.transports[k].spin_once(0.02)

    def burst(self, pub, msgs) -> None:
        """Publish all of msgs while the subscriber is not taking."""
        if self.kind == "inproc":
            n = self.bus.create_node("_burst")
            t = n.create_timer(0.001, lambda: [pub.publish(m) for m in msgs])
            self.bus.spin_until(n.now() + 0.001)
            t.cancel()
            return
        for m in msgs:
            pub.publish(m)
        time.sleep(0.5)  # let them reach the reader's cache (loopback)

    def clock_to(self, t_s: float, step_s: float = 0.01) -> None:
        """Sim time: advance /clock to t_s (inproc: the executor is the clock)."""
        if self.kind == "inproc":
            self.bus.spin_until(t_s)
            return
        if self._clock is None:
            self._clock_tr = make_transport(self.kind, use_sim_time=False, echo_logs=False)
            self._clock = self._clock_tr.create_node("clock").create_publisher(Clock, "/clock", QoS(depth=1))
            self._clock_t = 0.0
            # discovery: publish t = 0 until both transports have seen a /clock message
            assert self.spin_until(lambda: self._tick_clock(0.0) or all(tr.clock_seen for tr in self.transports))
        while self._clock_t < t_s - 1e-12:
            self._clock_t = min(t_s, self._clock_t + step_s)
            # re-sent while waiting: rclpy's /clock reader is best effort (as its TimeSource), and a
            # sample dropped on a loaded machine would otherwise never come (CI once waited 10 s)
            assert self.spin_until(lambda: self._tick_clock(self._clock_t)
                                   or all(tr.now_ns() == round(self._clock_t * 1e9) for tr in self.transports), 10.0)

    def _tick_clock(self, t: float) -> bool:
        self._clock.publish(Clock(clock=time_from_nanoseconds(round(t * 1e9))))
        return False

    def close(self) -> None:
        for tr in {id(t): t for t in self.transports}.values():
            tr.shutdown()
        if self._clock is not None:
            self._clock_tr.shutdown()


@pytest.fixture(scope="module")
def _free_domain():
    from fitorobot_nav.runtime.dds import free_domain

    return free_domain(100, 230)  # no other participant seen on it


@pytest.fixture
def domain(monkeypatch, _free_domain, request):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(_free_domain))
    callspec = getattr(request.node, "callspec", None)
    if callspec is not None and callspec.params.get("kind") == "rclpy":
        # Fast DDS on the host's network: Jazzy's localhost-only range (no multicast)
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def _matched(h: Harness, pub, recv: list) -> None:
    """Publish probes until the subscriber has one (discovery done), then clear."""
    k = [0]

    def probe() -> bool:
        if not recv:
            pub.publish(_twist(-1.0))
            k[0] += 1
        return bool(recv)

    assert h.spin_until(probe), f"{h.kind}: no message after {k[0]} probes"
    h.spin_one(1, 0.3)
    recv.clear()


@pytest.mark.parametrize("kind", BACKENDS)
def test_publish_subscribe_in_order(kind, domain):
    h = Harness(kind)
    try:
        a, b = h.node(0, "talker"), h.node(1, "listener")
        got: list[float] = []
        b.create_subscription(Twist, "/chatter", lambda m: got.append(m.linear.x))
        pub = a.create_publisher(Twist, "/chatter")
        _matched(h, pub, got)
        for k in range(5):
            pub.publish(_twist(k))
        assert h.spin_until(lambda: len(got) >= 5)
        assert got == [0.0, 1.0, 2.0, 3.0, 4.0]
        topics = {i.name: i.type_name for i in b.get_topic_names_and_types()}
        assert topics.get("/chatter") == "geometry_msgs/msg/Twist"
    finally:
        h.close()


@pytest.mark.parametrize("kind", BACKENDS)
def test_qos_depth_keeps_the_last_messages(kind, domain):
    h = Harness(kind)
    try:
        a, b = h.node(0, "talker"), h.node(1, "listener")
        got: list[float] = []
        b.create_subscription(Twist, "/burst", lambda m: got.append(m.linear.x), QoS(depth=3))
        pub = a.create_publisher(Twist, "/burst", QoS(depth=20))
        _matched(h, pub, got)
        h.burst(pub, [_twist(k) for k in range(10)])
        h.spin_one(1, 1.0)
        assert got == [7.0, 8.0, 9.0]  # keep_last 3: the oldest were overwritten
    finally:
        h.close()


@pytest.mark.parametrize("kind", BACKENDS)
def test_reliable_reader_does_not_match_best_effort_writer(kind, domain):
    h = Harness(kind)
    try:
        a, b = h.node(0, "talker"), h.node(1, "listener")
        be, rel = [], []
        b.create_subscription(Twist, "/be", lambda m: be.append(m), QoS(reliability="best_effort"))
        b.create_subscription(Twist, "/be", lambda m: rel.append(m), QoS(reliability="reliable"))
        pub = a.create_publisher(Twist, "/be", QoS(depth=5, reliability="best_effort"))
        _matched(h, pub, be)
        for k in range(20):
            pub.publish(_twist(k))
            h.spin_one(1, 0.01)
        assert h.spin_until(lambda: len(be) >= 1)
        h.spin_one(1, 0.5)
        assert rel == []  # incompatible QoS: nothing delivered
    finally:
        h.close()


@pytest.mark.parametrize("kind", BACKENDS)
def test_sim_time_clock_drives_timers_and_cancel_stops_them(kind, domain):
    h = Harness(kind, use_sim_time=True)
    try:
        n = h.node(1, "timed", {"use_sim_time": True})
        fired: list[float] = []
        timer = n.create_timer(0.1, lambda: fired.append(round(n.now(), 6)))
        other: list[float] = []
        n.create_timer(0.25, lambda: other.append(round(n.now(), 6)))
        h.clock_to(1.0)
        assert fired == pytest.approx([0.1 * k for k in range(1, 11)])
        assert other == pytest.approx([0.25, 0.5, 0.75, 1.0])
        assert n.now() == pytest.approx(1.0)
        timer.cancel()
        assert timer.is_canceled()
        h.clock_to(1.5)
        assert len(fired) == 10 and len(other) == 6
    finally:
        h.close()


@pytest.mark.parametrize("kind", BACKENDS)
def test_parameters_reach_the_node_and_a_factory_builds_from_them(kind, domain, tmp_path):
    from fitorobot_nav.app.launcher import load_parameter_file, write_parameter_file
    from fitorobot_nav.nodes.registry import node_factory

    params = {"use_sim_time": False, "rate_hz": 25.0, "timeout_s": 0.5, "robot": {"b": 0.6, "rho": 0.15, "v_max": 2.0}}
    path = write_parameter_file(tmp_path / "track_loops.yaml", "track_loops", params)
    loaded = load_parameter_file(path, "track_loops")
    assert loaded == params
    h = Harness(kind)
    try:
        node = h.node(1, "track_loops", loaded)
        assert node.parameters["robot"]["b"] == 0.6
        loops = node_factory("track_loops")(node)
        assert loops.params.rate_hz == 25.0 and loops.params.timeout_s == 0.5 and loops.robot.b == 0.6
    finally:
        h.close()


@pytest.mark.parametrize("kind", BACKENDS)
def test_one_node_shuts_down_the_others_keep_running(kind, domain):
    h = Harness(kind)
    try:
        a, b, c = h.node(0, "talker"), h.node(1, "listener_b"), h.node(1, "listener_c")
        got_b, got_c = [], []
        sub_b = b.create_subscription(Twist, "/fan", lambda m: got_b.append(m.linear.x))
        c.create_subscription(Twist, "/fan", lambda m: got_c.append(m.linear.x))
        ticks: list[int] = []
        b.create_timer(0.01, lambda: ticks.append(1))
        pub = a.create_publisher(Twist, "/fan")
        _matched(h, pub, got_b)
        assert h.spin_until(lambda: bool(got_c))
        got_c.clear()
        assert sub_b is not None
        b.destroy()
        n_ticks = len(ticks)
        for k in range(3):
            pub.publish(_twist(k))
        assert h.spin_until(lambda: len(got_c) >= 3)
        h.spin_one(1, 0.3)
        assert got_b == [] and len(ticks) == n_ticks  # the destroyed node: no callbacks at all
        assert got_c[-3:] == [0.0, 1.0, 2.0]
        with pytest.raises(RuntimeError, match="destroyed"):
            b.create_timer(0.1, lambda: None)
    finally:
        h.close()


@pytest.mark.parametrize("kind", DDS_BACKENDS)
def test_sim_time_jump_fires_every_missed_period_at_its_own_time(kind, domain):
    """/clock jumps 0 -> 1 s in one message: a 0.1 s timer fires ten times, each seeing its own
    due time, in order (rcl's own timers would fire once and skip the rest)."""
    h = Harness(kind, use_sim_time=True)
    try:
        n = h.node(1, "timed", {"use_sim_time": True})
        fired: list[float] = []
        n.create_timer(0.1, lambda: fired.append(round(n.now(), 6)))
        h.clock_to(0.0)
        h.clock_to(1.0, step_s=1.0)
        assert fired == pytest.approx([0.1 * k for k in range(1, 11)])
    finally:
        h.close()


@pytest.mark.parametrize("kind", DDS_BACKENDS)
def test_clock_is_seen_by_a_transport_with_no_node(kind, domain):
    """now_ns / clock_seen belong to the transport (a launcher asks before it makes a node)."""
    h = Harness(kind, use_sim_time=True)
    try:
        assert not h.transports[0].clock_seen and h.transports[0].now_ns() == 0
        h.clock_to(0.5, step_s=0.5)
        assert h.transports[0].clock_seen and h.transports[0].now_ns() == 500_000_000
    finally:
        h.close()
