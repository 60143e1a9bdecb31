"""MCAP bags: what `run --record` writes is read back, every message, by two independent ROS 2
readers (rosbags with its Jazzy type store, mcap-ros2-support) to the values that were
published; the channel metadata is rosbag2's QoS YAML; replay reproduces the estimate
exactly; damaged bags are read up to the damage and the loss is reported."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import fitorobot_msgs_py as fm
from fitorobot_nav.app.cli import main as cli_main
from fitorobot_nav.app.launch import RunOptions, run
from fitorobot_nav.app.replay import ReplayOptions, read_all, replay
from fitorobot_nav.bags import BagWriter, part_path, ros2
from fitorobot_nav.params import ConfigError

SHIPPED = sorted((Path(__file__).resolve().parents[1] / "bags").glob("*.mcap"))
DURATION = 2.0  # s: 10 camera frames, ~1000 messages


def plain(value: Any, cls: type) -> dict[str, Any]:
    """Field values of any decoder's message object (ours, rosbags', mcap_ros2's) as plain
    Python, driven by our field table: uint8[] as bytes, numeric sequences as lists."""
    out: dict[str, Any] = {}
    for f in fm.message_fields(cls):
        v = getattr(value, f.name)
        if f.msg_type is not None:
            out[f.name] = [plain(x, f.msg_type) for x in v] if f.container else plain(v, f.msg_type)
        elif f.container and f.base == "uint8":
            out[f.name] = np.asarray(v, dtype=np.uint8).tobytes() if not isinstance(v, (bytes, bytearray)) else bytes(v)
        elif f.container:
            out[f.name] = [x.item() if hasattr(x, "item") else x for x in v]
        else:
            out[f.name] = v.item() if hasattr(v, "item") else v
    return out


class Tap:
    """Subscribes to every topic on the bus and keeps the published values, in arrival order."""

    def __init__(self) -> None:
        self.got: dict[str, list[dict[str, Any]]] = {}
        self.types: dict[str, type] = {}

    def __call__(self, bus: Any) -> None:
        node = bus.create_node("test_tap")
        for topic, (cls, _) in bus.published_topics().items():
            self.got[topic], self.types[topic] = [], cls
            node.create_subscription(cls, topic, lambda m, topic=topic, cls=cls: self.got[topic].append(plain(m, cls)))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Tap, Any]:
    path = tmp_path_factory.mktemp("bag") / "run.mcap"
    tap = Tap()
    # the kinematic plant: its 4.5 % gravel slip from the start makes wheel odometry's missing
    # slip compensation visible within the short recording (the dynamic plant's slip is
    # smaller while accelerating)
    from fitorobot_nav.app.launch import config_dir

    result = run(RunOptions(duration=DURATION, localization="vo-vc", config=str(config_dir() / "plants" / "kinematic.yaml")),
                 record=path, bus_hooks=[tap])
    return path, tap, result


def test_record_writes_the_final_name_and_reports_it(recorded: tuple[Path, Tap, Any]) -> None:
    path, tap, result = recorded
    assert path.is_file() and not part_path(path).exists()
    rec = result.summary["recording"]
    assert rec["path"] == str(path) and rec["messages"] == sum(map(len, tap.got.values()))
    assert rec["topics"] == len(tap.got) >= 14  # every published topic, images included
    assert {"/groundcam/image_raw", "/pancam/image_raw", "/clock", "/cmd_vel", "/odom"} <= set(tap.got)


def test_recording_does_not_change_the_run(recorded: tuple[Path, Tap, Any]) -> None:
    plain_run = run(RunOptions(duration=DURATION, localization="vo-vc", config=recorded[2].summary["config_file"]))
    for col in ("x_est", "y_est", "th_est", "x_true", "v_r_cmd"):
        assert np.array_equal(plain_run.table[col], recorded[2].table[col])


def test_layout_is_rosbag2s(recorded: tuple[Path, Tap, Any]) -> None:
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    path, tap, _ = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary is not None and summary.statistics is not None
        by_topic = {ch.topic: ch for ch in summary.channels.values()}
        assert set(by_topic) == set(tap.got)
        for topic, ch in by_topic.items():
            sc = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "cdr" and sc.encoding == "ros2msg"
            assert sc.name == fm.ros_type_name(tap.types[topic])
            assert sc.data.decode() == fm.msg_definition(tap.types[topic])
            assert summary.statistics.channel_message_counts[ch.id] == len(tap.got[topic])
        assert summary.statistics.message_count == sum(map(len, tap.got.values()))
        assert len(summary.chunk_indexes) >= 2
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert set(meta["rosbag2"]) == {"serialized_metadata"}  # as Jazzy's MCAPStorage::update_metadata
        assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["ros_distro"] == "jazzy"
        assert json.loads(meta["fitorobot_nav"]["options"])["localization"] == "vo-vc"
        for _, _, msg in reader.iter_messages():
            assert msg.data[:4] == b"\x00\x01\x00\x00"  # CDR_LE encapsulation header
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)  # chunk CRCs written


def test_qos_metadata_is_rosbag2_yaml(recorded: tuple[Path, Tap, Any]) -> None:
    from mcap.reader import make_reader
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability
    from rosbags.rosbag2.metadata import parse_qos

    with open(recorded[0], "rb") as f:
        channels = {ch.topic: ch for ch in make_reader(f).get_summary().channels.values()}
    for topic, ch in channels.items():
        text = ch.metadata["offered_qos_profiles"]
        items = yaml.safe_load(text)
        # one profile per publisher: /node_status has one writer per node, the others one
        # tf: the localiser's and the plant's broadcasters (their QoS: tests/test_tf.py)
        assert len(items) == {"/node_status": 6, "/tf": 2, "/tf_static": 2}.get(topic, 1), topic
        if topic in ("/tf", "/tf_static"):
            continue
        assert all(list(i) == [
            "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"] for i in items)
        # latched: the nodes' counters and the path the planner follows (a late subscriber,
        # a path follower or a viewer, gets it): reliable, transient local, depth 1
        if topic in ("/node_status", "/planner/path"):
            qs = parse_qos(text)
            assert all(q.durability == QosDurability.TRANSIENT_LOCAL and q.depth == 1 for q in qs)
            continue
        (q,) = parse_qos(text)  # rosbags' parser of rosbag2 metadata
        assert q.history == QosHistory.KEEP_LAST and q.liveliness == QosLiveliness.AUTOMATIC
        assert q.durability == QosDurability.VOLATILE
        sensor = topic in ("/groundcam/image_raw", "/pancam/image_raw", "/joint_states", "/slip_sensor", "/radar/velocity", "/imu")
        assert q.reliability == (QosReliability.BEST_EFFORT if sensor else QosReliability.RELIABLE), topic
        assert q.depth == (5 if sensor else 10), topic
        assert (q.deadline.sec, q.deadline.nsec) == (9223372036, 854775807)
    # byte-exact yaml-cpp Dump of rmw_qos_profile_default as offered by a publisher
    assert channels["/cmd_vel"].metadata["offered_qos_profiles"] == (
        "- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n"
        "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: automatic\n"
        "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  avoid_ros_namespace_conventions: false")


def test_rosbags_decodes_every_message_to_the_published_values(recorded: tuple[Path, Tap, Any]) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for cls in fm.project_types():
        store.register(get_types_from_msg(fm.msg_file_text(cls), fm.ros_type_name(cls)))
    path, tap, _ = recorded
    got: dict[str, list[dict[str, Any]]] = {t: [] for t in tap.got}
    with Reader(path) as reader:
        assert {c.topic for c in reader.connections} == set(tap.got)
        for conn in reader.connections:
            assert conn.ext.offered_qos_profiles, conn.topic  # rosbags parsed the QoS metadata
        for conn, _, raw in reader.messages():
            got[conn.topic].append(plain(store.deserialize_cdr(raw, conn.msgtype), tap.types[conn.topic]))
    for topic in tap.got:
        assert got[topic] == tap.got[topic], topic


def test_mcap_ros2_decodes_every_message_to_the_published_values(recorded: tuple[Path, Tap, Any]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, tap, _ = recorded
    got: dict[str, list[dict[str, Any]]] = {t: [] for t in tap.got}
    with open(path, "rb") as f:
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            got[channel.topic].append(plain(msg, tap.types[channel.topic]))
    for topic in tap.got:
        assert got[topic] == tap.got[topic], topic


def test_replay_reproduces_the_recorded_estimate_exactly(recorded: tuple[Path, Tap, Any]) -> None:
    path, tap, _ = recorded
    res = replay(ReplayOptions(bag=path, rate=None, controller=True))
    rep = res.summary["reproduction"]
    for topic in ("odom", "slip", "cmd_vel"):
        assert rep[topic]["identical"], (topic, rep[topic])
    assert rep["odom"]["recorded"] == len(tap.got["/odom"]) > 50
    # against the values the run published (not only the bag's copy of them)
    replayed = [plain(fm.deserialize(fm.Odometry, d), fm.Odometry) for _, d in res.estimates]
    assert replayed == tap.got["/odom"]
    assert res.summary["replay"]["played_topics"]["/groundcam/image_raw"] == len(tap.got["/groundcam/image_raw"])
    assert not res.report.damaged


def test_replay_record_writes_the_replayed_estimate_for_other_tools(recorded: tuple[Path, Tap, Any],
                                                                   tmp_path: Path) -> None:
    """`replay --record OUT.mcap` (issue 18): the new estimate recorded, read back here by
    mcap-ros2-support (not our reader): the same messages, at the same log times, as the
    recorded run's /odom and /cmd_vel (the replay reproduces them exactly)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, _, _ = recorded
    out = tmp_path / "replayed.mcap"
    res = replay(ReplayOptions(bag=path, rate=None, controller=True, record=out, out=tmp_path / "rp"))
    assert res.summary["recording"]["path"] == str(out.absolute()) and out.is_file()
    got: dict[str, list[tuple[int, bytes]]] = {}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            got.setdefault(channel.topic, []).append((message.log_time, message.data))
            assert decoded is not None
    src: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic in ("/odom", "/cmd_vel"):
                src.setdefault(channel.topic, []).append((message.log_time, message.data))
    assert got["/replay/odom"] == src["/odom"] and len(src["/odom"]) > 50
    assert got["/cmd_vel"] == src["/cmd_vel"]
    assert "/replay/slip" in got
    with pytest.raises(ConfigError, match="--overwrite"):
        replay(ReplayOptions(bag=path, rate=None, record=out))


