"""The recorder node: subscribes to every published topic of a run and writes a rosbag2-style
MCAP bag (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` payloads, ``offered_qos_profiles``).

It is an ordinary node (subscriptions only, through :class:`NodeHandle`), so it records on
any backend. The topic list comes from the transport's graph (``published_topics()``:
topic -> (message class, offered QoS of each publisher)) or is passed in explicitly.

Times, as rosbag2 Jazzy's recorder: log time = the recorder's clock when the message arrives
(simulated time on a simulated clock); publish time = the writer's source timestamp (DDS:
the sample's ``source_timestamp``; in-process: the bus clock at delivery, which is the
publish time there), never the header stamp. At close the ``rosbag2`` metadata record gets
``serialized_metadata`` (the bag's BagMetadata YAML), as Jazzy's writer does. Messages are written in arrival order, which on the in-process
backend is the order every other subscriber saw them in: replay depends on it.
"""

from __future__ import annotations

import json
import sys
from functools import partial
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from fitorobot_nav.bags import ros2
from fitorobot_nav.bags.mcap_format import BagWriter
from fitorobot_nav.runtime.api import NodeHandle, QoS

TopicTable = Mapping[str, tuple[type, Sequence[QoS]]]
RUN_METADATA = "fitorobot_nav"  # MCAP metadata record with the run's options and parameters
ROSBAG2_METADATA = "rosbag2"  # MCAP metadata record rosbag2_storage_mcap reads (serialized_metadata)


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n:.1f} GB"


class Recorder:
    def __init__(self, node: NodeHandle, writer: BagWriter, topics: TopicTable,
                 exclude: Sequence[str] = (), clock_ns: Callable[[], int] | None = None) -> None:
        self.node, self.writer = node, writer
        self.topics: dict[str, str] = {}
        self._rows: dict[int, tuple[str, str, tuple[QoS, ...], str]] = {}  # channel -> bag metadata row
        self._counts: dict[int, int] = {}
        self._t0: int | None = None
        self._t1: int | None = None
        #: why the recording stopped early (a full disk: the message names the file), or None
        self.error: str | None = None
        now_ns: Callable[[], int] | None = getattr(node, "now_ns", None)
        self._node_now: Callable[[], int] = now_ns if callable(now_ns) else (lambda: round(node.now() * 1e9))
        self._now_ns: Callable[[], int] = (clock_ns if clock_ns is not None else now_ns if callable(now_ns)
                                           else (lambda: round(node.now() * 1e9)))
        # Jazzy's SequentialWriter::open writes a first record before any topic exists
        self._write_bag_metadata()
        for topic in sorted(topics):
            if topic in exclude:
                continue
            cls, offered = topics[topic]
            name, enc, data = ros2.schema_of(cls)
            thash = ros2.type_hash(cls)
            cid = writer.add_channel(topic, name, enc, data, ros2.MESSAGE_ENCODING,
                                     {"offered_qos_profiles": ros2.qos_yaml(offered), "topic_type_hash": thash})
            self._rows[cid], self._counts[cid] = (topic, name, tuple(offered), thash), 0
            node.create_subscription(cls, topic, partial(self._on_message, cid), ros2.subscription_qos(offered))
            self.topics[topic] = name

    def _on_message(self, channel_id: int, msg: Any) -> None:
        if self.writer.closed:
            return
        log_ns = self._now_ns()
        info = getattr(msg, "sample_info", None)  # DDS samples carry the writer's source timestamp
        source = getattr(info, "source_timestamp", None)
        pub_ns = int(source) if isinstance(source, int) and source >= 0 else self._node_now()
        try:
            self.writer.write(channel_id, log_ns, pub_ns, ros2.encode(msg))
        except OSError as exc:  # a full disk: the bag stops here, the run and its --out go on
            self._fail(exc)
            return
        self._counts[channel_id] += 1
        self._t0 = log_ns if self._t0 is None else min(self._t0, log_ns)
        self._t1 = log_ns if self._t1 is None else max(self._t1, log_ns)

    def bag_metadata(self) -> str:
        """The bag's rosbag2 BagMetadata YAML so far (``serialized_metadata``)."""
        # no message yet: std::chrono::nanoseconds::max(), as SequentialWriter::init_metadata
        t0 = self._t0 if self._t0 is not None else 2**63 - 1
        return ros2.bag_metadata_yaml(
            file_name=self.writer.path.name,
            topics=[(*self._rows[c], self._counts[c]) for c in sorted(self._rows, key=lambda c: self._rows[c][0])],
            starting_time_ns=t0, duration_ns=(self._t1 if self._t1 is not None else t0) - t0,
            message_count=sum(self._counts.values()))

    def _write_bag_metadata(self) -> None:
        if not self.writer.closed:
            self.writer.add_metadata(ROSBAG2_METADATA, {"serialized_metadata": self.bag_metadata()})

    # ------------------------------------------------------------------ status and closing

    @property
    def messages(self) -> int:
        return self.writer.messages

    def status(self) -> str:
        """Short progress text: messages, payload bytes recorded and bytes on disk so far (the
        chunk being filled reaches the disk compressed when it is full)."""
        w = self.writer
        return f"bag {w.messages} msgs, {human_bytes(w.payload_bytes)} data, {human_bytes(w.file_bytes())} on disk"

    def _fail(self, exc: OSError) -> None:
        self.error = f"writing {self.writer.tmp_path} failed ({exc.strerror or exc})"
        tmp = self.writer.abort()
        print(f"fitorobot-nav: recording stopped: {self.error}; {self.writer.messages} messages up to "
              f"t = {(self.writer.last_log_time_ns or 0) / 1e9:.3f} s kept in {tmp}; the run goes on", file=sys.stderr)

    def close(self) -> Path:
        """The finished bag; after a write error (:attr:`error`) the ``.part`` file it left."""
        if self.error is None:
            try:
                self._write_bag_metadata()
                return self.writer.close()
            except OSError as exc:
                self._fail(exc)
        return self.writer.tmp_path

    def entry(self, bag: Path, **extra: Any) -> dict[str, Any]:
        """The run summary's ``recording`` entry (``error`` when the bag stopped early)."""
        try:
            size = bag.stat().st_size
        except OSError:
            size = 0
        return {"path": str(bag), "messages": self.messages, "bytes": size, "topics": len(self.topics), **extra,
                **({"error": self.error} if self.error is not None else {})}

    def abort(self, reason: str) -> Path:
        """Finish the file under its temporary name and say so on stderr."""
        try:
            self._write_bag_metadata()
        except Exception:  # a broken writer: keep what is on disk
            pass
        tmp = self.writer.abort()
        print(f"fitorobot-nav: recording interrupted ({reason}): {self.writer.messages} messages up to "
              f"t = {(self.writer.last_log_time_ns or 0) / 1e9:.3f} s kept in {tmp} (not renamed to "
              f"{self.writer.path}); 'fitorobot-nav replay {tmp}' reads it", file=sys.stderr)
        return tmp


