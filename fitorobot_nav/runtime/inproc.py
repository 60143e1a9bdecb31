"""In-process backend: one executor, a simulated clock, deterministic order.

Time is kept in integer nanoseconds. Timers fire in order of (due time, creation
order); each callback's published messages are queued and delivered FIFO to the
subscriptions in creation order before the next timer fires. Nothing depends on
wall time, so a seed fixes the run; it runs as fast as the callbacks allow.
A /clock message (rosgraph_msgs/Clock) is published at ``clock_rate_hz`` whenever /clock has
a subscription (a recorder, a test): the executor is the simulated clock (what
``use_sim_time`` means on the other backends).

QoS: by default (``qos="ideal"``) every message reaches every subscription, whatever
its QoS, so the deterministic run is the reference. With ``qos="honoured"`` the
subscriptions behave as DDS readers do: each keeps at most ``depth`` undelivered
messages (keep_last, oldest dropped), a reliable reader gets nothing from a best-effort
writer (incompatible QoS, warned once), best-effort samples are lost with probability
``best_effort_loss`` (seeded by ``loss_seed``), and transient-local writers replay their
last ``depth`` delivered messages to a new transient-local subscription.
"""

from __future__ import annotations

import heapq
import sys
from collections import defaultdict, deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from fitorobot_msgs_py import ros_type_name
from fitorobot_nav.runtime.api import QOS_DEFAULT, QoS, ScheduledNode, TopicInfo
from fitorobot_nav.runtime.api import PeriodicTimer as _Timer

NS = 1_000_000_000


class _Subscription:
    __slots__ = ("bus", "topic", "callback", "qos", "node", "alive", "queue")

    def __init__(self, bus: InProcTransport, topic: str, callback: Callable[[Any], None], qos: QoS, node: str) -> None:
        self.bus, self.topic, self.callback, self.qos, self.node = bus, topic, callback, qos, node
        self.alive = True
        self.queue: deque[Any] = deque(maxlen=qos.depth)

    def destroy(self) -> None:
        if self.alive:
            self.alive = False
            self.bus._subs[self.topic] = [s for s in self.bus._subs[self.topic] if s is not self]


class _Publisher:
    def __init__(self, bus: InProcTransport, topic: str, msg_type: type, qos: QoS, node: str) -> None:
        self._bus, self.topic, self.msg_type, self.qos, self.node = bus, topic, msg_type, qos, node
        self.alive = True
        self.history: deque[Any] = deque(maxlen=qos.depth)  # transient_local replay

    def publish(self, msg: Any) -> None:
        if not self.alive:
            raise RuntimeError(f"{self.node}: publisher on {self.topic} was destroyed")
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.topic}: expected {self.msg_type.__name__}, got {type(msg).__name__}")
        self._bus._publish(self, msg)

    def get_subscription_count(self) -> int:
        """Live subscriptions on this publisher's topic (rclpy's Publisher.get_subscription_count)."""
        return sum(1 for s in self._bus._subs.get(self.topic, ()) if s.alive)

    def destroy(self) -> None:
        if self.alive:
            self.alive = False
            self._bus._pubs[self.topic].remove(self)


class _NodeHandle(ScheduledNode):
    _bus: InProcTransport

    def create_publisher(self, msg_type: type, topic: str, qos: QoS = QOS_DEFAULT) -> _Publisher:
        self._check()
        self._bus._check_type(topic, msg_type)
        pub = _Publisher(self._bus, topic, msg_type, qos, self.name)
        self._bus._pubs[topic].append(pub)
        self._handles.append(pub)
        return pub

    def create_subscription(self, msg_type: type, topic: str, callback: Callable[[Any], None],
                            qos: QoS = QOS_DEFAULT) -> _Subscription:
        self._check()
        self._bus._check_type(topic, msg_type)
        sub = _Subscription(self._bus, topic, callback, qos, self.name)
        # a new list: a drain iterating the old one is not disturbed
        self._bus._subs[topic] = [*self._bus._subs[topic], sub]
        self._handles.append(sub)
        if qos.durability == "transient_local":
            for pub in self._bus._pubs.get(topic, ()):
                if pub.qos.durability == "transient_local":
                    for msg in pub.history:
                        self._bus._queue.append((topic, msg, pub, sub))
        return sub

    def now(self) -> float:
        return self._bus._now_ns / NS

    def log(self, level: str, message: str) -> None:
        self._bus.logs.append((self._bus._now_ns / NS, self.name, level, message))
        if level in ("warn", "error") and self._bus.echo_logs:
            print(f"[{level.upper()}] [{self._bus._now_ns / NS:.3f}] [{self.name}]: {message}", file=sys.stderr)


