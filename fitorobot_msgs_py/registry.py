"""Lookup from ROS 2 type names to the message classes."""

from importlib import resources

from cyclonedds.idl import IdlStruct

from . import (
    builtin_interfaces,
    fitorobot_msgs,
    geometry_msgs,
    nav_msgs,
    rosgraph_msgs,
    sensor_msgs,
    std_msgs,
    tf2_msgs,
)
from ._schema import ros_type_name

ALL_TYPES: tuple[type[IdlStruct], ...] = (
    builtin_interfaces.Time,
    std_msgs.Header,
    geometry_msgs.Vector3,
    geometry_msgs.Quaternion,
    geometry_msgs.Point,
    geometry_msgs.Pose,
    geometry_msgs.PoseStamped,
    geometry_msgs.PoseWithCovariance,
    geometry_msgs.Twist,
    geometry_msgs.TwistWithCovariance,
    geometry_msgs.TwistWithCovarianceStamped,
    geometry_msgs.Transform,
    geometry_msgs.TransformStamped,
    tf2_msgs.TFMessage,
    nav_msgs.Odometry,
    nav_msgs.Path,
    sensor_msgs.JointState,
    sensor_msgs.Image,
    sensor_msgs.Imu,
    rosgraph_msgs.Clock,
    fitorobot_msgs.SlipEstimate,
    fitorobot_msgs.ControllerDiagnostics,
    fitorobot_msgs.LocalizerDiagnostics,
    fitorobot_msgs.TrackLoopStatus,
    fitorobot_msgs.NodeStatus,
)

#: The project's own package; its definitions ship as msg/*.msg.
PROJECT_PACKAGE = "fitorobot_msgs"


def registry() -> dict[str, type[IdlStruct]]:
    """A new dict {'nav_msgs/msg/Odometry': Odometry, ...} of every type in this package."""
    return {ros_type_name(cls): cls for cls in ALL_TYPES}


def get_type(name: str) -> type[IdlStruct]:
    """Class for 'pkg/msg/Type' (or the short 'pkg/Type'); KeyError if unknown."""
    pkg, sep, rest = name.partition("/")
    full = f"{pkg}/msg/{rest}" if sep and "/" not in rest else name
    try:
        return registry()[full]
    except KeyError:
        raise KeyError(f"unknown message type {name!r}") from None


def project_types() -> tuple[type[IdlStruct], ...]:
    return tuple(c for c in ALL_TYPES if ros_type_name(c).startswith(PROJECT_PACKAGE + "/"))


def msg_file_text(cls: type[IdlStruct]) -> str:
    """Text of the shipped .msg file of a fitorobot_msgs type."""
    pkg, _, name = ros_type_name(cls).split("/")
    if pkg != PROJECT_PACKAGE:
        raise ValueError(f"{pkg}/{name} is not a {PROJECT_PACKAGE} type; only those ship .msg files")
    return resources.files(__package__).joinpath("msg", f"{name}.msg").read_text(encoding="utf-8")
