"""sensor_msgs/msg types (ROS 2 Jazzy layouts)."""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, sequence, uint8, uint32

from ._blob import use_blob_machine
from ._schema import ros_message
from .std_msgs import Header


@ros_message
@dataclass
class JointState(IdlStruct, typename="sensor_msgs.msg.dds_.JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@ros_message
@dataclass
class Image(IdlStruct, typename="sensor_msgs.msg.dds_.Image_"):
    header: Header = field(default_factory=Header)
    height: uint32 = 0
    width: uint32 = 0
    encoding: str = ""
    is_bigendian: uint8 = 0
    step: uint32 = 0
    # uint8[] data. Decodes to bytes; accepts bytes, bytearray, a uint8 ndarray or a list.
    data: sequence[uint8] = b""


# Image.data is (de)serialized as one block copy instead of element by element.
use_blob_machine(Image, "data")