def test_replay_with_another_method_equals_that_method_run_live(tmp_path: Path) -> None:
    """Replaying a vo-vc bag with --localization wheel-odometry gives exactly what a
    wheel-odometry localiser running side by side in the recorded run published."""

    import dataclasses

    from fitorobot_nav.app.launch import load_config

    # the configured localiser (its slip model and filter from config/default.yaml, as the
    # replay rebuilds it from the bag's parameters), switched to wheel odometry
    side = dataclasses.replace(load_config().localiser, method="wheel-odometry", odom_topic="/odom_wheel",
                               slip_topic="/slip_wheel", diagnostics_topic="/localiser_wheel/diagnostics")
    tap = Tap()
    bag = tmp_path / "side.mcap"
    run(RunOptions(duration=DURATION, localization="vo-vc"), extra_localisers={"wheel": side}, record=bag,
        bus_hooks=[tap])
    res = replay(ReplayOptions(bag=bag, rate=None, localization="wheel-odometry"))
    assert res.summary["localization"]["method"] == "wheel-odometry"
    assert "odom" not in res.summary["reproduction"]  # another method: nothing recorded to reproduce
    assert len(tap.got["/odom_wheel"]) > 50
    assert [plain(fm.deserialize(fm.Odometry, d), fm.Odometry) for _, d in res.estimates] == tap.got["/odom_wheel"]
    assert res.summary["localization"]["samples"] == len(tap.got["/odom_wheel"])


