"""ROS 2 wire format: XCDR1 (plain CDR) with the 4-byte encapsulation header.

The encoding itself is cyclonedds' Python serializer; this module pins the
options ROS 2 needs (little-endian, XCDR1 even if a type ever became appendable)
and turns malformed input into one exception type.
"""

import struct
from typing import TypeVar

from cyclonedds.idl import IdlStruct
from cyclonedds.idl._support import Buffer, Endianness

MsgT = TypeVar("MsgT", bound=IdlStruct)

#: Encapsulation header of little-endian plain CDR (CDR_LE), as ROS 2 sends it.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
# Representation ids accepted on input: CDR_BE (0x0000) and CDR_LE (0x0001).
_PLAIN_CDR_IDS = (0, 1)


class CdrError(ValueError):
    """Data is not a valid XCDR1 encoding of the requested type (or a value is out of range)."""


def serialize(msg: IdlStruct) -> bytes:
    """Encode msg as ROS 2 CDR: header 00 01 00 00, then the little-endian XCDR1 body.

    No trailing padding is added (rosbags and mcap_ros2 add none either; rmw_cyclonedds
    pads its own buffers to 4 bytes, which readers ignore).
    """
    try:
        return msg.serialize(endianness=Endianness.Little, use_version_2=False)
    except Exception as exc:  # cyclonedds wraps struct errors in a bare Exception
        raise CdrError(f"cannot serialize {type(msg).__name__}: {exc}") from exc


def deserialize(cls: type[MsgT], data: bytes | bytearray | memoryview) -> MsgT:
    """Decode ROS 2 CDR (with encapsulation header, either byte order) into a cls instance.

    Trailing bytes (e.g. rmw alignment padding) are ignored; truncated data raises CdrError.
    """
    if len(data) < 4:
        raise CdrError(f"{len(data)} bytes is shorter than the encapsulation header")
    if data[0] != 0 or data[1] not in _PLAIN_CDR_IDS:
        raise CdrError(
            f"encapsulation {bytes(data[:4]).hex()} is not plain CDR (XCDR1); ROS 2 uses 00 01 00 00"
        )
    buf = Buffer(data, align_offset=4)  # copies into its own bytearray
    try:
        msg = cls.deserialize(buf)
    except (struct.error, ValueError, IndexError, AssertionError) as exc:
        raise CdrError(f"cannot deserialize {cls.__name__}: {exc}") from exc
    # cyclonedds slices past the end of short input without complaint: check here.
    if buf.tell() > len(data):
        raise CdrError(f"{cls.__name__} data truncated: need {buf.tell()} bytes, got {len(data)}")
    return msg
