"""DDS backend on Eclipse Cyclone DDS (PyPI ``cyclonedds``), wire-compatible with ROS 2.

What it puts on the wire, following rmw_cyclonedds_cpp (docs/runtime.md, ../notes ros2-interop):

- topic ``/odom`` -> DDS topic ``rt/odom``; type ``nav_msgs/msg/Odometry`` -> DDS type name
  ``nav_msgs::msg::dds_::Odometry_`` (the message classes of fitorobot_msgs_py carry it);
- XCDR1 only (``DataRepresentation(use_cdrv0_representation=True)``), final types;
- QoS: keep_last ``depth``, reliable / best_effort, volatile / transient_local, as given by
  the node (the nodes use the ROS 2 profiles: sensor data for images and encoders,
  default otherwise);
- domain: ``ROS_DOMAIN_ID`` (default 0), unless ``domain_id`` is given;
- discovery on the loopback interface without multicast (the XML below) by default;
  ``ROS_AUTOMATIC_DISCOVERY_RANGE`` / ``ROS_STATIC_PEERS`` give the configuration Jazzy's
  rmw_cyclonedds builds (``CYCLONEDDS_URI`` appended), ``CYCLONEDDS_URI`` alone is used as
  it is (runtime/discovery.py);
- time: with ``use_sim_time`` the last ``rosgraph_msgs/Clock`` on ``rt/clock`` is the time
  and drives the timers (every due period fires, in (due, creation) order, so a plant
  integrates every step even if a clock message skips several); otherwise wall time.

One participant per transport (per process in a launch). The executor is single-threaded:
:meth:`DdsTransport.spin_once` waits on a WaitSet (readers + a guard condition) until data
arrives or the next wall timer is due, takes every available sample (subscriptions in
creation order) and fires the due timers.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Collection, Mapping
from typing import Any

from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import (
    GuardCondition,
    InstanceState,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from fitorobot_msgs_py import (
    Clock,
    get_type,
    nanoseconds_from_time,
    ros_type_name,
    time_from_nanoseconds,
)
from fitorobot_nav.runtime.api import QOS_DEFAULT, QoS, ScheduledNode, TopicInfo
from fitorobot_nav.runtime.api import PeriodicTimer as _Timer
from fitorobot_nav.runtime.parameters import ParameterServices
from fitorobot_nav.runtime.ros_graph import GraphPresence, participant_qos, typehash_user_data
from fitorobot_nav.runtime.timers import TimerHeap, spin_until

NS = 1_000_000_000

#: Loopback-only discovery, no multicast (valid for Cyclone 0.10 and 11); ``{max_index}``
#: bounds the number of participants on the host that can find each other.
LOOPBACK_CONFIG = """<CycloneDDS><Domain Id="any">
  <General><Interfaces><NetworkInterface name="lo" multicast="false"/></Interfaces>
    <AllowMulticast>false</AllowMulticast></General>
  <Discovery><ParticipantIndex>auto</ParticipantIndex>
    <MaxAutoParticipantIndex>{max_index}</MaxAutoParticipantIndex>
    <Peers><Peer address="127.0.0.1"/></Peers></Discovery>
</Domain></CycloneDDS>"""

# One Domain object per domain id and process (Cyclone allows one configuration per domain
# in a process): a process-wide resource, not algorithm state.
_DOMAINS: dict[int, Domain] = {}
_DOMAINS_LOCK = threading.Lock()


def ros_domain_id() -> int:
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return 0
    from fitorobot_nav.params import ConfigError  # a bad environment is bad input: one line, exit 2

    try:
        value = int(raw)
    except ValueError:
        raise ConfigError(f"ROS_DOMAIN_ID={raw!r} is not an integer (allowed: 0..232)") from None
    if not 0 <= value <= 232:
        raise ConfigError(f"ROS_DOMAIN_ID={value} is outside the allowed range 0..232")
    return value


def dds_topic_name(ros_topic: str) -> str:
    """'/ns/odom' -> 'rt/ns/odom' (rmw_cyclonedds make_fqtopic)."""
    if not ros_topic.startswith("/"):
        raise ValueError(f"topic {ros_topic!r} must be absolute (start with '/')")
    return "rt" + ros_topic


def ros_topic_name(dds_topic: str) -> str | None:
    return dds_topic[2:] if dds_topic.startswith("rt/") else None


def ros_type_from_dds(dds_type: str) -> str | None:
    """'nav_msgs::msg::dds_::Odometry_' -> 'nav_msgs/msg/Odometry' (None if not a ROS type)."""
    parts = dds_type.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def dds_qos(qos: QoS, user_data: bytes | None = None) -> Qos:
    """Cyclone QoS for ours; ``user_data``: the endpoint's USER_DATA (``typehash=...;``)."""
    rel = (Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
           if qos.reliability == "reliable" else Policy.Reliability.BestEffort)
    dur = Policy.Durability.TransientLocal if qos.durability == "transient_local" else Policy.Durability.Volatile
    policies = [Policy.History.KeepLast(qos.depth), rel, dur, Policy.DataRepresentation(use_cdrv0_representation=True)]
    if user_data is not None:
        policies.append(Policy.Userdata(user_data))
    return Qos(*policies)


