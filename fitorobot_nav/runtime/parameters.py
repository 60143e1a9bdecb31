"""The parameter services of rcl_interfaces on every node of the DDS backend, as rclcpp's
ParameterService offers them and rmw_cyclonedds carries them [ros2/rclcpp@jazzy:
parameter_service.cpp, node_parameters.cpp list_parameters; ros2/rmw_cyclonedds@jazzy:
rmw_node.cpp create_cdds_client_or_service, rmw_send_response; serdata.cpp]:

- service ``/<node>/<name>`` is the request topic ``rq/<node>/<name>Request`` (type
  ``rcl_interfaces::srv::dds_::X_Request_``) and the reply topic ``rr/<node>/<name>Reply``
  (``X_Response_``), QoS rmw_qos_profile_services_default (reliable, volatile, keep last 10);
- each sample is the request header (uint64 guid = the client's request writer instance
  handle, int64 sequence number) followed by the message; the reply repeats the request's
  header, which is how a client picks its replies;
- endpoint USER_DATA ``serviceid=<id>;typehash=<RIHS01 of the request / response message>;``.

Services: list_parameters, get_parameters, get_parameter_types, describe_parameters and
set_parameters. A node reads its parameters once, at start, so every parameter is
read-only: set_parameters answers each with ``successful: false`` and the reason.
Parameter names are the dotted paths of the node's ros__parameters (``vo.ground_camera.fx``).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from typing import Any

from cyclonedds.core import InstanceState, Policy, Qos, ReadCondition, SampleState, ViewState
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from fitorobot_msgs_py import rcl_interfaces as rcl
from fitorobot_msgs_py import type_hash
from fitorobot_nav.runtime.api import flat_parameters

DEPTH_RECURSIVE = 0
READ_ONLY_REASON = ("parameters are read once when the node starts; restart it with another "
                    "parameter file to change '{name}'")


def service_qos(user_data: bytes) -> Qos:
    """rmw_qos_profile_services_default through rmw_cyclonedds create_readwrite_qos."""
    return Qos(Policy.WriterDataLifecycle(autodispose=False), Policy.History.KeepLast(10),
               Policy.Reliability.Reliable(max_blocking_time=duration(infinite=True)), Policy.Durability.Volatile,
               Policy.Liveliness.Automatic(lease_duration=duration(infinite=True)),
               Policy.DataRepresentation(use_cdrv0_representation=True), Policy.Userdata(user_data))


def parameter_value(v: Any) -> rcl.ParameterValue:
    """A Python value as a ParameterValue (rcl_interfaces/msg/ParameterType); structured values
    ROS parameters cannot hold (nested lists, mixed lists) become their JSON text."""
    P = rcl.ParameterValue
    if v is None:
        return P(type=rcl.PARAMETER_NOT_SET)
    if isinstance(v, bool):
        return P(type=rcl.PARAMETER_BOOL, bool_value=v)
    if isinstance(v, int):
        return P(type=rcl.PARAMETER_INTEGER, integer_value=int(v))
    if isinstance(v, float):
        return P(type=rcl.PARAMETER_DOUBLE, double_value=float(v))
    if isinstance(v, str):
        return P(type=rcl.PARAMETER_STRING, string_value=v)
    if isinstance(v, (bytes, bytearray)):
        return P(type=rcl.PARAMETER_BYTE_ARRAY, byte_array_value=list(v))
    if isinstance(v, (list, tuple)) and v:
        if all(isinstance(x, bool) for x in v):
            return P(type=rcl.PARAMETER_BOOL_ARRAY, bool_array_value=list(v))
        if all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            return P(type=rcl.PARAMETER_INTEGER_ARRAY, integer_array_value=[int(x) for x in v])
        if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            return P(type=rcl.PARAMETER_DOUBLE_ARRAY, double_array_value=[float(x) for x in v])
        if all(isinstance(x, str) for x in v):
            return P(type=rcl.PARAMETER_STRING_ARRAY, string_array_value=list(v))
    return P(type=rcl.PARAMETER_STRING, string_value=json.dumps(v, default=str))


def list_names(names: list[str], prefixes: list[str], depth: int) -> tuple[list[str], list[str]]:
    """rclcpp NodeParameters::list_parameters: (names, prefixes) for a request."""
    out: list[str] = []
    pre: list[str] = []
    for name in names:
        get_all = not prefixes and (depth == DEPTH_RECURSIVE or name.count(".") < depth)
        matches = any(name == p or (name.startswith(p + ".") and (
            depth == DEPTH_RECURSIVE or name[len(p) + 1:].count(".") < depth)) for p in prefixes)
        if get_all or matches:
            out.append(name)
            if "." in name:
                head = name.rsplit(".", 1)[0]
                if head not in pre:
                    pre.append(head)
    return out, pre


def _csid(guid: bytes) -> str:
    """rmw_cyclonedds csid_to_string: the first byte as two hex digits, then '.'-separated hex."""
    return f"{guid[0]:02x}" + "".join(f".{b:x}" for b in guid[1:])


class _ServiceReader:
    """What the DDS executor's wait loop takes samples from (as a subscription); requests are
    rare, so the loop looks at this reader only when its condition has triggered."""

    rarely = True

    def __init__(self, bus: Any, reader: DataReader, msg_type: type, callback: Callable[[Any], None]) -> None:
        self.bus, self.reader, self.msg_type, self.callback = bus, reader, msg_type, callback
        self.cond = ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        bus._attach(self)

    def destroy(self) -> None:
        if self.reader is not None:
            self.bus._detach(self)
            self.cond.__del__()
            r, self.reader = self.reader, None
            r.__del__()


class ParameterServices:
    """The five parameter services of one node, answering from its ros__parameters;
    ``first_id``: the first of the five client/service ids (unique in the participant)."""

    def __init__(self, bus: Any, node_name: str, parameters: Mapping[str, Any], first_id: int = 0) -> None:
        self.values: dict[str, Any] = dict(sorted(flat_parameters(parameters).items()))
        self.readers: list[_ServiceReader] = []
        self.writers: list[DataWriter] = []
        self.requests = 0
        handlers: dict[str, Callable[[Any], Any]] = {
            "list_parameters": self._list, "get_parameters": self._get, "get_parameter_types": self._types,
            "describe_parameters": self._describe, "set_parameters": self._set}
        for service, (req_cls, resp_cls) in rcl.SERVICES.items():
            fq = f"/{node_name}/{service}"
            req_w, resp_w = rcl.wire_type(req_cls), rcl.wire_type(resp_cls)
            # rmw get_unique_csid: the participant's GUID prefix and a number unique in it
            sid = _csid(bus.dp.guid.bytes[:12] + (first_id + len(self.writers)).to_bytes(4, "big"))
            writer = DataWriter(bus.dp, Topic(bus.dp, f"rr{fq}Reply", resp_w),
                                service_qos(f"serviceid={sid};typehash={type_hash(resp_cls)};".encode()))
            # a client's header members may be named anyhow (rmw's carry no type information at
            # all): match on the layout, as with a Jazzy client
            rq_qos = service_qos(f"serviceid={sid};typehash={type_hash(req_cls)};".encode())
            rq_qos += Qos(Policy.TypeConsistency.AllowTypeCoercion(ignore_member_names=True))
            reader = DataReader(bus.dp, Topic(bus.dp, f"rq{fq}Request", req_w), rq_qos)
            self.writers.append(writer)
            self.readers.append(_ServiceReader(bus, reader, req_w, self._handler(writer, resp_cls, handlers[service])))

    def _handler(self, writer: DataWriter, resp_cls: type, fn: Callable[[Any], Any]) -> Callable[[Any], None]:
        wire = rcl.wire_type(resp_cls)

        def on_request(req: Any) -> None:
            self.requests += 1
            body = fn(req)
            writer.write(wire(request_guid=req.request_guid, request_seq=req.request_seq, **{
                f.name: getattr(body, f.name) for f in dataclasses.fields(body)}))
        return on_request

    def _list(self, req: Any) -> rcl.ListParameters_Response:
        names, prefixes = list_names(list(self.values), list(req.prefixes), int(req.depth))
        return rcl.ListParameters_Response(result=rcl.ListParametersResult(names=names, prefixes=prefixes))

    def declare(self, name: str, value: Any) -> None:
        """One more (read-only) parameter: one the node runner takes before the node is built
        (``heartbeat_period_s``), listed like the others."""
        self.values = dict(sorted({**self.values, name: value}.items()))

    def _declared(self, names: Any) -> list[str] | None:
        """The names, or None if one is not declared: then rclpy's ParameterService (Jazzy,
        rclpy/parameter_service.py) answers get, get_types and describe with an empty list
        (its Node.get_parameter raises ParameterNotDeclaredException; the callback returns
        ``node.get_parameters([])``), not one NOT_SET value per name."""
        names = [str(n) for n in names]
        return names if all(n in self.values for n in names) else None

    def _get(self, req: Any) -> rcl.GetParameters_Response:
        names = self._declared(req.names) or []
        return rcl.GetParameters_Response(values=[parameter_value(self.values[n]) for n in names])

    def _types(self, req: Any) -> rcl.GetParameterTypes_Response:
        names = self._declared(req.names) or []
        return rcl.GetParameterTypes_Response(types=[parameter_value(self.values[n]).type for n in names])

    def _describe(self, req: Any) -> rcl.DescribeParameters_Response:
        names = self._declared(req.names) or []
        return rcl.DescribeParameters_Response(descriptors=[
            rcl.ParameterDescriptor(name=n, type=parameter_value(self.values[n]).type, read_only=True)
            for n in names])

    def _set(self, req: Any) -> rcl.SetParameters_Response:
        return rcl.SetParameters_Response(results=[
            rcl.SetParametersResult(successful=False, reason=READ_ONLY_REASON.format(name=p.name) if p.name in self.values
                                    else f"parameter '{p.name}' is not declared")
            for p in req.parameters])

    def endpoints(self) -> tuple[list[DataReader], list[DataWriter]]:
        return [r.reader for r in self.readers if r.reader is not None], list(self.writers)

    def destroy(self) -> None:
        for r in self.readers:
            r.destroy()
        for w in self.writers:
            w.__del__()
        self.readers, self.writers = [], []
