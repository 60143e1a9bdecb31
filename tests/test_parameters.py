"""`ros2 param` against a node of the DDS backend: a client built only from rcl_interfaces'
definitions (its own IdlStructs below, not fitorobot_msgs_py) encodes each request as
rmw_cyclonedds does (request header: uint64 guid, int64 sequence number, then the request;
topics rq/<node>/<service>Request and rr/<node>/<service>Reply) and lists, gets, describes
and tries to set a node's parameters. The RIHS01 hashes of the service messages are checked
against rosbags (the srv messages written here as IDL, their field types from its Jazzy store)."""


import time
from dataclasses import dataclass, field

import pytest
from cyclonedds.core import Policy, Qos
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int64, sequence, uint8, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

# ---- rcl_interfaces (Jazzy) as rmw_cyclonedds puts a service sample on the wire ----------

@dataclass
class ListParameters_Request_(IdlStruct, typename="rcl_interfaces.srv.dds_.ListParameters_Request_"):
    guid: uint64 = 0
    seq: int64 = 0
    prefixes: sequence[str] = field(default_factory=list)
    depth: uint64 = 0


@dataclass
class ListParametersResult_(IdlStruct, typename="rcl_interfaces.msg.dds_.ListParametersResult_"):
    names: sequence[str] = field(default_factory=list)
    prefixes: sequence[str] = field(default_factory=list)


@dataclass
class ListParameters_Response_(IdlStruct, typename="rcl_interfaces.srv.dds_.ListParameters_Response_"):
    guid: uint64 = 0
    seq: int64 = 0
    result: ListParametersResult_ = field(default_factory=ListParametersResult_)


@dataclass
class GetParameters_Request_(IdlStruct, typename="rcl_interfaces.srv.dds_.GetParameters_Request_"):
    guid: uint64 = 0
    seq: int64 = 0
    names: sequence[str] = field(default_factory=list)


@dataclass
class ParameterValue_(IdlStruct, typename="rcl_interfaces.msg.dds_.ParameterValue_"):
    type: uint8 = 0
    bool_value: bool = False
    integer_value: int64 = 0
    double_value: float64 = 0.0
    string_value: str = ""
    byte_array_value: sequence[uint8] = field(default_factory=list)
    bool_array_value: sequence[bool] = field(default_factory=list)
    integer_array_value: sequence[int64] = field(default_factory=list)
    double_array_value: sequence[float64] = field(default_factory=list)
    string_array_value: sequence[str] = field(default_factory=list)


@dataclass
class GetParameters_Response_(IdlStruct, typename="rcl_interfaces.srv.dds_.GetParameters_Response_"):
    guid: uint64 = 0
    seq: int64 = 0
    values: sequence[ParameterValue_] = field(default_factory=list)


@dataclass
class Parameter_(IdlStruct, typename="rcl_interfaces.msg.dds_.Parameter_"):
    name: str = ""
    value: ParameterValue_ = field(default_factory=ParameterValue_)


@dataclass
class SetParameters_Request_(IdlStruct, typename="rcl_interfaces.srv.dds_.SetParameters_Request_"):
    guid: uint64 = 0
    seq: int64 = 0
    parameters: sequence[Parameter_] = field(default_factory=list)


@dataclass
class SetParametersResult_(IdlStruct, typename="rcl_interfaces.msg.dds_.SetParametersResult_"):
    successful: bool = False
    reason: str = ""


@dataclass
class SetParameters_Response_(IdlStruct, typename="rcl_interfaces.srv.dds_.SetParameters_Response_"):
    guid: uint64 = 0
    seq: int64 = 0
    results: sequence[SetParametersResult_] = field(default_factory=list)


@dataclass
class FloatingPointRange_(IdlStruct, typename="rcl_interfaces.msg.dds_.FloatingPointRange_"):
    from_value: float64 = 0.0
    to_value: float64 = 0.0
    step: float64 = 0.0


@dataclass
class IntegerRange_(IdlStruct, typename="rcl_interfaces.msg.dds_.IntegerRange_"):
    from_value: int64 = 0
    to_value: int64 = 0
    step: uint64 = 0


@dataclass
class ParameterDescriptor_(IdlStruct, typename="rcl_interfaces.msg.dds_.ParameterDescriptor_"):
    name: str = ""
    type: uint8 = 0
    description: str = ""
    additional_constraints: str = ""
    read_only: bool = False
    dynamic_typing: bool = False
    floating_point_range: sequence[FloatingPointRange_] = field(default_factory=list)
    integer_range: sequence[IntegerRange_] = field(default_factory=list)


@dataclass
class DescribeParameters_Request_(IdlStruct, typename="rcl_interfaces.srv.dds_.DescribeParameters_Request_"):
    guid: uint64 = 0
    seq: int64 = 0
    names: sequence[str] = field(default_factory=list)