# mean position error of the replayed estimate against the bag's ground truth, measured when
# the bags were recorded (they replayed bit-exactly then): threshold 3x
SHIPPED_MEAN_ERROR_M = {"circle_vo-vc_gravel_6s.mcap": 0.0306, "u-shape_vo_sand_4s.mcap": 0.0122,
                        "square_wheel-odometry_grass_20s.mcap": 0.0165}


@pytest.mark.parametrize("bag", SHIPPED, ids=[b.name for b in SHIPPED])
def test_shipped_bags_replay(bag: Path, tmp_path: Path) -> None:
    """The shipped bags read completely and replay; bit-exactness is asserted on a freshly
    recorded bag above, since these stay exact only while the localiser code is unchanged
    (bags/README.md says how to re-record them)."""
    assert cli_main(["replay", str(bag), "--fast", "--quiet", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["bag"]["complete"] and s["bag"]["messages_lost"] == 0
    assert s["localization"]["samples"] > 50
    assert s["localization"]["mean_position_error_m"] < 3 * SHIPPED_MEAN_ERROR_M[bag.name]
    assert set(s["reproduction"]) == {"odom", "slip"}


def test_shipped_bags_are_small() -> None:
    assert {b.name for b in SHIPPED} == set(SHIPPED_MEAN_ERROR_M)
    assert all(b.stat().st_size < 6_000_000 for b in SHIPPED)


def _chunks(path: Path) -> tuple[list[Any], list[int]]:
    """Chunk indexes and the number of messages in each chunk."""
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    with open(path, "rb") as f:
        idx = make_reader(f).get_summary().chunk_indexes
    with open(path, "rb") as f:
        counts = [sum(isinstance(r, Message) for r in breakup_chunk(c))
                  for c in StreamReader(f, emit_chunks=True).records if isinstance(c, Chunk)]
    return idx, counts


def test_truncated_bag_is_read_up_to_the_damage(recorded: tuple[Path, Tap, Any], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    path, tap, _ = recorded
    total = sum(map(len, tap.got.values()))
    idx, counts = _chunks(path)
    assert len(idx) >= 2
    cut = idx[-1].chunk_start_offset + idx[-1].chunk_length // 2  # a crash while writing the last chunk
    bad = tmp_path / "truncated.mcap"
    data = path.read_bytes()
    bad.write_bytes(data[:cut])
    msgs, report = read_all(bad)
    assert report.damaged and report.error is not None and report.error.startswith("file truncated")
    assert report.messages_read == len(msgs) == sum(counts[:-1]) < total
    assert report.summary_message_count is None  # the summary went with the tail
    assert report.good_bytes == idx[-1].chunk_start_offset
    # what was read is exactly the start of the intact bag
    intact, _ = read_all(path)
    assert [m.data for m in msgs] == [m.data for m in intact[: len(msgs)]]
    code = cli_main(["replay", str(bad), "--fast", "--quiet", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 3
    assert f"read {report.messages_read} messages" in err and "truncated" in err
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert not s["bag"]["complete"] and s["bag"]["messages_read"] == report.messages_read
    assert s["reproduction"]["odom"]["identical_prefix"]  # replayed up to the damage, still exact


@pytest.mark.parametrize("where", ["one byte in the middle", "the chunk's record length"])
def test_a_damaged_middle_chunk_is_skipped_and_the_rest_replayed(recorded: tuple[Path, Tap, Any], tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str], where: str) -> None:
    """Defect 8: one flipped byte lost the rest of the bag (6 of 7 chunks and the index
    intact). Now the damaged chunk is skipped (CRC mismatch, or its length crossed through
    the chunk index), every message of the other chunks is read in order, and the loss is
    reported per topic (from the summary statistics; the message indexes agree)."""
    from mcap.reader import make_reader

    path, tap, _ = recorded
    idx, counts = _chunks(path)
    assert len(idx) >= 3
    k = len(idx) // 2
    chunk = idx[k]
    data = bytearray(path.read_bytes())
    at = chunk.chunk_start_offset + (chunk.chunk_length // 2 if where == "one byte in the middle" else 8)
    data[at] ^= 0x01 if where == "one byte in the middle" else 0x40
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    msgs, report = read_all(bad)
    intact, _ = read_all(path)
    before, after = sum(counts[:k]), sum(counts[: k + 1])
    # every message of the other chunks, in file order, byte for byte (an independent reader
    # of the intact bag gives the chunk's own messages to leave out)
    assert [m.data for m in msgs] == [m.data for m in intact[:before] + intact[after:]]
    assert report.damaged and len(report.damaged_chunks) == 1
    # the chunk's messages per topic by the mcap library alone, on the intact bag
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    with open(path, "rb") as f:
        topics = {cid: ch.topic for cid, ch in make_reader(f).get_summary().channels.items()}
    with open(path, "rb") as f:
        chunks = [c for c in StreamReader(f, emit_chunks=True).records if isinstance(c, Chunk)]
    lost_ref: dict[str, int] = {}
    for r in breakup_chunk(chunks[k]):
        if isinstance(r, Message):
            lost_ref[topics[r.channel_id]] = lost_ref.get(topics[r.channel_id], 0) + 1
    assert report.lost_per_topic() == lost_ref
    if where == "one byte in the middle":
        assert report.per_topic_lost == lost_ref  # the message indexes after the chunk, counted
    code = cli_main(["replay", str(bad), "--fast", "--quiet", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 3 and f"{counts[k]} of {sum(counts)} messages lost" in err
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["bag"]["per_topic_lost"] == lost_ref and s["bag"]["messages_read"] == sum(counts) - counts[k]


def test_interrupted_run_leaves_no_bag_under_the_final_name(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "cut.mcap"

    def crash_at_half_a_second(bus: Any) -> None:
        node = bus.create_node("crasher")

        def boom() -> None:
            raise RuntimeError("simulated node crash")

        node.create_timer(0.5, boom)

    with pytest.raises(RuntimeError, match="simulated node crash"):
        run(RunOptions(duration=DURATION, localization="wheel-odometry"), record=path,
            bus_hooks=[crash_at_half_a_second])
    assert not path.exists()
    part = part_path(path)
    assert part.is_file() and str(part) in capsys.readouterr().err
    msgs, report = read_all(part)  # finished on the way out: a complete, readable MCAP
    assert not report.damaged and msgs and max(m.log_time_ns for m in msgs) <= 500_000_000


def test_crashed_writer_leaves_a_recoverable_part(tmp_path: Path) -> None:
    """A process killed mid-recording: no summary, the chunk in progress lost; the chunks
    already written are read and the loss reported."""
    w = BagWriter(tmp_path / "killed.mcap", profile="ros2", chunk_size=4096)
    name, enc, text = ros2.schema_of(fm.Twist)
    cid = w.add_channel("/cmd_vel", name, enc, text, "cdr", {"offered_qos_profiles": ros2.qos_yaml([])})
    for k in range(500):
        msg = fm.Twist()
        msg.linear.x = float(k)
        w.write(cid, k * 1000, k * 1000, ros2.encode(msg))
    w._f.flush()  # what the OS has when the process dies; no finish(), no rename
    part = part_path(tmp_path / "killed.mcap")
    assert part.is_file() and not (tmp_path / "killed.mcap").exists()
    msgs, report = read_all(part)
    assert report.damaged and report.error == "file truncated" and report.messages_lost is None
    assert 0 < len(msgs) < 500
    assert [fm.deserialize(fm.Twist, m.data).linear.x for m in msgs] == [float(k) for k in range(len(msgs))]
    assert "summary is missing" in report.describe()


def test_qos_yaml_round_trip() -> None:
    from fitorobot_nav.runtime.api import QOS_DEFAULT, QOS_SENSOR_DATA

    assert ros2.parse_qos_yaml(ros2.qos_yaml([QOS_DEFAULT, QOS_SENSOR_DATA])) == [QOS_DEFAULT, QOS_SENSOR_DATA]
    assert ros2.subscription_qos([QOS_DEFAULT, QOS_SENSOR_DATA]).reliability == "best_effort"
    assert ros2.subscription_qos([QOS_DEFAULT]).reliability == "reliable"


def test_bag_without_run_metadata_is_refused(tmp_path: Path) -> None:
    from fitorobot_nav.params import ConfigError

    w = BagWriter(tmp_path / "foreign.mcap", profile="ros2")
    w.close()
    with pytest.raises(ConfigError, match="no 'fitorobot_nav' metadata"):
        replay(ReplayOptions(bag=tmp_path / "foreign.mcap", rate=None))


def test_rate_paces_on_the_wall_clock() -> None:
    """--rate X: bag time advances X times as fast as wall time (a fake clock, no wall-clock assertion)."""
    from fitorobot_nav.app.replay import paced

    now = [100.0]
    seen: list[tuple[float, int]] = []
    events = iter([(t, lambda: None) for t in (1_000_000_000, 1_500_000_000, 1_500_000_000, 3_000_000_000)])
    for t_ns, _ in paced(events, 4.0, clock=lambda: now[0], sleep=lambda s: now.__setitem__(0, now[0] + s)):
        seen.append((now[0], t_ns))
        now[0] += 0.01  # work per message
    assert [round(w - 100.0, 6) for w, _ in seen] == [0.0, 0.125, 0.135, 0.5]
    assert [t for t, _ in paced(iter([(5, lambda: None)]), None)] == [5]


def test_cli_run_record_then_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "cli.mcap"
    assert cli_main(["run", "--localization", "wheel-odometry", "--duration", "1", "--quiet",
                     "--out", str(tmp_path / "run"), "--record", str(bag)]) == 0
    assert f"to {bag}" in capsys.readouterr().out and bag.is_file()
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["recording"]["path"] == str(bag) and s["recording"]["messages"] > 100
    assert cli_main(["replay", str(bag), "--fast", "--quiet", "--out", str(tmp_path / "rp")]) == 0
    r = json.loads((tmp_path / "rp" / "summary.json").read_text())
    assert r["reproduction"]["odom"]["identical"] and r["replay"]["played_topics"] == {
        "/imu": 100, "/joint_states": 50, "/radar/velocity": 50}  # 1 s: what wheel odometry (radar + gyro slip) subscribes to


def test_recorder_uses_the_node_graph_query_when_the_transport_has_none() -> None:
    """A backend whose nodes answer get_topic_names_and_types() (TopicInfo rows: name,
    type_name, qos), as rclpy's graph does, is recorded without a topic table."""
    from types import SimpleNamespace

    from fitorobot_nav.bags.recorder import graph_topics
    from fitorobot_nav.runtime.api import QOS_DEFAULT, QOS_SENSOR_DATA

    rows = [SimpleNamespace(name="/odom", type_name="nav_msgs/msg/Odometry", qos=QOS_DEFAULT),
            SimpleNamespace(name="/odom", type_name="nav_msgs/msg/Odometry", qos=QOS_SENSOR_DATA),
            SimpleNamespace(name="/other", type_name="unknown_msgs/msg/X", qos=QOS_DEFAULT)]
    node = SimpleNamespace(get_topic_names_and_types=lambda: rows)
    assert graph_topics(object(), node) == {"/odom": (fm.Odometry, (QOS_DEFAULT, QOS_SENSOR_DATA))}


def test_run_events_interleave_with_timers_on_the_simulated_clock() -> None:
    """Bag events run at their exact times, after timers due before them and before timers due
    at the same time; what an event publishes is delivered before anything else runs."""
    from fitorobot_nav.runtime.inproc import InProcTransport

    bus = InProcTransport(clock_rate_hz=0)
    node = bus.create_node("n")
    seen: list[tuple[str, int]] = []
    now = lambda: round(node.now() * 1e9)  # noqa: E731
    node.create_timer(0.1, lambda: seen.append(("timer", now())))
    pub = node.create_publisher(fm.Twist, "/x")
    node.create_subscription(fm.Twist, "/x", lambda m: seen.append(("sub", now())))

    def event() -> None:
        seen.append(("event", now()))
        pub.publish(fm.Twist())

    ms = 1_000_000
    bus.run_events([(50 * ms, event), (100 * ms, event), (100 * ms, event), (250 * ms, event)])
    assert seen == [("event", 50 * ms), ("sub", 50 * ms), ("event", 100 * ms), ("sub", 100 * ms),
                    ("event", 100 * ms), ("sub", 100 * ms), ("timer", 100 * ms), ("timer", 200 * ms),
                    ("event", 250 * ms), ("sub", 250 * ms)]
    with pytest.raises(ValueError, match="before the clock"):
        bus.run_events([(200 * ms, event)])


def test_killed_recording_is_recoverable_and_reported(tmp_path: Path) -> None:
    """SIGKILL a recording run: no bag under the final name, the .part is read up to the last
    complete chunk and replay says how much (exit status 3)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    bag = tmp_path / "killed.mcap"
    part = part_path(bag)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "run", "--duration", "120", "--quiet",
                             "--out", str(tmp_path / "run"), "--record", str(bag)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120  # a guard against a hung child, not a speed assertion
        while not (part.exists() and part.stat().st_size > 1_000_000) and time.monotonic() < deadline:
            assert proc.poll() is None, "the run ended before it could be killed"
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert not bag.exists() and part.stat().st_size > 1_000_000
    out = tmp_path / "rp"
    r = subprocess.run([sys.executable, "-m", "fitorobot_nav", "replay", str(part), "--fast", "--quiet",
                        "--out", str(out)], env=env, capture_output=True, text=True)
    assert r.returncode == 3, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["bag"]["error"] == "file truncated" and s["bag"]["messages_read"] > 200
    assert f"read {s['bag']['messages_read']} messages" in r.stderr
    assert s["reproduction"]["odom"]["identical_prefix"] and s["reproduction"]["odom"]["compared"] > 10


def test_recorder_log_times_follow_the_given_clock(tmp_path: Path) -> None:
    """A launcher driving /clock gives the recorder its simulated time (clock_ns), as
    `ros2 bag record --use-sim-time` does; publish time is the publisher's time (in-process:
    the bus clock at the publish), not the header stamp (here 50 ms older), as Jazzy writes."""
    from fitorobot_nav.bags import start_recording
    from fitorobot_nav.runtime.inproc import InProcTransport

    bus = InProcTransport(clock_rate_hz=0)
    node = bus.create_node("talker")
    pub = node.create_publisher(fm.Odometry, "/odom")
    node.create_timer(0.1, lambda: pub.publish(fm.Odometry(header=fm.Header(stamp=fm.time_from_sec(node.now() - 0.05)))))
    rec = start_recording(bus, tmp_path / "c.mcap", clock_ns=lambda: 7 + round(node.now() * 1e9))
    bus.spin_until(0.35)
    rec.close()
    msgs, report = read_all(tmp_path / "c.mcap")
    assert not report.damaged
    assert [(m.log_time_ns, m.publish_time_ns) for m in msgs] == [
        (k * 100_000_000 + 7, k * 100_000_000) for k in (1, 2, 3)]
