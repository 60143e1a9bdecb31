"""CDR interop of fitorobot_msgs_py against independent ROS 2 CDR implementations.

rosbags (Jazzy typestore) and mcap_ros2 are separate serializers; identical bytes and
identical decoded values with both is the evidence that the wire form matches ROS 2.
"""

import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

import fitorobot_msgs_py as fm
from fitorobot_msgs_py import CdrError, message_fields, ros_type_name

ALL = fm.ALL_TYPES
PROJECT = fm.project_types()
STANDARD = tuple(c for c in ALL if c not in PROJECT)
PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1), "uint8": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1), "uint64": (0, 2**64 - 1),
}


def _ids(types: tuple[type, ...]) -> list[str]:
    return [ros_type_name(c) for c in types]


@pytest.fixture(scope="module")
def ts() -> Typestore:
    """Jazzy typestore plus the project types, parsed from the shipped .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for cls in PROJECT:
        store.register(get_types_from_msg(fm.msg_file_text(cls), ros_type_name(cls)))
    return store


# --- value strategies and converters, driven by the field tables ---------------------

def _scalar(base: str, finite: bool) -> st.SearchStrategy[Any]:
    if base in ("float64", "float32"):
        return st.floats(allow_nan=not finite, allow_infinity=not finite, width=64 if base == "float64" else 32)
    if base == "bool":
        return st.booleans()
    if base == "string":
        # No NUL (CDR strings are NUL-terminated) and no lone surrogates (not UTF-8 encodable).
        return st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
    lo, hi = INT_RANGES[base]
    return st.integers(lo, hi)


def messages(cls: type, finite: bool = True) -> st.SearchStrategy[Any]:
    """Arbitrary valid instances of cls (every field drawn, nested messages included)."""
    fields = {}
    for f in message_fields(cls):
        elem = messages(f.msg_type, finite) if f.msg_type is not None else _scalar(f.base, finite)
        if cls is fm.Image and f.name == "data":
            fields[f.name] = st.binary(max_size=64)
        elif f.container == "array":
            fields[f.name] = st.lists(elem, min_size=f.length, max_size=f.length)
        elif f.container == "sequence":
            fields[f.name] = st.lists(elem, max_size=5)
        else:
            fields[f.name] = elem
    return st.builds(cls, **fields)


def to_plain(msg: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in message_fields(msg):
        v = getattr(msg, f.name)
        if f.msg_type is not None:
            out[f.name] = [to_plain(x) for x in v] if f.container else to_plain(v)
        elif f.base == "uint8" and f.container == "sequence":
            out[f.name] = bytes(v)
        elif f.container:
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def rosbags_to_plain(obj: Any, cls: type) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in message_fields(cls):
        v = getattr(obj, f.name)
        if f.msg_type is not None:
            out[f.name] = [rosbags_to_plain(x, f.msg_type) for x in v] if f.container else rosbags_to_plain(v, f.msg_type)
        elif f.base == "uint8" and f.container == "sequence":
            # rosbags gives a uint8 ndarray, mcap_ros2 gives bytes.
            out[f.name] = bytes(v) if isinstance(v, (bytes, bytearray)) else np.asarray(v, np.uint8).tobytes()
        elif f.container:
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else list(v)
        else:
            out[f.name] = v
    return out


_NUMPY_BASES = {"float64": np.float64, "float32": np.float32, "uint32": np.uint32, "int32": np.int32}


def to_rosbags(msg: Any, store: Typestore) -> Any:
    kwargs: dict[str, Any] = {}
    for f in message_fields(msg):
        v = getattr(msg, f.name)
        if f.msg_type is not None:
            kwargs[f.name] = [to_rosbags(x, store) for x in v] if f.container else to_rosbags(v, store)
        elif f.base == "uint8" and f.container == "sequence":
            kwargs[f.name] = np.frombuffer(bytes(v), dtype=np.uint8)
        elif f.base in _NUMPY_BASES and f.container:  # rosbags holds numeric arrays as numpy
            kwargs[f.name] = np.asarray(v, dtype=_NUMPY_BASES[f.base])
        else:
            kwargs[f.name] = v
    return store.types[ros_type_name(msg)](**kwargs)


# --- type tables and schema text --------------------------------------------------------

def test_registry_lists_every_type_by_ros_name() -> None:
    reg = fm.registry()
    assert set(reg) == {
        "builtin_interfaces/msg/Time", "std_msgs/msg/Header",
        "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Point",
        "geometry_msgs/msg/Pose", "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovariance",
        "geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistWithCovariance",
        "geometry_msgs/msg/TwistWithCovarianceStamped",
        "geometry_msgs/msg/Transform", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage",
        "nav_msgs/msg/Odometry", "nav_msgs/msg/Path", "sensor_msgs/msg/JointState", "sensor_msgs/msg/Image", "sensor_msgs/msg/Imu",
        "rosgraph_msgs/msg/Clock", "fitorobot_msgs/msg/SlipEstimate",
        "fitorobot_msgs/msg/ControllerDiagnostics", "fitorobot_msgs/msg/LocalizerDiagnostics",
        "fitorobot_msgs/msg/TrackLoopStatus", "fitorobot_msgs/msg/NodeStatus",
    }
    assert reg["nav_msgs/msg/Odometry"] is fm.Odometry
    assert fm.get_type("geometry_msgs/Twist") is fm.Twist
    assert fm.ros_type_name(fm.Odometry()) == "nav_msgs/msg/Odometry"
    reg.clear()  # a fresh dict each call: clearing one does not affect the next
    assert len(fm.registry()) == len(ALL)
    with pytest.raises(KeyError):
        fm.get_type("nav_msgs/msg/OccupancyGrid")


def test_dds_type_names_follow_rmw_cyclonedds() -> None:
    assert fm.dds_type_name(fm.Twist) == "geometry_msgs::msg::dds_::Twist_"
    assert fm.dds_type_name(fm.SlipEstimate()) == "fitorobot_msgs::msg::dds_::SlipEstimate_"
    for cls in ALL:
        pkg, _, name = ros_type_name(cls).split("/")
        assert fm.dds_type_name(cls) == f"{pkg}::msg::dds_::{name}_"


@pytest.mark.parametrize("cls", STANDARD, ids=_ids(STANDARD))
def test_msg_definition_matches_rosbags_jazzy(cls: type, ts: Typestore) -> None:
    # rosbags' Jazzy store carries the upstream definitions: this pins field names/types/order.
    expected, _ = ts.generate_msgdef(ros_type_name(cls), ros_version=2)
    assert fm.msg_definition(cls) == expected


@pytest.mark.parametrize("cls", PROJECT, ids=_ids(PROJECT))
def test_project_classes_match_shipped_msg_files(cls: type, ts: Typestore) -> None:
    expected, _ = ts.generate_msgdef(ros_type_name(cls), ros_version=2)
    assert fm.msg_definition(cls) == expected


def test_msg_definition_layout() -> None:
    text = fm.msg_definition(fm.Odometry)
    top, *deps = text.split("=" * 80 + "\n")
    assert top.splitlines()[0] == "std_msgs/Header header"
    assert [d.splitlines()[0] for d in deps] == [
        "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
        "MSG: geometry_msgs/PoseWithCovariance", "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Point", "MSG: geometry_msgs/Quaternion",
        "MSG: geometry_msgs/TwistWithCovariance", "MSG: geometry_msgs/Twist",
        "MSG: geometry_msgs/Vector3",
    ]
    assert "float64[36] covariance" in text
    assert fm.msg_definition(fm.Image).splitlines()[6] == "uint8[] data"


def test_msg_file_text_only_for_project_types() -> None:
    assert "bool valid" in fm.msg_file_text(fm.SlipEstimate)
    with pytest.raises(ValueError):
        fm.msg_file_text(fm.Odometry)


# --- fixed bytes, worked out by hand ----------------------------------------------------

def test_header_golden_bytes() -> None:
    msg = fm.Header(stamp=fm.Time(sec=1, nanosec=2), frame_id="abc")
    assert fm.serialize(msg).hex() == "00010000" "01000000" "02000000" "04000000" "61626300"


def test_float64_aligns_to_8_counting_from_after_the_header() -> None:
    # Body: sec, nanosec, strlen=1, NUL at body offset 12 -> 3 pad bytes -> doubles at 16.
    msg = fm.SlipEstimate(
        header=fm.Header(stamp=fm.Time(1, 2), frame_id=""),
        slip_right=1.0, slip_left=-2.0, slip_mean=0.5, v_vision=0.25, valid=True,
        slip_right_variance=0.01, slip_left_variance=0.02, slip_covariance=-0.003, held=True,
    )
    # after the bool `valid` at body offset 48 the next double aligns to 56: 7 pad bytes
    expected = (
        fm.CDR_LE_HEADER
        + struct.pack("<iiI", 1, 2, 1) + b"\x00" + b"\x00" * 3
        + struct.pack("<dddd", 1.0, -2.0, 0.5, 0.25) + b"\x01" + b"\x00" * 7
        + struct.pack("<ddd", 0.01, 0.02, -0.003) + b"\x01"
    )
    assert fm.serialize(msg) == expected
    assert len(expected) == 4 + 16 + 32 + 8 + 24 + 1


def test_fixed_array_has_no_length_prefix() -> None:
    cov = [float(i) for i in range(36)]
    msg = fm.TwistWithCovariance(twist=fm.Twist(linear=fm.Vector3(1.0, 2.0, 3.0)), covariance=cov)
    assert fm.serialize(msg) == fm.CDR_LE_HEADER + struct.pack("<6d", 1.0, 2.0, 3.0, 0, 0, 0) + struct.pack("<36d", *cov)


# --- property tests against rosbags and mcap_ros2 ---------------------------------------

@pytest.mark.parametrize("cls", ALL, ids=_ids(ALL))
def test_ours_decoded_by_rosbags(cls: type, ts: Typestore) -> None:
    @PROPERTY
    @given(messages(cls))
    def check(msg: Any) -> None:
        data = fm.serialize(msg)
        assert data[:4] == b"\x00\x01\x00\x00"
        decoded = ts.deserialize_cdr(data, ros_type_name(cls))
        assert rosbags_to_plain(decoded, cls) == to_plain(msg)

    check()


@pytest.mark.parametrize("cls", ALL, ids=_ids(ALL))
def test_rosbags_bytes_identical(cls: type, ts: Typestore) -> None:
    @PROPERTY
    @given(messages(cls, finite=False))  # NaN/inf included: bytes compare exactly
    def check(msg: Any) -> None:
        theirs = bytes(ts.serialize_cdr(to_rosbags(msg, ts), ros_type_name(cls)))
        assert fm.serialize(msg) == theirs

    check()


@pytest.mark.parametrize("cls", ALL, ids=_ids(ALL))
def test_mcap_ros2_bytes_identical_and_decodes_ours(cls: type) -> None:
    name, schema = ros_type_name(cls), fm.msg_definition(cls)
    encode = serialize_dynamic(name, schema)[name]
    decode = generate_dynamic(name, schema)[name]

    @PROPERTY
    @given(messages(cls))
    def check(msg: Any) -> None:
        ours = fm.serialize(msg)
        assert bytes(encode(msg)) == ours
        decoded = decode(ours)
        # mcap_ros2 decodes into attribute objects with the same field names.
        assert rosbags_to_plain(decoded, cls) == to_plain(msg)

    check()


@pytest.mark.parametrize("cls", ALL, ids=_ids(ALL))
def test_round_trip_ours(cls: type) -> None:
    @PROPERTY
    @given(messages(cls, finite=False))
    def check(msg: Any) -> None:
        data = fm.serialize(msg)
        back = fm.deserialize(cls, data)
        assert type(back) is cls
        assert fm.serialize(back) == data  # exact, NaN payloads included
        if fm.is_finite(msg):
            assert back == msg

    check()


@pytest.mark.parametrize("cls", ALL, ids=_ids(ALL))
def test_big_endian_input_from_rosbags(cls: type, ts: Typestore) -> None:
    @PROPERTY
    @given(messages(cls))
    def check(msg: Any) -> None:
        be = bytes(ts.serialize_cdr(to_rosbags(msg, ts), ros_type_name(cls), little_endian=False))
        assert be[:4] == b"\x00\x00\x00\x00"
        assert to_plain(fm.deserialize(cls, be)) == to_plain(msg)

    check()


def test_default_messages_decode_in_rosbags(ts: Typestore) -> None:
    for cls in ALL:
        decoded = ts.deserialize_cdr(fm.serialize(cls()), ros_type_name(cls))
        assert rosbags_to_plain(decoded, cls) == to_plain(cls())
    assert ts.deserialize_cdr(fm.serialize(fm.Quaternion()), "geometry_msgs/msg/Quaternion").w == 1.0


def test_full_size_image_matches_rosbags(ts: Typestore) -> None:
    rng = np.random.default_rng(3)
    pixels = rng.integers(0, 256, size=(240, 320, 3), dtype=np.uint8)
    img = fm.Image(
        header=fm.Header(stamp=fm.Time(10, 20), frame_id="camera"),
        height=240, width=320, encoding="rgb8", is_bigendian=0, step=960, data=pixels.tobytes(),
    )
    data = fm.serialize(img)
    assert data == bytes(ts.serialize_cdr(to_rosbags(img, ts), "sensor_msgs/msg/Image"))
    back = fm.deserialize(fm.Image, data)
    assert isinstance(back.data, bytes)
    assert np.array_equal(np.frombuffer(back.data, np.uint8).reshape(240, 320, 3), pixels)


def test_numpy_covariance_serializes_like_a_list() -> None:
    cov = np.arange(36, dtype=np.float64) * 0.5
    a = fm.PoseWithCovariance(covariance=cov)
    b = fm.PoseWithCovariance(covariance=cov.tolist())
    assert fm.serialize(a) == fm.serialize(b)


def test_numpy_float_sequence_fails_loudly_not_silently() -> None:
    # Known cyclonedds limitation (it tests the sequence's truth value): callers use .tolist().
    with pytest.raises(CdrError):
        fm.serialize(fm.JointState(position=np.array([0.1, 0.2])))
    assert fm.serialize(fm.JointState(position=(0.1, 0.2))) == fm.serialize(fm.JointState(position=[0.1, 0.2]))


def test_image_data_accepts_ndarray_list_and_bytearray() -> None:
    pixels = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    reference = fm.serialize(fm.Image(height=2, width=4, encoding="rgb8", step=12, data=pixels.tobytes()))
    for data in (pixels, pixels.tobytes(), bytearray(pixels.tobytes()), pixels.reshape(-1).tolist()):
        assert fm.serialize(fm.Image(height=2, width=4, encoding="rgb8", step=12, data=data)) == reference


# --- defaults --------------------------------------------------------------------------

def test_defaults_are_zero_identity_and_not_shared() -> None:
    a, b = fm.Odometry(), fm.Odometry()
    assert a.pose.pose.orientation == fm.Quaternion(0.0, 0.0, 0.0, 1.0)
    assert a.pose.covariance == [0.0] * 36 and len(a.twist.covariance) == 36
    a.pose.covariance[0] = 5.0
    a.header.stamp.sec = 9
    a.twist.twist.linear.x = 1.0
    assert b.pose.covariance[0] == 0.0 and b.header.stamp.sec == 0 and b.twist.twist.linear.x == 0.0
    j1, j2 = fm.JointState(), fm.JointState()
    j1.name.append("left")
    assert j2.name == []
    assert fm.Image().data == b""


# --- malformed input -------------------------------------------------------------------

@pytest.mark.parametrize("cls", [fm.Odometry, fm.Image, fm.ControllerDiagnostics, fm.SlipEstimate, fm.JointState])
def test_every_truncation_is_rejected(cls: type) -> None:
    @PROPERTY
    @given(messages(cls), st.data())
    def check(msg: Any, data: st.DataObject) -> None:
        full = fm.serialize(msg)
        cut = data.draw(st.integers(0, len(full) - 1))
        with pytest.raises(CdrError):
            fm.deserialize(cls, full[:cut])

    check()


def test_trailing_padding_is_ignored() -> None:
    # rmw_cyclonedds pads serialized samples to a multiple of 4 bytes.
    msg = fm.SlipEstimate(slip_mean=0.3, valid=True)
    data = fm.serialize(msg)
    assert len(data) % 4 != 0
    assert fm.deserialize(fm.SlipEstimate, data + b"\x00" * (-len(data) % 4)) == msg


@pytest.mark.parametrize("header", [b"\x00\x07\x00\x00", b"\x00\x03\x00\x00", b"\x00\x0b\x00\x00", b"\x01\x01\x00\x00"])
def test_non_xcdr1_encapsulation_is_rejected(header: bytes) -> None:
    body = fm.serialize(fm.Twist())[4:]
    with pytest.raises(CdrError):
        fm.deserialize(fm.Twist, header + body)


def test_out_of_range_values_fail_to_serialize() -> None:
    with pytest.raises(CdrError):
        fm.serialize(fm.Time(sec=2**31, nanosec=0))
    with pytest.raises(CdrError):
        fm.serialize(fm.TrackLoopStatus(rejected_messages=-1))
    with pytest.raises(CdrError):
        fm.serialize(fm.PoseWithCovariance(covariance=[0.0] * 35))


def test_deserialize_accepts_memoryview_and_bytearray() -> None:
    msg = fm.Twist(linear=fm.Vector3(0.4, 0.0, 0.0), angular=fm.Vector3(0.0, 0.0, -0.2))
    data = fm.serialize(msg)
    assert fm.deserialize(fm.Twist, memoryview(data)) == msg
    assert fm.deserialize(fm.Twist, bytearray(data)) == msg


# --- the DDS binding accepts the types (topics build, samples survive a local loop) ------

def test_cyclonedds_topics_and_local_loopback() -> None:
    # Topic creation builds XTypes info from the annotations (it rejects e.g. a bytes field).
    import time

    from cyclonedds.core import Policy, Qos
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    from fitorobot_nav.runtime.dds import free_domain, participant

    # A domain no other test or run is on. A fixed id collided with free_domain's probes,
    # which configure the domains they try in this process (Cyclone then refuses a second
    # Domain(id, config) with PRECONDITION_NOT_MET).
    dp = participant(free_domain(100, 230))
    qos = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.History.KeepLast(10),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    topics = {cls: Topic(dp, f"rt/fitorobot_msgs_test/{cls.__name__}", cls, qos=qos) for cls in ALL}
    odom = fm.Odometry(header=fm.Header(stamp=fm.Time(5, 6), frame_id="odom"), child_frame_id="base_link")
    odom.pose.covariance[7] = 1.25
    odom.twist.twist.angular.z = -0.5
    image = fm.Image(height=2, width=3, encoding="mono8", step=3, data=bytes(range(6)))
    for sample in (odom, image):
        topic = topics[type(sample)]
        reader = DataReader(dp, topic, qos=qos)  # the reader first: volatile data goes to matched readers only
        writer = DataWriter(dp, topic, qos=qos)
        writer.write(sample)
        received: list[Any] = []
        deadline = time.monotonic() + 30.0  # a guard against a hang on a loaded machine, not a speed check
        while not received and time.monotonic() < deadline:
            received = reader.take()
            time.sleep(0.01)
        assert received == [sample]  # Image.data must come back as bytes for this to hold
