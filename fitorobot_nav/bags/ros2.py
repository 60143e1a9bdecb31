"""The ROS 2 encodings of a bag, apart from the MCAP container (``mcap_format``).

- messages: ``cdr`` (XCDR1, little-endian, with the 4-byte encapsulation header) through
  ``fitorobot_msgs_py``;
- schemas: ``ros2msg`` text (the definition, then each dependency after a line of 80 '=');
- channel metadata ``offered_qos_profiles``: the YAML rosbag2 (Jazzy, metadata version 9)
  writes, i.e. yaml-cpp's ``Dump`` of a sequence of QoS maps with string policy values
  [ros2/rosbag2@jazzy: rosbag2_storage/src/rosbag2_storage/qos.cpp].
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

import yaml

import fitorobot_msgs_py as fm
from fitorobot_nav.runtime.api import QoS

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
ROS_DISTRO = "jazzy"

# RMW_DURATION_INFINITE as rmw reports it for a discovered endpoint: {sec: INT64_MAX / 1e9, nsec}
INFINITE_DURATION = (9223372036, 854775807)


def schema_of(cls: type) -> tuple[str, str, bytes]:
    """(schema name 'pkg/msg/Type', encoding 'ros2msg', full definition text as UTF-8)."""
    return fm.ros_type_name(cls), SCHEMA_ENCODING, fm.msg_definition(cls).encode("utf-8")


def encode(msg: Any) -> bytes:
    """ROS 2 CDR payload, encapsulation header included (as rosbag2 stores it)."""
    return fm.serialize(msg)


def message_class(schema_name: str) -> type | None:
    """The fitorobot_msgs_py class for a schema name, or None if the package has none."""
    try:
        return fm.get_type(schema_name)
    except KeyError:
        return None


def schema_mismatch(cls: type, encoding: str, data: bytes) -> str | None:
    """Why a bag's schema (its encoding and definition text) is not ``cls``'s, or None if it is.
    The texts are compared as message definitions, parsed by rosbags' ros2msg parser (the
    field names and types of the type and of each dependency), so that comments and layout
    do not count and a renamed field, a changed type or a dropped field does."""
    from rosbags.typesys import get_types_from_msg

    name, want_enc, want = schema_of(cls)
    if encoding != want_enc:
        return f"schema encoding {encoding!r}, expected '{want_enc}'"
    if data == want:
        return None
    try:
        got = get_types_from_msg(data.decode("utf-8"), name)
    except Exception as exc:  # unreadable text: not this type's definition
        return f"schema text of {name} cannot be parsed ({type(exc).__name__}: {' '.join(str(exc).split())[:120]})"
    ours = get_types_from_msg(want.decode("utf-8"), name)
    for t in sorted(set(ours) | set(got)):
        if got.get(t) != ours.get(t):
            return (f"schema text of {name} differs from this version's definition of {t}"
                    if t in got and t in ours else f"schema text of {name} {'lacks' if t in ours else 'adds'} {t}")
    return None


def decode(cls: type, data: bytes | memoryview) -> Any:
    return fm.deserialize(cls, data)


def header_stamp_ns(msg: Any) -> int | None:
    """The message's own time stamp (std_msgs/Header or rosgraph_msgs/Clock), if it has one."""
    h = getattr(msg, "header", None)
    if h is not None and isinstance(getattr(h, "stamp", None), fm.Time):
        return fm.nanoseconds_from_time(h.stamp)
    if isinstance(msg, fm.Clock):
        return fm.nanoseconds_from_time(msg.clock)
    return None


def _duration(d: tuple[int, int], indent: str) -> str:
    return f"\n{indent}  sec: {d[0]}\n{indent}  nsec: {d[1]}"


def qos_yaml(profiles: Iterable[QoS]) -> str:
    """``offered_qos_profiles`` for the given publisher QoS, byte for byte as rosbag2 writes it.

    history/depth are the publishers' real settings (a ROS recorder, which sees publishers
    only through discovery, writes what the rmw reports); deadline, lifespan and lease
    duration are infinite and liveliness automatic, as every publisher here offers.
    """
    items = []
    for q in profiles:
        lines = [
            "- history: keep_last",
            f"  depth: {int(q.depth)}",
            f"  reliability: {q.reliability}",
            f"  durability: {q.durability}",
            "  deadline:" + _duration(INFINITE_DURATION, "  "),
            "  lifespan:" + _duration(INFINITE_DURATION, "  "),
            "  liveliness: automatic",
            "  liveliness_lease_duration:" + _duration(INFINITE_DURATION, "  "),
            "  avoid_ros_namespace_conventions: false",
        ]
        items.append("\n".join(lines))
    return "\n".join(items) if items else "[]"  # yaml-cpp dumps an empty sequence as []