class InProcTransport:
    name = "inproc"

    def __init__(self, clock_rate_hz: float = 100.0, echo_logs: bool = True, qos: str = "ideal",
                 best_effort_loss: float = 0.0, loss_seed: int = 0) -> None:
        if qos not in ("ideal", "honoured"):
            raise ValueError(f"inproc qos mode {qos!r} is not 'ideal' or 'honoured'")
        if not 0.0 <= best_effort_loss < 1.0:
            raise ValueError(f"best_effort_loss {best_effort_loss} not in [0, 1)")
        self.qos_mode = qos
        self._honour = qos == "honoured"
        self._loss = best_effort_loss
        self._loss_rng = np.random.Generator(np.random.PCG64(loss_seed))
        self._now_ns = 0
        self._seq = 0
        self._heap: list[tuple[int, int, _Timer]] = []
        # (topic, msg, publisher, only-this-subscription or None)
        self._queue: deque[tuple[str, Any, _Publisher, _Subscription | None]] = deque()
        self._subs: dict[str, list[_Subscription]] = defaultdict(list)
        self._pubs: dict[str, list[_Publisher]] = defaultdict(list)
        self._types: dict[str, type] = {}
        self._warned: set[tuple[str, str, str]] = set()
        self.logs: list[tuple[float, str, str, str]] = []
        self.echo_logs = echo_logs
        self.delivered = 0
        self.dropped = 0  # honoured mode: overwritten (depth), lost (best effort) or unmatched
        if clock_rate_hz > 0:
            from fitorobot_msgs_py import Clock, time_from_sec

            clock_node = self.create_node("clock")
            pub = clock_node.create_publisher(Clock, "/clock")

            def tick() -> None:
                # a message only for a listener (a recorder, a test): nothing else can see it,
                # and building 100 a second is a few per cent of a run's wall time
                if any(s.alive for s in self._subs.get("/clock", ())):
                    pub.publish(Clock(clock=time_from_sec(self._now_ns / NS)))

            clock_node.create_timer(1.0 / clock_rate_hz, tick)

    def _check_type(self, topic: str, msg_type: type) -> None:
        known = self._types.setdefault(topic, msg_type)
        if known is not msg_type:
            raise TypeError(f"topic {topic} already carries {known.__name__}, not {msg_type.__name__}")

    def _add_timer(self, timer: _Timer) -> None:
        # first firing one period after creation, like rclpy timers
        heapq.heappush(self._heap, (self._now_ns + timer.period_ns, self._seq, timer))
        self._seq += 1

    def create_node(self, name: str, parameters: Mapping[str, Any] | None = None) -> _NodeHandle:
        return _NodeHandle(self, name, dict(parameters or {}))

    def published_topics(self) -> dict[str, tuple[type, tuple[QoS, ...]]]:
        """Every topic with at least one publisher: its type and each publisher's offered QoS
        (what a recorder needs; rclpy's get_publishers_info_by_topic on a real graph)."""
        return {t: (self._types[t], tuple(p.qos for p in pubs)) for t, pubs in self._pubs.items() if pubs}

    def topic_type(self, topic: str) -> type | None:
        """The message class a topic carries (fixed by its first publisher or subscription)."""
        return self._types.get(topic)

    def subscribed_topics(self) -> frozenset[str]:
        """Every topic with at least one subscription (what a bag player needs to feed)."""
        return frozenset(t for t, subs in self._subs.items() if any(s.alive for s in subs))

    def run_events(self, events: Iterable[tuple[int, Callable[[], None]]],
                   progress: Callable[[float], None] | None = None) -> None:
        """Run externally timed callbacks (a bag player) on the simulated clock, interleaved
        with the timers: event (t_ns, cb) runs at exactly t_ns, after every timer due
        before t_ns and before any timer due at t_ns; what it publishes is delivered
        before anything else runs. Event times must not decrease."""
        heap = self._heap
        next_report = 0
        for t_ns, cb in events:
            if t_ns < self._now_ns:
                raise ValueError(f"event at {t_ns} ns is before the clock ({self._now_ns} ns)")
            while heap and heap[0][0] < t_ns:
                self._fire_next()
            self._now_ns = t_ns
            cb()
            self._drain()
            if progress is not None and t_ns >= next_report:
                progress(t_ns / NS)
                next_report = t_ns + NS // 2

    def topics(self) -> list[TopicInfo]:
        return [TopicInfo(t, ros_type_name(self._types[t]), pubs[0].qos)
                for t, pubs in sorted(self._pubs.items()) if pubs]

    def _publish(self, pub: _Publisher, msg: Any) -> None:
        self._queue.append((pub.topic, msg, pub, None))

    def _drain(self) -> None:
        if self._honour:
            self._drain_honoured()
            return
        q, subs = self._queue, self._subs
        while q:
            topic, msg, pub, only = q.popleft()
            if only is not None:
                if only.alive:
                    only.callback(msg)
                    self.delivered += 1
                continue
            if pub.qos.durability == "transient_local":
                pub.history.append(msg)
            for sub in subs.get(topic, ()):
                if sub.alive:
                    sub.callback(msg)
                    self.delivered += 1

    def _drain_honoured(self) -> None:
        # stage 1: every queued message goes into the bounded queue of each matching reader
        # (keep_last: the oldest is overwritten); stage 2: readers take FIFO
        tokens: deque[_Subscription] = deque()
        while self._queue or tokens:
            while self._queue:
                topic, msg, pub, only = self._queue.popleft()
                if only is None and pub.qos.durability == "transient_local":
                    pub.history.append(msg)
                for sub in ([only] if only is not None else self._subs.get(topic, ())):
                    if not sub.alive:
                        continue
                    if not sub.qos.compatible_with_offer(pub.qos):
                        self.dropped += 1
                        key = (topic, pub.node, sub.node)
                        if key not in self._warned:
                            self._warned.add(key)
                            self._log_bus(f"incompatible QoS on {topic}: {sub.node} requests {sub.qos}, "
                                          f"{pub.node} offers {pub.qos}; nothing is delivered")
                        continue
                    if "best_effort" in (sub.qos.reliability, pub.qos.reliability) and self._loss > 0 \
                            and self._loss_rng.random() < self._loss:
                        self.dropped += 1
                        continue
                    if len(sub.queue) == sub.queue.maxlen:
                        self.dropped += 1
                    sub.queue.append(msg)
                    tokens.append(sub)
            if tokens:
                sub = tokens.popleft()
                if sub.alive and sub.queue:
                    sub.callback(sub.queue.popleft())
                    self.delivered += 1

    def _log_bus(self, message: str) -> None:
        self.logs.append((self._now_ns / NS, "inproc", "warn", message))
        if self.echo_logs:
            print(f"[WARN] [{self._now_ns / NS:.3f}] [inproc]: {message}", file=sys.stderr)

    def _fire_next(self) -> int | None:
        """Fire the earliest timer and deliver what it published; its due time, or None
        for a cancelled timer (dropped). The re-queued timer keeps its creation order
        among timers due at the same time."""
        due, seq, timer = heapq.heappop(self._heap)
        if timer._canceled:
            return None
        self._now_ns = due
        timer.callback()
        self._drain()
        if not timer._canceled:
            heapq.heappush(self._heap, (due + timer.period_ns, seq, timer))
        return due

    def spin_until(self, t_end: float, progress: Callable[[float], None] | None = None) -> None:
        end_ns = round(t_end * NS)
        heap = self._heap
        next_report = 0
        # messages published outside callbacks (constructors) go out with the first timer's
        while heap and heap[0][0] <= end_ns:
            due = self._fire_next()
            if due is None:
                continue
            if progress is not None and due >= next_report:
                progress(due / NS)
                next_report = due + NS // 2
        self._now_ns = max(self._now_ns, end_ns)
        self._drain()  # anything published outside a timer callback (constructors, tests)
        if progress is not None:
            progress(self._now_ns / NS)

    def shutdown(self) -> None:
        self._heap.clear()
        self._queue.clear()
