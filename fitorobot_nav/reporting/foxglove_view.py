"""Live view of a run in Foxglove: every topic served through the Foxglove SDK's WebSocket
server (PyPI ``foxglove-sdk``) on localhost, in ROS 2 message schemas (``ros2msg`` schema text,
``cdr`` payloads with the encapsulation header: what rosbag2 MCAP bags hold), so Foxglove's
panels (Image, 3D with /tf, Plot, Raw Messages) show it as they would a ROS 2 robot.

The bridge is an ordinary node subscribing to every topic of the graph, like the recorder; it
only reads, so the run's numbers are unchanged (tests/test_foxglove.py). A message is
serialised only while a client subscribes to its channel, except on a latched topic (offered
transient_local, e.g. /tf_static): its last message is kept and sent to each client that
subscribes later, as a transient-local DDS reader would get it. Log times are the message's
header stamp (the simulated time it was made: in-process it is the delivery time, across
processes the stamp is what the launcher's clock cannot give to the millisecond), else the
bus clock or the ``clock_ns`` the launcher gives (its simulated /clock).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from functools import partial
from typing import Any

import fitorobot_msgs_py as fm
from fitorobot_nav.bags import ros2
from fitorobot_nav.bags.recorder import graph_topics
from fitorobot_nav.runtime.api import QoS

DEFAULT_PORT = 8765
LATCHED_PER_TOPIC = 64  # publishers of one latched topic whose last message is kept
GRAPH_POLL_S = 1.0  # how often a discovered graph is looked at again for new topics


class FoxgloveView:
    """One WebSocket server (its own SDK Context, so two views never share channels)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", server_listener: Any = None) -> None:
        import foxglove

        if not 0 <= int(port) <= 65535:
            raise ValueError(f"--foxglove port {port} is outside 0..65535")
        self._fg = foxglove
        self.context = foxglove.Context()
        #: latched channel id -> {publisher: (its last payload, log time)}, sent again to a client
        #: that subscribes later (as a transient-local reader gets each writer's last sample)
        self.latched: dict[int, dict[Any, tuple[bytes, int]]] = {}
        self._by_id: dict[int, Any] = {}
        self.server = foxglove.start_server(name="fitorobot-nav", host=host, port=int(port), context=self.context,
                                            server_listener=_Listener(self, server_listener))
        self.port: int = int(self.server.port)
        self.host = host
        self.channels: dict[str, Any] = {}
        self.sent = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def attach(self, bus: Any, topics: Mapping[str, tuple[type, Sequence[QoS]]] | None = None,
               clock_ns: Callable[[], int] | None = None, exclude: Sequence[str] = (),
               also: Mapping[str, tuple[type, Sequence[QoS]]] | None = None) -> None:
        """A bridge node on ``bus`` for every topic of its graph (or of ``topics``), and of
        ``also`` (topics that get their publishers later, e.g. a replay's played topics)."""
        node = bus.create_node("foxglove_bridge")
        table: dict[str, tuple[type, Sequence[QoS]]] = dict(graph_topics(bus, node) if topics is None else topics)
        for topic, row in (also or {}).items():
            table.setdefault(topic, row)
        now = clock_ns if clock_ns is not None else getattr(node, "now_ns", None) or (lambda: round(node.now() * 1e9))
        self._bridge(node, table, now, exclude)
        if topics is None and not callable(getattr(bus, "published_topics", None)):
            # a discovered graph (DDS, rclpy): a writer discovered after this call (a loaded
            # machine's late SEDP, a node started later) gets its channel at the next look, as
            # foxglove_bridge polls the ROS graph
            node.create_timer(GRAPH_POLL_S, lambda: self._bridge(node, graph_topics(bus, node), now, exclude))

    def _bridge(self, node: Any, table: Mapping[str, tuple[type, Sequence[QoS]]], now: Callable[[], int],
                exclude: Sequence[str]) -> None:
        """A channel and a subscription for each topic of ``table`` not bridged yet."""
        for topic in sorted(table):
            if topic in exclude or topic in self.channels:
                continue
            cls, offered = table[topic]
            name, encoding, data = ros2.schema_of(cls)
            ch = self._fg.Channel(topic, schema=self._fg.Schema(name=name, encoding=encoding, data=data),
                                  message_encoding=ros2.MESSAGE_ENCODING, context=self.context)
            self.channels[topic] = ch
            self._by_id[ch.id()] = ch
            latched = any(q.durability == "transient_local" for q in offered)
            node.create_subscription(cls, topic, partial(self._on_message, ch, now, latched),
                                     ros2.subscription_qos(offered))

    def _on_message(self, channel: Any, now: Callable[[], int], latched: bool, msg: Any) -> None:
        subscribed = channel.has_sinks()
        if not (subscribed or latched):
            return
        stamp = ros2.header_stamp_ns(msg)
        data, t = fm.serialize(msg), int(now()) if stamp is None else stamp
        if latched:
            kept = self.latched.setdefault(channel.id(), {})
            kept[_publisher(msg)] = (data, t)
            while len(kept) > LATCHED_PER_TOPIC:
                kept.pop(next(iter(kept)))
        if subscribed:  # a client subscribed
            channel.log(data, log_time=t)
            self.sent += 1

    def _on_subscribe(self, channel_id: int) -> None:
        """A client subscribed: a latched channel's last message goes out again (the clients
        subscribed before get it once more, as after a transient-local writer's re-publish)."""
        ch = self._by_id.get(channel_id)
        if ch is None:
            return
        for data, t in list(self.latched.get(channel_id, {}).values()):
            ch.log(data, log_time=t)
            self.sent += 1

    def close(self) -> None:
        self.server.stop()


class _Listener:
    """The server's callbacks: latched channels on subscribe, then the caller's listener (if any)."""

    def __init__(self, view: FoxgloveView, user: Any) -> None:
        self._view, self._user = view, user

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if self._user is not None and hasattr(self._user, "on_subscribe"):
            self._user.on_subscribe(client, channel)
        self._view._on_subscribe(int(channel.id))

    def __getattr__(self, name: str) -> Any:  # every other callback: the caller's, or nothing
        if not name.startswith("on_"):
            raise AttributeError(name)
        return getattr(self._user, name, None) or (lambda *a, **k: None)


def _publisher(msg: Any) -> Any:
    """Which publisher a latched message stands for: the DDS writer where the sample says so;
    in process, for /tf_static (one message per node), its child frames."""
    info = getattr(msg, "sample_info", None)
    handle = getattr(info, "publication_handle", None)
    if handle is not None:
        return handle
    transforms = getattr(msg, "transforms", None)
    return tuple(sorted(t.child_frame_id for t in transforms)) if transforms is not None else None


def bag_topics(path: Any) -> dict[str, tuple[type, list[QoS]]]:
    """topic -> (message class, offered QoS) of a bag's channels (from its summary), for the
    replay view; channels of types this package does not know are left out."""
    from mcap.reader import make_reader

    out: dict[str, tuple[type, list[QoS]]] = {}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        return out
    for ch in summary.channels.values():
        sc = summary.schemas.get(ch.schema_id)
        cls = ros2.message_class(sc.name) if sc is not None else None
        if cls is not None:
            qos = ros2.parse_qos_yaml(ch.metadata.get("offered_qos_profiles", "[]"))
            out[ch.topic] = (cls, qos or [QoS()])
    return out
