"""rosgraph_msgs/msg types (ROS 2 Jazzy layouts)."""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct

from ._schema import ros_message
from .builtin_interfaces import Time


@ros_message
@dataclass
class Clock(IdlStruct, typename="rosgraph_msgs.msg.dds_.Clock_"):
    clock: Time = field(default_factory=Time)