@dataclass
class DescribeParameters_Response_(IdlStruct, typename="rcl_interfaces.srv.dds_.DescribeParameters_Response_"):
    guid: uint64 = 0
    seq: int64 = 0
    descriptors: sequence[ParameterDescriptor_] = field(default_factory=list)


# rcl_interfaces/msg/ParameterType.msg
BOOL, INTEGER, DOUBLE, STRING, DOUBLE_ARRAY, STRING_ARRAY = 1, 2, 3, 4, 8, 9

PARAMS = {"rate_hz": 20.0, "grid_dt": 0.01, "use_sim_time": True, "mode": "circle", "ticks": 7,
          "robot": {"b": 0.5, "rho": 0.15, "v_max": 2.0}, "q_l": [1.0, 1.0, 0.1], "names": ["a", "b"]}


class Client:
    """One service client as rmw_cyclonedds makes it: a request writer, a reply reader; the
    header's guid is this client's own number, and only replies carrying it are its own."""

    def __init__(self, dp: object, node: str, service: str, req: type, resp: type, guid: int) -> None:
        # a Jazzy endpoint sends no XTypes type information, so names never matter; between two
        # Cyclone 11 endpoints they would: this client says to ignore them (its header fields
        # are named as it pleases, the layout is rmw's)
        qos = Qos(Policy.Reliability.Reliable(max_blocking_time=10**9), Policy.History.KeepLast(10),
                  Policy.DataRepresentation(use_cdrv0_representation=True),
                  Policy.TypeConsistency.AllowTypeCoercion(ignore_member_names=True))
        self.w = DataWriter(dp, Topic(dp, f"rq/{node}/{service}Request", req), qos)
        self.r = DataReader(dp, Topic(dp, f"rr/{node}/{service}Reply", resp), qos)
        self.req, self.resp, self.guid, self.seq = req, resp, guid, 0

    def call(self, bus: object, **fields: object) -> object:
        limit = time.monotonic() + 15.0  # a guard, not a speed assertion
        while time.monotonic() < limit:
            self.seq += 1  # resend until both directions are matched (discovery)
            self.w.write(self.req(guid=self.guid, seq=self.seq, **fields))
            t = time.monotonic() + 0.3
            while time.monotonic() < t:
                bus.spin_once(0.02)  # type: ignore[attr-defined]
                for m in self.r.take(N=16):
                    if isinstance(m, self.resp) and m.guid == self.guid and m.seq == self.seq:
                        return m
        raise AssertionError("no reply")


@pytest.fixture(scope="module")
def served() -> tuple[object, object]:
    from cyclonedds.domain import DomainParticipant

    from fitorobot_nav.runtime.dds import DdsTransport, free_domain

    did = free_domain(seed=1718)
    bus = DdsTransport(domain_id=did, echo_logs=False)
    bus.create_node("planner", PARAMS)
    client_dp = DomainParticipant(did)
    yield bus, client_dp
    bus.shutdown()
    client_dp.__del__()


def test_list_get_describe_and_set_as_ros2_param_does(served: tuple[object, object]) -> None:
    bus, dp = served
    lst = Client(dp, "planner", "list_parameters", ListParameters_Request_, ListParameters_Response_, 0x1234)
    r = lst.call(bus, prefixes=[], depth=0)  # `ros2 param list`: DEPTH_RECURSIVE, no prefixes
    names = ["grid_dt", "mode", "names", "q_l", "rate_hz", "robot.b", "robot.rho", "robot.v_max", "ticks", "use_sim_time"]
    assert sorted(r.result.names) == names and r.result.prefixes == ["robot"]
    r = lst.call(bus, prefixes=["robot"], depth=1)
    assert sorted(r.result.names) == ["robot.b", "robot.rho", "robot.v_max"]
    # a second client on the same service: replies are told apart by the header's guid
    other = Client(dp, "planner", "list_parameters", ListParameters_Request_, ListParameters_Response_, 0x9999)
    assert other.call(bus, prefixes=["robot"], depth=0).guid == 0x9999

    get = Client(dp, "planner", "get_parameters", GetParameters_Request_, GetParameters_Response_, 0x42)
    r = get.call(bus, names=["rate_hz", "robot.b", "use_sim_time", "mode", "ticks", "q_l", "names"])
    v = r.values
    assert (v[0].type, v[0].double_value) == (DOUBLE, 20.0) and (v[1].type, v[1].double_value) == (DOUBLE, 0.5)
    assert (v[2].type, v[2].bool_value) == (BOOL, True) and (v[3].type, v[3].string_value) == (STRING, "circle")
    assert (v[4].type, v[4].integer_value) == (INTEGER, 7)
    assert (v[5].type, list(v[5].double_array_value)) == (DOUBLE_ARRAY, [1.0, 1.0, 0.1])
    assert (v[6].type, list(v[6].string_array_value)) == (STRING_ARRAY, ["a", "b"])
    # an undeclared name: rclpy's ParameterService (Jazzy) answers the whole request with no
    # values (its callback returns node.get_parameters([])), not one NOT_SET value (issue 27 row 26)
    assert get.call(bus, names=["rate_hz", "nope"]).values == []

    desc = Client(dp, "planner", "describe_parameters", DescribeParameters_Request_, DescribeParameters_Response_, 0x43)
    d = desc.call(bus, names=["grid_dt"]).descriptors[0]
    assert (d.name, d.type, d.read_only) == ("grid_dt", DOUBLE, True)

    st = Client(dp, "planner", "set_parameters", SetParameters_Request_, SetParameters_Response_, 0x44)
    res = st.call(bus, parameters=[Parameter_(name="rate_hz", value=ParameterValue_(type=DOUBLE, double_value=5.0))]).results
    assert not res[0].successful and "read once when the node starts" in res[0].reason
    r = get.call(bus, names=["rate_hz"])
    assert r.values[0].double_value == 20.0  # unchanged