def graph_topics(bus: Any, node: Any) -> dict[str, tuple[type, tuple[QoS, ...]]]:
    """topic -> (message class, offered QoS) of every published topic, from the transport's
    ``published_topics()`` or the node's ``get_topic_names_and_types()`` (TopicInfo rows of
    name, type_name, qos, as rclpy's graph queries give them)."""
    import fitorobot_msgs_py as fm

    graph = getattr(bus, "published_topics", None)
    if callable(graph):
        return {t: (cls, tuple(q)) for t, (cls, q) in graph().items()}
    query = getattr(node, "get_topic_names_and_types", None)
    if not callable(query):
        raise TypeError(f"transport {getattr(bus, 'name', bus)!r} cannot list its topics: pass topics=")
    out: dict[str, tuple[type, tuple[QoS, ...]]] = {}
    for info in query():
        try:
            cls = fm.get_type(info.type_name)
        except KeyError:  # a type this package does not know cannot be encoded: skip it
            continue
        prev = out.get(info.name)
        out[info.name] = (cls, (*prev[1], info.qos) if prev else (info.qos,))
    return out


def start_recording(bus: Any, path: Path | str, *, run_info: Mapping[str, Any] | None = None,
                    topics: TopicTable | None = None, node_name: str = "recorder",
                    compression: str = "zstd", exclude: Sequence[str] = (),
                    clock_ns: Callable[[], int] | None = None) -> Recorder:
    """Create a recorder node on ``bus`` that records every topic of the graph into ``path``.

    Call it after the other nodes are built (so their publishers are known) and before the
    run spins. ``run_info`` (JSON-serialisable) goes into the ``fitorobot_nav`` metadata
    record, where ``replay`` finds the run's options and parameters. The backend must offer
    ``published_topics()`` unless ``topics`` is given (the launcher of a multi-process run
    passes the configured graph's table). ``clock_ns`` is the clock of the log times
    (default: the recorder node's clock); a launcher that drives /clock passes its simulated
    time, as ``ros2 bag record --use-sim-time`` records /clock time.
    """
    node = bus.create_node(node_name)
    if topics is None:
        topics = graph_topics(bus, node)
    metadata: dict[str, dict[str, str]] = {}
    if run_info is not None:
        metadata[RUN_METADATA] = {k: json.dumps(v, sort_keys=True) for k, v in run_info.items()}
    writer = BagWriter(path, profile=ros2.PROFILE, compression=compression, metadata=metadata)
    try:
        return Recorder(node, writer, topics, exclude, clock_ns)
    except Exception:
        writer.abort()
        raise