def qos_from_dds(q: Any) -> QoS:
    """Our QoS view of a discovered endpoint's DDS QoS (defaults where a policy is absent).

    Matched on the policy classes themselves: ``Policy.History.KeepLast`` is a class whose
    ``__name__`` is 'History.KeepLast', so comparing names silently gave depth 10."""
    depth, rel, dur = 10, "reliable", "volatile"
    try:
        for p in q:
            if isinstance(p, Policy.History.KeepLast):
                depth = int(p.depth)
            elif p == Policy.Reliability.BestEffort:
                rel = "best_effort"
            elif p == Policy.Durability.TransientLocal:
                dur = "transient_local"
    except TypeError:
        pass
    return QoS(depth=max(1, depth), reliability=rel, durability=dur)


def participant(domain_id: int | None = None, qos: Qos | None = None) -> DomainParticipant:
    """A participant on ``domain_id`` (default ROS_DOMAIN_ID): loopback-only by default;
    ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS configure it as Jazzy's rmw does, and
    CYCLONEDDS_URI alone configures Cyclone directly (runtime/discovery.py)."""
    from fitorobot_nav.runtime.discovery import domain_config

    did = ros_domain_id() if domain_id is None else int(domain_id)
    config = domain_config(os.environ, LOOPBACK_CONFIG.format(max_index=64))
    if config is not None:
        with _DOMAINS_LOCK:
            if did not in _DOMAINS:
                _DOMAINS[did] = Domain(did, config)
    return DomainParticipant(did, qos=qos) if qos is not None else DomainParticipant(did)


class _Publisher:
    def __init__(self, bus: DdsTransport, topic: str, msg_type: type, qos: QoS, node: str) -> None:
        self.topic, self.msg_type, self.qos, self.node = topic, msg_type, qos, node
        self.bus = bus
        self._writer: DataWriter | None = DataWriter(bus.dp, bus._topic(topic, msg_type),
                                                     dds_qos(qos, typehash_user_data(msg_type)))

    def publish(self, msg: Any) -> None:
        if self._writer is None:
            raise RuntimeError(f"{self.node}: publisher on {self.topic} was destroyed")
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.topic}: expected {self.msg_type.__name__}, got {type(msg).__name__}")
        self._writer.write(msg)

    def destroy(self) -> None:
        if self._writer is not None:
            w, self._writer = self._writer, None
            w.__del__()
            self.bus._graph_changed()