def parse_qos_yaml(text: str) -> list[QoS]:
    """QoS profiles back from ``offered_qos_profiles`` (history other than keep_last -> depth 10)."""
    out = []
    for item in yaml.safe_load(text) or []:
        depth = int(item.get("depth", 10)) if item.get("history") == "keep_last" else 10
        out.append(QoS(depth=depth or 10, reliability=str(item["reliability"]), durability=str(item["durability"])))
    return out


def subscription_qos(offered: Sequence[QoS]) -> QoS:
    """The QoS a recorder requests so that it matches every publisher (rosbag2's
    adapt_request_to_offers): reliable only if all offer reliable, transient_local only if
    all offer it; a deep queue so a slow writer does not drop messages."""
    reliable = bool(offered) and all(q.reliability == "reliable" for q in offered)
    latched = bool(offered) and all(q.durability == "transient_local" for q in offered)
    return QoS(depth=1000, reliability="reliable" if reliable else "best_effort",
               durability="transient_local" if latched else "volatile")


# ---------------------------------------------------------------------- rosbag2 bag metadata

#: rosbag2_storage BagMetadata version Jazzy writes (string QoS policies from version 9)
METADATA_VERSION = 9
STORAGE_IDENTIFIER = "mcap"


def type_hash(cls: type) -> str:
    """RIHS01 hash of a message class (``topic_type_hash`` channel metadata, REP 2011)."""
    return fm.type_hash(cls)


def _yaml_scalar(v: Any) -> str:
    """A scalar as yaml-cpp's emitter writes it: plain where possible, "" for empty, ~ for null."""
    if v is None:
        return "~"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    s = str(v)
    if s == "":
        return '""'
    if s != s.strip() or s[0] in "-?:,[]{}#&*!|>'\"%@`" or ": " in s or " #" in s or s.lower() in (
            "~", "null", "true", "false", "yes", "no", "on", "off", "y", "n"):
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return s


def _yaml_block(node: Any, indent: int) -> list[str]:
    """Lines of yaml-cpp's block-style Dump (maps in insertion order, a sequence inside a map
    indented by two, empty sequences as [])."""
    pad = " " * indent
    out: list[str] = []
    if isinstance(node, dict):
        for k, v in node.items():
            if isinstance(v, dict) and v:
                out.append(f"{pad}{k}:")
                out += _yaml_block(v, indent + 2)
            elif isinstance(v, list) and v:
                out.append(f"{pad}{k}:")
                out += _yaml_block(v, indent + 2)
            elif isinstance(v, list):
                out.append(f"{pad}{k}: []")
            elif isinstance(v, dict):
                out.append(f"{pad}{k}: ~")  # an empty std::unordered_map encodes as a null node
            else:
                out.append(f"{pad}{k}: {_yaml_scalar(v)}")
    else:
        for item in node:
            if isinstance(item, (dict, list)) and item:
                sub = _yaml_block(item, indent + 2)
                sub[0] = f"{pad}- " + sub[0][indent + 2:]
                out += sub
            else:
                out.append(f"{pad}- {_yaml_scalar(item)}")
    return out


def _qos_node(q: QoS) -> dict[str, Any]:
    inf = {"sec": INFINITE_DURATION[0], "nsec": INFINITE_DURATION[1]}
    return {"history": "keep_last", "depth": int(q.depth), "reliability": q.reliability,
            "durability": q.durability, "deadline": dict(inf), "lifespan": dict(inf),
            "liveliness": "automatic", "liveliness_lease_duration": dict(inf),
            "avoid_ros_namespace_conventions": False}


def bag_metadata_yaml(*, file_name: str, topics: Sequence[tuple[str, str, Sequence[QoS], str, int]],
                      starting_time_ns: int, duration_ns: int, message_count: int) -> str:
    """``serialized_metadata`` of the ``rosbag2`` MCAP metadata record: yaml-cpp's Dump of
    ``YAML::convert<BagMetadata>::encode`` as Jazzy's SequentialWriter passes it to
    ``MCAPStorage::update_metadata`` at close [ros2/rosbag2@jazzy: rosbag2_storage/yaml.hpp,
    rosbag2_storage_mcap/src/mcap_storage.cpp]. ``topics``: (name, type, offered QoS of each
    publisher, RIHS01 type hash, message count). The same text under a
    ``rosbag2_bagfile_information`` key is a rosbag2 ``metadata.yaml``."""
    node = {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_IDENTIFIER,
        "duration": {"nanoseconds": int(duration_ns)},
        "starting_time": {"nanoseconds_since_epoch": int(starting_time_ns)},
        "message_count": int(message_count),
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": typ, "serialization_format": MESSAGE_ENCODING,
                                "offered_qos_profiles": [_qos_node(q) for q in qos],
                                "type_description_hash": thash},
             "message_count": int(n)}
            for name, typ, qos, thash, n in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": int(starting_time_ns)},
                   "duration": {"nanoseconds": int(duration_ns)}, "message_count": int(message_count)}],
        "custom_data": {},
        "ros_distro": ROS_DISTRO,
    }
    return "\n".join(_yaml_block(node, 0))
