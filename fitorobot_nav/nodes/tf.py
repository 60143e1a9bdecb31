"""tf broadcasting for the nodes, as tf2_ros does it: ``tf2_msgs/TFMessage`` on ``/tf``
(keep last 100, reliable, volatile: DynamicBroadcasterQoS) and on ``/tf_static`` (keep last 1,
reliable, transient local: StaticBroadcasterQoS; one message holding every static transform of
the node, so a late subscriber gets them all) [ros2/geometry2@jazzy: tf2_ros/qos.hpp,
static_transform_broadcaster.cpp]. Frames: fitorobot_nav/core/frames.py, docs/topics.md.
"""

from __future__ import annotations

from collections.abc import Mapping

from fitorobot_msgs_py import (
    Header,
    Odometry,
    Quaternion,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Vector3,
    sec_from_time,
)
from fitorobot_nav.core.frames import RigidTransform
from fitorobot_nav.nodes.common import has_listener, header
from fitorobot_nav.runtime.api import QOS_TF, QOS_TF_STATIC, NodeHandle, Publisher

TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
TF_QOS = QOS_TF
TF_STATIC_QOS = QOS_TF_STATIC


def transform_msg(t: float, parent: str, child: str, tr: RigidTransform) -> TransformStamped:
    return TransformStamped(header=header(t, parent), child_frame_id=child,
                            transform=Transform(translation=Vector3(*tr.translation), rotation=Quaternion(*tr.rotation)))


def odometry_transform(msg: Odometry, child_frame_id: str | None = None) -> TransformStamped:
    """header.frame_id -> child_frame_id at the message's stamp, the pose copied exactly (the
    transform and the odometry message then agree bit for bit, as nav2 and robot_localization expect)."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    stamp = Time(sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec)
    return TransformStamped(header=Header(stamp=stamp, frame_id=msg.header.frame_id),
                            child_frame_id=child_frame_id or msg.child_frame_id,
                            transform=Transform(translation=Vector3(p.x, p.y, p.z), rotation=Quaternion(q.x, q.y, q.z, q.w)))


class TfBroadcaster:
    def __init__(self, node: NodeHandle) -> None:
        self.pub = node.create_publisher(TFMessage, TF_TOPIC, TF_QOS)

    def send(self, *transforms: TransformStamped) -> None:
        self.pub.publish(TFMessage(transforms=list(transforms)))


class StaticTfBroadcaster:
    """Static transforms of one node, all in one latched message."""

    def __init__(self, node: NodeHandle) -> None:
        self.pub = node.create_publisher(TFMessage, TF_STATIC_TOPIC, TF_STATIC_QOS)
        self.sent = False

    def send(self, t: float, parent_child: Mapping[tuple[str, str], RigidTransform]) -> None:
        self.pub.publish(TFMessage(transforms=[transform_msg(t, parent, child, tr)
                                               for (parent, child), tr in parent_child.items()]))
        self.sent = True




class OdometryWithTf:
    """Wraps an /odom-style publisher: each Odometry also goes out as its transform on /tf
    (header.frame_id -> ``child`` or the message's child_frame_id), and with the first one,
    once, the node's static transforms on /tf_static (at that message's stamp; published on
    the first message rather than at construction so an in-process recorder built after the
    nodes sees it too)."""

    def __init__(self, node: NodeHandle, pub: Publisher, static: Mapping[tuple[str, str], RigidTransform],
                 child: str | None = None) -> None:
        self.pub, self.child, self.static = pub, child, dict(static)
        self.topic = pub.topic
        self.tf = TfBroadcaster(node)
        self.tf_static = StaticTfBroadcaster(node) if self.static else None

    def publish(self, msg: Odometry) -> None:
        self.pub.publish(msg)
        if self.tf_static is not None and not self.tf_static.sent:
            self.tf_static.send(sec_from_time(msg.header.stamp), self.static)
        if has_listener(self.tf.pub):  # a recorder or a tf listener; nothing else can see it
            self.tf.send(odometry_transform(msg, self.child))

    def destroy(self) -> None:
        self.pub.destroy()
