"""Python mirrors of the ROS 2 Jazzy messages fitorobot-nav uses, with ROS 2 CDR.

Each message is a ``cyclonedds.idl.IdlStruct`` dataclass named with its ROS 2 DDS type
name (e.g. ``nav_msgs::msg::dds_::Odometry_``), so the DDS backend can publish it to
real ROS 2 nodes, and ``serialize``/``deserialize`` give the bytes ROS 2 puts on the
wire and in bags (XCDR1, little-endian, header 00 01 00 00).
"""

from ._schema import (
    FieldSpec,
    dds_type_name,
    is_finite,
    message_fields,
    msg_definition,
    ros_type_name,
)
from .builtin_interfaces import Time
from .cdr import CDR_LE_HEADER, CdrError, deserialize, serialize
from .fitorobot_msgs import (
    ControllerDiagnostics,
    LocalizerDiagnostics,
    NodeStatus,
    SlipEstimate,
    TrackLoopStatus,
)
from .geometry_msgs import (
    Point,
    Pose,
    PoseStamped,
    PoseWithCovariance,
    Quaternion,
    Transform,
    TransformStamped,
    Twist,
    TwistWithCovariance,
    TwistWithCovarianceStamped,
    Vector3,
    zero_covariance,
)
from .helpers import (
    nanoseconds_from_time,
    quaternion_from_yaw,
    sec_from_time,
    time_from_nanoseconds,
    time_from_sec,
    yaw_from_quaternion,
)
from .nav_msgs import Odometry, Path
from .registry import ALL_TYPES, get_type, msg_file_text, project_types, registry
from .rihs01 import type_hash
from .rosgraph_msgs import Clock
from .sensor_msgs import Image, Imu, JointState
from .std_msgs import Header
from .tf2_msgs import TFMessage

__all__ = [
    "ALL_TYPES",
    "CDR_LE_HEADER",
    "CdrError",
    "Clock",
    "ControllerDiagnostics",
    "FieldSpec",
    "Header",
    "Image",
    "Imu",
    "JointState",
    "LocalizerDiagnostics",
    "NodeStatus",
    "Odometry",
    "Path",
    "Point",
    "Pose",
    "PoseStamped",
    "PoseWithCovariance",
    "Quaternion",
    "SlipEstimate",
    "TFMessage",
    "Time",
    "TrackLoopStatus",
    "Transform",
    "TransformStamped",
    "Twist",
    "TwistWithCovariance",
    "TwistWithCovarianceStamped",
    "Vector3",
    "dds_type_name",
    "deserialize",
    "get_type",
    "is_finite",
    "message_fields",
    "msg_definition",
    "msg_file_text",
    "nanoseconds_from_time",
    "project_types",
    "quaternion_from_yaw",
    "registry",
    "ros_type_name",
    "sec_from_time",
    "serialize",
    "time_from_nanoseconds",
    "time_from_sec",
    "type_hash",
    "yaw_from_quaternion",
    "zero_covariance",
]
