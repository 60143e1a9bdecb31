"""std_msgs/msg types (ROS 2 Jazzy layouts)."""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct

from ._schema import ros_message
from .builtin_interfaces import Time


@ros_message
@dataclass
class Header(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""