class _Subscription:
    rarely = False  # True for request readers (runtime/parameters.py): checked only when triggered

    def __init__(self, bus: DdsTransport, topic: str, msg_type: type, callback: Callable[[Any], None],
                 qos: QoS, node: str) -> None:
        self.bus, self.topic, self.msg_type, self.callback, self.qos, self.node = bus, topic, msg_type, callback, qos, node
        self.reader: DataReader | None = DataReader(bus.dp, bus._topic(topic, msg_type),
                                                    dds_qos(qos, typehash_user_data(msg_type)))
        self.cond = ReadCondition(self.reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        bus._attach(self)

    def destroy(self) -> None:
        if self.reader is not None:
            self.bus._detach(self)
            self.cond.__del__()
            r, self.reader = self.reader, None
            r.__del__()
            self.bus._graph_changed()


class _NodeHandle(ScheduledNode):
    _bus: DdsTransport
    parameter_services: ParameterServices | None = None

    def create_publisher(self, msg_type: type, topic: str, qos: QoS = QOS_DEFAULT) -> _Publisher:
        self._check()
        pub = _Publisher(self._bus, topic, msg_type, qos, self.name)
        self._handles.append(pub)
        self._bus._graph_changed()
        return pub

    def create_subscription(self, msg_type: type, topic: str, callback: Callable[[Any], None],
                            qos: QoS = QOS_DEFAULT) -> _Subscription:
        self._check()
        sub = _Subscription(self._bus, topic, msg_type, callback, qos, self.name)
        self._handles.append(sub)
        self._bus._graph_changed()
        return sub

    def now(self) -> float:
        return self._bus.now_ns() / NS

    def log(self, level: str, message: str) -> None:
        self._bus.log(self.name, level, message)

    def destroy(self) -> None:
        super().destroy()
        services = getattr(self, "parameter_services", None)
        if services is not None:
            services.destroy()
        self._bus._graph_changed()

    def endpoints(self) -> tuple[list[DataReader], list[DataWriter]]:
        """This node's live DDS readers and writers (for ros_discovery_info), services' included."""
        readers = [h.reader for h in self._handles if isinstance(h, _Subscription) and h.reader is not None]
        writers = [h._writer for h in self._handles if isinstance(h, _Publisher) and h._writer is not None]
        services = getattr(self, "parameter_services", None)
        if services is not None and self.alive:
            r, w = services.endpoints()
            readers, writers = readers + r, writers + w
        return readers, writers


class DdsTransport:
    name = "dds"

    def __init__(self, use_sim_time: bool = False, domain_id: int | None = None, echo_logs: bool = True,
                 ros_graph: bool = True) -> None:
        self.use_sim_time = bool(use_sim_time)
        self.domain_id = ros_domain_id() if domain_id is None else int(domain_id)
        # in the ROS graph (runtime/ros_graph.py): enclave USER_DATA, ros_discovery_info
        self.dp = participant(self.domain_id, qos=participant_qos() if ros_graph else None)
        self._nodes: list[_NodeHandle] = []
        self._services_made = 0
        self._graph: GraphPresence | None = GraphPresence(self.dp) if ros_graph else None
        self.echo_logs = echo_logs
        self.logs: list[tuple[float, str, str, str]] = []
        self._topics: dict[str, tuple[Topic, type]] = {}
        self._subs: list[_Subscription] = []
        self._by_cond: dict[Any, _Subscription] = {}
        self._waitset = WaitSet(self.dp)
        self._guard = GuardCondition(self.dp)
        self._waitset.attach(self._guard)
        self._timers = TimerHeap()  # runtime/timers.py: shared with the rclpy transport
        self._stop = False
        self._sim_ns = 0
        self._clock_seen = False
        self._pub_reader: BuiltinDataReader | None = None
        self._known: dict[tuple[str, str], TopicInfo] = {}
        self._writers: dict[int, TopicInfo] = {}  # DCPSPublication instance -> its row, per writer
        self._clock_sub: _Subscription | None = None
        if self.use_sim_time:
            # as rclpy's TimeSource: keep_last 1, best effort (matches a reliable /clock writer too)
            self._clock_sub = _Subscription(self, "/clock", Clock, self._on_clock, QoS(depth=1, reliability="best_effort"),
                                            "<clock>")

    # ------------------------------------------------------------------ plumbing

    def _topic(self, topic: str, msg_type: type) -> Topic:
        known = self._topics.get(topic)
        if known is not None:
            if known[1] is not msg_type:
                raise TypeError(f"topic {topic} already carries {known[1].__name__}, not {msg_type.__name__}")
            return known[0]
        t = Topic(self.dp, dds_topic_name(topic), msg_type)
        self._topics[topic] = (t, msg_type)
        return t

    def _attach(self, sub: _Subscription) -> None:
        self._subs.append(sub)
        self._by_cond[sub.cond] = sub
        self._waitset.attach(sub.cond)

    def _detach(self, sub: _Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)
            self._by_cond.pop(sub.cond, None)
            self._waitset.detach(sub.cond)

    def _add_timer(self, timer: _Timer) -> None:
        self._timers.add(timer, self.now_ns())

    def _on_clock(self, msg: Clock) -> None:
        t = nanoseconds_from_time(msg.clock)
        if t >= self._sim_ns:
            self._sim_ns = t
        self._clock_seen = True

    # ------------------------------------------------------------------ API

    def create_node(self, name: str, parameters: Mapping[str, Any] | None = None) -> _NodeHandle:
        node = _NodeHandle(self, name, dict(parameters or {}))
        if self._graph is not None:  # reachable with `ros2 param` (runtime/parameters.py)
            node.parameter_services = ParameterServices(self, name, node.parameters, first_id=8 * self._services_made)
            self._services_made += 1
        self._nodes.append(node)
        self._graph_changed()
        return node

    def _graph_changed(self) -> None:
        """Rewrite ros_discovery_info: the live nodes with their endpoints."""
        if self._graph is None:
            return
        self._nodes = [n for n in self._nodes if n.alive]
        self._graph.publish((n.name, *n.endpoints()) for n in self._nodes)

    @property
    def graph_info(self) -> Any:
        """The last ParticipantEntitiesInfo written (None without the ROS graph)."""
        return None if self._graph is None else self._graph.last

    def now_ns(self) -> int:
        if not self.use_sim_time:
            return time.time_ns()
        # inside a timer callback: its due time (catching up after a late clock, each
        # period sees its own time, as on the in-process executor); else the last /clock
        firing = self._timers.firing_ns
        return firing if firing is not None else self._sim_ns

    def log(self, node: str, level: str, message: str) -> None:
        t = self.now_ns() / NS
        self.logs.append((t, node, level, message))
        if self.echo_logs and level in ("warn", "error", "info"):
            print(f"[{level.upper()}] [{t:.3f}] [{node}]: {message}", file=sys.stderr, flush=True)

    def topics(self) -> list[TopicInfo]:
        """Topics with a writer anywhere on the domain (DCPSPublication), ROS names only."""
        if self._pub_reader is None:
            self._pub_reader = BuiltinDataReader(self.dp, BuiltinTopicDcpsPublication)
        for s in self._pub_reader.take(N=1000):
            info = getattr(s, "sample_info", None)
            if info is not None and (not info.valid_data or info.instance_state != InstanceState.Alive):
                self._writers.pop(info.instance_handle, None)  # that writer is gone
                continue
            name, tname = ros_topic_name(s.topic_name), ros_type_from_dds(s.type_name)
            if name is not None and tname is not None:
                row = TopicInfo(name, tname, qos_from_dds(s.qos))
                self._known.setdefault((name, tname), row)
                if info is not None:
                    self._writers[info.instance_handle] = row
        for topic, (_, cls) in self._topics.items():  # own topics, even before discovery
            self._known.setdefault((topic, ros_type_name(cls)), TopicInfo(topic, ros_type_name(cls), QOS_DEFAULT))
        return sorted(self._known.values(), key=lambda i: i.name)

    def publications(self) -> list[TopicInfo]:
        """One row per live writer on the domain (ROS names only), each with that writer's
        QoS: what rosbag2 writes one ``offered_qos_profiles`` entry for."""
        self.topics()
        return sorted(self._writers.values(), key=lambda i: i.name)

    def wait_matched(self, nodes: Collection[str], timeout_s: float) -> list[str]:
        """Wait until each subscription of ``nodes`` has matched every writer the domain has
        for its topic (a reader made after discovery settled, e.g. the recorder's or the
        Foxglove bridge's, still has to be announced to each writer: on a loaded machine that
        took seconds, and the writers' first messages went to nobody). Returns the topics
        still short of writers at the timeout (QoS-incompatible writers never match)."""
        limit = time.monotonic() + timeout_s
        while True:
            writers: dict[str, int] = {}
            for info in self.publications():
                writers[info.name] = writers.get(info.name, 0) + 1
            short = sorted({s.topic for s in self._subs if getattr(s, "node", None) in nodes and s.reader is not None
                            and len(s.reader.get_matched_publications()) < writers.get(s.topic, 0)})
            if not short or time.monotonic() >= limit:
                return short
            time.sleep(0.02)

    def message_type(self, ros_type: str) -> type:
        return get_type(ros_type)

    def publish_clock(self, pub: _Publisher, t_ns: int) -> None:
        pub.publish(Clock(clock=time_from_nanoseconds(t_ns)))

    def wake(self) -> None:
        """Interrupt a waiting spin (thread- and signal-safe)."""
        self._guard.set(True)

    def stop(self) -> None:
        self._stop = True
        self.wake()

    @property
    def clock_seen(self) -> bool:
        """use_sim_time: a /clock message has arrived."""
        return self._clock_seen

    @property
    def stopped(self) -> bool:
        return self._stop

    def _take_all(self) -> int:
        n = 0
        if self._clock_sub is not None and self._clock_sub.reader is not None:
            for m in self._clock_sub.reader.take(N=64):
                if isinstance(m, Clock):
                    self._on_clock(m)
        for sub in list(self._subs):
            if sub is self._clock_sub:
                continue
            reader = sub.reader
            if reader is None or (sub.rarely and not sub.cond.triggered):  # rarely: a service, polled only when woken
                continue
            cls = sub.msg_type
            for m in reader.take(N=256):
                if sub.reader is None:
                    break
                if not isinstance(m, cls):  # InvalidSample: a writer went away (dispose/unregister)
                    continue
                sub.callback(m)
                n += 1
        return n

    def _fire_due(self) -> int:
        return self._timers.fire_due(self.use_sim_time, lambda: self._sim_ns, self._take_all, lambda: self._stop)

    def spin_once(self, timeout_s: float = 0.1) -> int:
        """Wait up to timeout_s for data or a due wall timer; handle everything ready."""
        timeout_ns = int(timeout_s * NS)
        due = self._timers.next_due_ns()
        if not self.use_sim_time and due is not None:
            timeout_ns = max(0, min(timeout_ns, due - time.time_ns()))
        if timeout_ns > 0:
            self._waitset.wait(timeout_ns)
        self._guard.set(False)
        n = self._take_all()
        n += self._fire_due()
        return n

    def spin(self) -> None:
        while not self._stop:
            self.spin_once(0.5)

    def spin_until(self, t_end: float, progress: Callable[[float], None] | None = None,
                   wall_timeout_s: float | None = None) -> None:
        """Spin until the clock (sim or wall) reaches t_end, or stop(), or the wall timeout."""
        spin_until("dds", t_end, self.now_ns, self.spin_once, lambda: self._stop, progress, wall_timeout_s)

    def shutdown(self) -> None:
        self._stop = True
        # the graph is not rewritten for each reader the shutdown destroys (one write per reader,
        # each naming endpoints being deleted: CI once crashed in cyclonedds' write there); its
        # writer goes with the participant's other entities
        graph, self._graph = self._graph, None
        for sub in list(self._subs):
            sub.destroy()
        self._timers.clear()
        if graph is not None:
            graph.close()


def free_domain(lo: int = 100, hi: int = 230, probe_s: float = 1.0, seed: int | None = None) -> int:
    """A domain id in [lo, hi) on which no other participant is seen within probe_s
    (loopback), tried in a random order; for tests and benches that must not meet another
    run. Raises RuntimeError if every candidate is busy."""
    import random

    from cyclonedds.builtin import BuiltinTopicDcpsParticipant

    rnd = random.Random(seed if seed is not None else (os.getpid() << 20) ^ time.time_ns())
    candidates = list(range(lo, hi))
    rnd.shuffle(candidates)
    for did in candidates[:20]:
        dp = participant(did)
        reader = BuiltinDataReader(dp, BuiltinTopicDcpsParticipant)
        me = dp.guid
        others = False
        limit = time.monotonic() + probe_s
        while time.monotonic() < limit and not others:
            others = any(getattr(s, "key", None) != me for s in reader.take(N=64))
            time.sleep(0.05)
        reader.__del__()
        dp.__del__()
        if not others:
            return did
    raise RuntimeError(f"no free DDS domain found in [{lo}, {hi})")
