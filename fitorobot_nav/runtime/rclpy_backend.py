"""rclpy backend: the same node classes on real ROS 2 nodes (``--transport rclpy``).

Runs on ROS 2 Jazzy's rclpy, from a sourced install or from PyPI (``pip install -e '.[ros2]'``:
rclpy 7.1 on Fast DDS, Jazzy's default middleware); tested against the latter
(tests/test_rclpy_*.py, docs/runtime.md).

Messages stay the project's classes: they are handed to rclpy as serialized CDR
(``publish(bytes)``, ``create_subscription(..., raw=True)``), byte-identical to what rclpy
would produce (fitorobot_msgs_py is ROS 2 CDR), so only the ROS type support class is needed
for each topic (``geometry_msgs.msg.Twist``...). ``fitorobot_msgs`` and ``tf2_msgs`` are built
from our .msg definitions on first use when they are not importable (runtime/ros2_msgs.py).

As the DDS backend (the conformance suite holds both to the same behaviour):

- timers are ours, on one heap per transport, on the transport's clock: with use_sim_time
  every due period fires at its own due time, in (due, creation) order, even when /clock
  jumps several periods (rcl's timers would fire once and skip); on wall time missed
  periods are skipped, like rcl's;
- the clock: the transport's own /clock subscription (keep_last 1, best effort, as rclpy's
  TimeSource), on a hidden node (a name starting with ``_``, which ``ros2 node list`` hides),
  so ``now_ns`` / ``clock_seen`` need no node of the caller's;
- parameters: the node's ros__parameters are passed as overrides (nested mappings
  flattened to dotted names, None and empty lists left out, since ROS 2 parameters
  cannot hold them) and read back from the node, so ``ros2 run ... --params-file`` works;
  rclpy's own (``use_sim_time`` aside: ``start_type_description_service``,
  ``qos_overrides.*``) are not handed to the node factories. A node reads its parameters once,
  so ``ros2 param set`` is refused with the reason (as on the DDS backend);
- signals: rclpy's handlers are not installed (``SignalHandlerOptions.NO``); the caller's
  SIGINT/SIGTERM handler calls :meth:`RclpyTransport.stop`, and the spin returns between
  callbacks, never with a KeyboardInterrupt inside one;
- a destroyed node raises RuntimeError("node ... was destroyed").
"""

from __future__ import annotations

import importlib
import json
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from fitorobot_msgs_py import Clock, deserialize, get_type, nanoseconds_from_time, ros_type_name, serialize
from fitorobot_nav.runtime.api import (
    QOS_DEFAULT,
    PeriodicTimer,
    QoS,
    ScheduledNode,
    TopicInfo,
    flat_parameters,
    nested_parameters,
)
from fitorobot_nav.runtime.timers import TimerHeap, spin_until

NS = 1_000_000_000
#: parameters every rclpy node declares itself: not the node's ros__parameters
RCLPY_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")
READ_ONLY_REASON = ("parameters are read once when the node starts; restart it with another "
                    "parameter file to change '{name}'")


def _rclpy() -> Any:
    from fitorobot_nav.params import ConfigError  # a missing ROS 2 is a bad environment: one line, exit 2

    try:
        import rclpy
    except ImportError as exc:
        raise ConfigError("--transport rclpy needs ROS 2 (import rclpy failed: "
                          f"{exc}); pip install -e '.[ros2]' (README), or source /opt/ros/jazzy/setup.bash, "
                          "or use --transport dds") from None
    return rclpy


def ros_message_class(msg_type: type) -> Any:
    """The rclpy message class of one of the project's message classes (our own packages
    built on first use, runtime/ros2_msgs.py)."""
    pkg, _, name = ros_type_name(msg_type).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        pass
    from fitorobot_nav.runtime.ros2_msgs import PACKAGES, ensure_messages

    if pkg in dict(PACKAGES):
        ensure_messages()
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    raise RuntimeError(f"ROS 2 type {pkg}/msg/{name} is not available to rclpy (install ros-jazzy-{pkg.replace('_', '-')})")


def rclpy_qos(qos: QoS) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth,
                      reliability=ReliabilityPolicy.RELIABLE if qos.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.durability == "transient_local" else DurabilityPolicy.VOLATILE)