def rosbags_store_with_parameter_services() -> object:
    """rosbags' Jazzy store plus the parameter services' messages (written here as IDL, from
    rcl_interfaces/srv/*.srv; the field types come from the store)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_idl("""module rcl_interfaces { module srv {
      struct ListParameters_Request { sequence<string> prefixes; uint64 depth; };
      struct ListParameters_Response { rcl_interfaces::msg::ListParametersResult result; };
      struct GetParameters_Request { sequence<string> names; };
      struct GetParameters_Response { sequence<rcl_interfaces::msg::ParameterValue> values; };
      struct GetParameterTypes_Request { sequence<string> names; };
      struct GetParameterTypes_Response { sequence<uint8> types; };
      struct DescribeParameters_Request { sequence<string> names; };
      struct DescribeParameters_Response { sequence<rcl_interfaces::msg::ParameterDescriptor> descriptors; };
      struct SetParameters_Request { sequence<rcl_interfaces::msg::Parameter> parameters; };
      struct SetParameters_Response { sequence<rcl_interfaces::msg::SetParametersResult> results; };
    }; };"""))
    return ts


def test_service_message_hashes_equal_rosbags() -> None:
    from fitorobot_msgs_py import rcl_interfaces as rcl
    from fitorobot_msgs_py import type_hash

    ts = rosbags_store_with_parameter_services()
    for req, resp in rcl.SERVICES.values():
        for cls in (req, resp):
            name = f"rcl_interfaces/srv/{cls.__name__}"
            assert type_hash(cls) == ts.hash_rihs01(name), name  # type: ignore[attr-defined]
    # the value rosidl generates for GetParameterTypes_Request (rcl_interfaces, Jazzy definitions)
    assert type_hash(rcl.GetParameterTypes_Request) == \
        "RIHS01_87d7ec5ef545d4daa289d500025d31fb2437bc8b8365ca367161c4dac4be33fd"


def test_the_heartbeat_period_of_a_launched_node_is_a_listed_parameter(tmp_path: object) -> None:
    """Issue 27 row 26: heartbeat_period_s is in every node's parameter file (the launcher writes
    it) but was not a listed parameter: the node runner took it before building the node."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from cyclonedds.domain import DomainParticipant

    from fitorobot_nav.app.launcher import HEARTBEAT_PARAMETER, write_parameter_file
    from fitorobot_nav.app.plan import RunOptions, make_plan
    from fitorobot_nav.runtime.dds import DdsTransport, free_domain

    graph = make_plan(RunOptions(transport="dds"), out_dir=Path(str(tmp_path))).graph
    spec = next(s for s in graph.nodes if s.kind == "planner")
    pfile = write_parameter_file(Path(str(tmp_path)) / "planner.yaml", spec.name,
                                 {**spec.parameters, HEARTBEAT_PARAMETER: 0.25})
    did = free_domain(seed=2727)
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, ROS_DOMAIN_ID=str(did), PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    node = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "node", "planner", "--name", spec.name,
                             "--params-file", str(pfile), "--transport", "dds"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    bus = DdsTransport(domain_id=did, echo_logs=False)  # spun by the client while it waits
    dp = DomainParticipant(did)
    try:
        lst = Client(dp, spec.name, "list_parameters", ListParameters_Request_, ListParameters_Response_, 0x77)
        names = list(lst.call(bus, prefixes=[], depth=0).result.names)
        assert HEARTBEAT_PARAMETER in names and "rate_hz" in names, names
        get = Client(dp, spec.name, "get_parameters", GetParameters_Request_, GetParameters_Response_, 0x78)
        (v,) = get.call(bus, names=[HEARTBEAT_PARAMETER]).values
        assert (v.type, v.double_value) == (DOUBLE, 0.25)
    finally:
        node.terminate()
        node.wait(timeout=30)
        bus.shutdown()
        dp.__del__()