def qos_from_rclpy(q: Any) -> QoS:
    """Our QoS view of an rclpy QoSProfile. The policies are IntEnums: compared as enums
    (``str()`` of one is its number on Python 3.11, so a name test never matched)."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    return QoS(depth=max(1, int(q.depth or 10)),
               reliability="best_effort" if q.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable",
               durability="transient_local" if q.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile")


def _ros_value(v: Any) -> bool:
    return v is not None and not (isinstance(v, (list, tuple)) and len(v) == 0)


def _own_parameter(name: str) -> bool:
    return name in RCLPY_OWN_PARAMETERS or name.startswith("qos_overrides.")


class _Publisher:
    def __init__(self, h: _NodeHandle, msg_type: type, topic: str, qos: QoS) -> None:
        self._h, self.msg_type, self.topic = h, msg_type, topic
        self._pub: Any = h.ros.create_publisher(ros_message_class(msg_type), topic, rclpy_qos(qos))

    def publish(self, msg: Any) -> None:
        if self._pub is None:
            raise RuntimeError(f"{self._h.name}: publisher on {self.topic} was destroyed")
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.topic}: expected {self.msg_type.__name__}, got {type(msg).__name__}")
        self._pub.publish(serialize(msg))

    def destroy(self) -> None:
        if self._pub is not None:
            pub, self._pub = self._pub, None
            if self._h.ros is not None:
                self._h.ros.destroy_publisher(pub)


class _Subscription:
    def __init__(self, h: _NodeHandle, msg_type: type, topic: str, callback: Callable[[Any], None], qos: QoS) -> None:
        self._h, self.topic = h, topic
        self._sub: Any = h.ros.create_subscription(ros_message_class(msg_type), topic,
                                                   lambda data: callback(deserialize(msg_type, data)),
                                                   rclpy_qos(qos), raw=True)

    def destroy(self) -> None:
        if self._sub is not None:
            sub, self._sub = self._sub, None
            if self._h.ros is not None:
                self._h.ros.destroy_subscription(sub)


class _NodeHandle(ScheduledNode):
    _bus: RclpyTransport

    def __init__(self, bus: RclpyTransport, ros_node: Any, structured: Mapping[str, Any] | None = None) -> None:
        self.ros: Any = ros_node
        flat = {n: p.value for n, p in ros_node._parameters.items() if not _own_parameter(n)}
        flat.update(structured or {})
        use_sim_time = bool(ros_node.get_parameter("use_sim_time").value)
        super().__init__(bus, ros_node.get_name(), {"use_sim_time": use_sim_time, **nested_parameters(flat)})
        ros_node.add_on_set_parameters_callback(self._refuse_set)

    @staticmethod
    def _refuse_set(params: list[Any]) -> Any:
        from rcl_interfaces.msg import SetParametersResult

        return SetParametersResult(successful=False, reason=READ_ONLY_REASON.format(name=params[0].name if params else ""))

    def create_publisher(self, msg_type: type, topic: str, qos: QoS = QOS_DEFAULT) -> _Publisher:
        self._check()
        p = _Publisher(self, msg_type, topic, qos)
        self._handles.append(p)
        return p

    def create_subscription(self, msg_type: type, topic: str, callback: Callable[[Any], None],
                            qos: QoS = QOS_DEFAULT) -> _Subscription:
        self._check()
        s = _Subscription(self, msg_type, topic, callback, qos)
        self._handles.append(s)
        return s

    def now(self) -> float:
        return self._bus.now_ns() / NS

    def log(self, level: str, message: str) -> None:
        lg = self.ros.get_logger() if self.ros is not None else None
        if lg is not None:
            {"debug": lg.debug, "info": lg.info, "warn": lg.warning, "error": lg.error}.get(level, lg.info)(message)

    def get_topic_names_and_types(self) -> list[TopicInfo]:
        self._check()
        return self._bus.topics()

    def destroy(self) -> None:
        super().destroy()  # timers cancelled, endpoints destroyed, alive False
        if self.ros is not None:
            ros, self.ros = self.ros, None
            self._bus._executor.remove_node(ros)
            ros.destroy_node()


class RclpyTransport:
    name = "rclpy"

    def __init__(self, use_sim_time: bool | None = False, domain_id: int | None = None, echo_logs: bool = True,
                 args: Sequence[str] | None = None) -> None:
        rclpy = _rclpy()
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from fitorobot_nav.runtime.dds import ros_domain_id

        self.use_sim_time = use_sim_time
        self._context = Context()
        rclpy.init(args=list(args) if args is not None else None, context=self._context,
                   domain_id=ros_domain_id() if domain_id is None else domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._nodes: list[_NodeHandle] = []
        self._stop = False
        self._timers = TimerHeap()  # runtime/timers.py: shared with the dds transport
        self._sim_ns = 0
        self._clock_seen = False
        self._clock_node: Any = None
        self._sim = bool(use_sim_time)
        self._stop_requested = lambda: self._stop  # one object: rclpy reuses its wait generator for equal args
        if self._sim:
            self._start_clock()

    # ------------------------------------------------------------------ clock and timers

    def _start_clock(self) -> None:
        """/clock on a hidden node of the transport (keep_last 1, best effort: rclpy's
        TimeSource QoS, which matches a reliable writer too)."""
        from rclpy.node import Node

        if self._clock_node is not None:
            return
        self._clock_node = Node("_fitorobot_clock", context=self._context, start_parameter_services=False,
                                enable_rosout=False)
        self._clock_node.create_subscription(ros_message_class(Clock), "/clock",
                                             lambda data: self._on_clock(deserialize(Clock, data)),
                                             rclpy_qos(QoS(depth=1, reliability="best_effort")), raw=True)
        self._executor.add_node(self._clock_node)

    def _on_clock(self, msg: Clock) -> None:
        t = nanoseconds_from_time(msg.clock)
        if t >= self._sim_ns:
            self._sim_ns = t
        self._clock_seen = True

    def _add_timer(self, timer: PeriodicTimer) -> None:
        self._timers.add(timer, self.now_ns())

    def _fire_due(self) -> int:
        """Every due timer, in (due, creation) order (runtime/timers.py, as the dds transport):
        on sim time each missed period fires at its own due time and what arrived meanwhile
        is delivered between steps."""
        return self._timers.fire_due(self._sim, lambda: self._sim_ns, lambda: self._take_ready(0.0),
                                     lambda: self._stop)

    def now_ns(self) -> int:
        if not self._sim:
            return time.time_ns()
        firing = self._timers.firing_ns
        return firing if firing is not None else self._sim_ns

    @property
    def clock_seen(self) -> bool:
        """use_sim_time: a /clock message has arrived (wall time: always)."""
        return self._clock_seen if self._sim else True

    # ------------------------------------------------------------------ nodes and graph

    def create_node(self, name: str, parameters: Mapping[str, Any] | None = None) -> _NodeHandle:
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        flat = flat_parameters(dict(parameters or {}))
        flat.pop("use_sim_time", None)
        overrides, structured = [], {}
        for k, v in flat.items():
            if not _ros_value(v):
                continue
            try:
                overrides.append(Parameter(k, value=list(v) if isinstance(v, tuple) else v))
            except TypeError:
                # nested or mixed lists, which ROS 2 parameters cannot hold: declared as their
                # JSON text (as the DDS backend's parameter services show them), the node gets the value
                overrides.append(Parameter(k, value=json.dumps(v, default=str)))
                structured[k] = v
        if self.use_sim_time is not None:
            overrides.append(Parameter("use_sim_time", value=bool(self.use_sim_time)))
        ros = Node(name, context=self._context, parameter_overrides=overrides,
                   automatically_declare_parameters_from_overrides=True)
        h = _NodeHandle(self, ros, structured)
        if self.use_sim_time is None and h.parameters["use_sim_time"] and not self._sim:
            self._sim = True  # from the node's parameter file (ros2 run ... --params-file)
            self._start_clock()
        self._executor.add_node(ros)
        self._nodes.append(h)
        return h

    def _graph_node(self) -> Any:
        for h in self._nodes:
            if h.ros is not None:
                return h.ros
        return self._clock_node

    def publications(self) -> list[TopicInfo]:
        """One row per live writer (rclpy's get_publishers_info_by_topic), with its QoS."""
        node = self._graph_node()
        if node is None:
            return []
        out = []
        for name, types in node.get_topic_names_and_types():
            for info in node.get_publishers_info_by_topic(name):
                out.append(TopicInfo(name, info.topic_type, qos_from_rclpy(info.qos_profile)))
            if not any(t.name == name for t in out):
                out.extend(TopicInfo(name, t, QOS_DEFAULT) for t in types)
        return sorted(out, key=lambda i: i.name)

    def topics(self) -> list[TopicInfo]:
        """One row per (topic, type), with the QoS of its first writer."""
        seen: dict[tuple[str, str], TopicInfo] = {}
        for info in self.publications():
            seen.setdefault((info.name, info.type_name), info)
        return list(seen.values())

    def message_type(self, ros_type: str) -> type:
        return get_type(ros_type)

    # ------------------------------------------------------------------ executor

    @property
    def stopped(self) -> bool:
        return self._stop

    def wake(self) -> None:
        self._executor.wake()

    def stop(self) -> None:
        self._stop = True
        self.wake()

    def _take_ready(self, timeout_s: float) -> int:
        """Run every ready rclpy callback (subscriptions, parameter services), waiting up to
        timeout_s for the first."""
        from rclpy.executors import ConditionReachedException, ShutdownException, TimeoutException

        n = 0
        wait = timeout_s
        while not self._stop:
            try:
                handler, _, _ = self._executor.wait_for_ready_callbacks(wait, None, self._stop_requested)
            except (TimeoutException, ShutdownException, ConditionReachedException):
                break
            handler()
            if handler.exception() is not None:
                raise handler.exception()
            n += 1
            wait = 0.0
        return n

    def spin_once(self, timeout_s: float = 0.1) -> int:
        timeout_ns = int(timeout_s * NS)
        due = self._timers.next_due_ns()
        if not self._sim and due is not None:
            timeout_ns = max(0, min(timeout_ns, due - time.time_ns()))
        n = self._take_ready(timeout_ns / NS)
        n += self._fire_due()
        return n

    def spin(self) -> None:
        while not self._stop and self._context.ok():
            self.spin_once(0.5)

    def spin_until(self, t_end: float, progress: Callable[[float], None] | None = None,
                   wall_timeout_s: float | None = None) -> None:
        spin_until("rclpy", t_end, self.now_ns, self.spin_once, lambda: self._stop, progress, wall_timeout_s)

    def shutdown(self) -> None:
        self._stop = True
        for h in self._nodes:
            h.destroy()
        self._timers.clear()
        if self._clock_node is not None:
            self._executor.remove_node(self._clock_node)
            self._clock_node.destroy_node()
            self._clock_node = None
        self._executor.shutdown()
        if self._context.ok():
            self._context.try_shutdown()
