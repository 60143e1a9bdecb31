"""Message conversion and input guarding shared by the nodes (no algorithms here)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from fitorobot_msgs_py import (
    Header,
    JointState,
    NodeStatus,
    Odometry,
    is_finite,
    quaternion_from_yaw,
    time_from_sec,
    yaw_from_quaternion,
)
from fitorobot_nav.params import ConfigError, from_mapping, to_mapping
from fitorobot_nav.runtime.api import QOS_DEFAULT, QOS_LATCHED, NodeHandle, QoS

JOINT_NAMES = ["right_sprocket_joint", "left_sprocket_joint"]
STATUS_TOPIC = "/node_status"
#: prefix of the /controller/diagnostics keys that are published but not summarised
DETAIL_PREFIX = "detail/"
T = TypeVar("T")


@dataclass
class RejectCounter:
    """Counts messages dropped for non-finite values (reported in faults)."""

    count: int = 0
    on_change: Callable[[], None] | None = None

    def add(self, n: int = 1) -> None:
        self.count += n
        if self.on_change is not None:
            self.on_change()


class StatusReporter:
    """Publishes the node's cumulative counters on /node_status when they change.

    Reliable + transient local, depth 1: the evaluation (or a late joiner) always has the
    last value, so summary.json's fault counts come from topics on every backend.
    """

    def __init__(self, node: NodeHandle, rejected: RejectCounter) -> None:
        self.node, self.rejected = node, rejected
        self.counters: dict[str, float] = {}
        self._pub = node.create_publisher(NodeStatus, STATUS_TOPIC, QOS_LATCHED)
        rejected.on_change = self.publish
        self.publish()

    def set(self, key: str, value: float) -> None:
        if self.counters.get(key) != value:
            self.counters[key] = float(value)
            self.publish()

    def publish(self) -> None:
        # "pid" first: a launcher tells its own node processes from another run's on the domain
        self._pub.publish(NodeStatus(header=header(self.node.now(), ""), node=self.node.name,
                                     rejected_messages=self.rejected.count, keys=["pid", *self.counters],
                                     values=[float(os.getpid()), *self.counters.values()]))


def node_parameters(node: NodeHandle, cls: type[T], extras: Mapping[str, Any]) -> tuple[T, dict[str, Any]]:
    """Split a node's ros__parameters into its own section (validated as ``cls``) and the
    run-level extras it also needs (``extras``: name -> parameter class, or None to
    take the raw value; a missing extra takes the class's defaults)."""
    params = dict(node.parameters)
    params.pop("use_sim_time", None)  # read by the backend
    got: dict[str, Any] = {}
    for key, tp in extras.items():
        raw = params.pop(key, None)
        if tp is None:
            got[key] = raw
        elif isinstance(raw, tp):
            got[key] = raw
        else:
            got[key] = from_mapping(tp, raw if raw is not None else {}, where=f"{node.name}.{key}")
    return from_mapping(cls, params, where=node.name), got


P = TypeVar("P")
#: a node's ros__parameters as a factory is handed them: the run plan's piece for the node
#: (in-process, straight from the plan) or None (read from the handle: the parameter file)
NodeParameters = Mapping[str, Any] | None


def node_inputs(node: NodeHandle, cls: type[T], inputs: type[P], parameters: NodeParameters = None) -> tuple[T, P]:
    """A node's ros__parameters read as its own section (``cls``) and its run-level
    ``Inputs`` (``inputs``, a frozen dataclass the run plan filled in: the same class the
    graph builder writes with :func:`parameter_file`); both validated, each key once.
    ``parameters``: the plan's piece for this node (the in-process runner hands it over
    directly); None: the handle's (a node process's parameter file)."""
    params = dict(node.parameters if parameters is None else parameters)
    params.pop("use_sim_time", None)  # read by the backend
    names = {f.name for f in dataclasses.fields(inputs)}  # type: ignore[arg-type]
    got = {k: params.pop(k) for k in list(params) if k in names}
    return from_mapping(cls, params, where=node.name), from_mapping(inputs, got, where=node.name)


def parameter_file(params: Any, inputs: Any, use_sim_time: bool = False) -> dict[str, Any]:
    """The ros__parameters of one node: its own section and its ``Inputs``, side by side
    (a name in both is a programming error), and ``use_sim_time`` for the backend."""
    own, run = to_mapping(params), to_mapping(inputs)
    clash = sorted(set(own) & set(run))
    if clash:
        raise ValueError(f"{type(inputs).__name__} repeats parameters of {type(params).__name__}: {clash}")
    return {"use_sim_time": bool(use_sim_time), **own, **run}


def require(value: Any, what: str) -> Any:
    if value is None:
        raise ConfigError(f"missing parameter {what}")
    return value


def subscribe_finite(
    node: NodeHandle,
    msg_type: type,
    topic: str,
    callback: Callable[[Any], None],
    counter: RejectCounter,
    qos: QoS = QOS_DEFAULT,
) -> Any:
    """Subscribe, dropping (and counting) any message with a NaN/inf field."""

    def guarded(msg: Any) -> None:
        if not is_finite(msg):
            counter.add()
            if counter.count <= 5 or counter.count % 100 == 0:
                node.log("warn", f"dropped non-finite message on {topic} (total {counter.count})")
            return
        callback(msg)

    return node.create_subscription(msg_type, topic, guarded, qos)


def has_listener(pub: Any) -> bool:
    """Whether a message on ``pub`` reaches anyone: its live subscriptions (rclpy's
    ``get_subscription_count``, the in-process publisher's too); a backend without the count
    always sends. Topics that only a recorder or a listener reads (/tf, /track_loops/status) are
    built only then."""
    count = getattr(pub, "get_subscription_count", None)
    return count is None or count() > 0


def header(t: float, frame_id: str) -> Header:
    return Header(stamp=time_from_sec(t), frame_id=frame_id)


def odometry_msg(
    t: float,
    pose: np.ndarray,
    v: float,
    omega: float,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    pose_var: tuple[float, float, float] | None = None,
    pose_cov: np.ndarray | None = None,
    twist_cov: np.ndarray | None = None,
    v_y: float = 0.0,
) -> Odometry:
    """nav_msgs/Odometry; ``pose_cov`` / ``twist_cov``: full 3x3 covariances of (x, y, yaw) and
    (v_x, v_y, w) into the 6x6 row-major (x, y, z, roll, pitch, yaw) blocks, z / roll / pitch
    marked unknown (1e6): a planar estimate."""
    msg = Odometry(header=header(t, frame_id), child_frame_id=child_frame_id)
    p = msg.pose.pose
    p.position.x, p.position.y = float(pose[0]), float(pose[1])
    p.orientation = quaternion_from_yaw(float(pose[2]))
    msg.twist.twist.linear.x = float(v)
    msg.twist.twist.linear.y = float(v_y)
    msg.twist.twist.angular.z = float(omega)
    if pose_cov is not None:
        msg.pose.covariance = _planar_covariance(pose_cov)
    if twist_cov is not None:
        msg.twist.covariance = _planar_covariance(twist_cov)
    if pose_var is not None:
        cov = [0.0] * 36
        cov[0], cov[7], cov[35] = float(pose_var[0]), float(pose_var[1]), float(pose_var[2])
        # z, roll, pitch are not estimated (planar robot): mark them unknown-large
        cov[14] = cov[21] = cov[28] = 1e6
        msg.pose.covariance = cov
    return msg


def _planar_covariance(c3: np.ndarray) -> list[float]:
    # (x, y, yaw) into rows and columns 0, 1, 5 of the 6x6; the nine values read at once
    # (tolist: the same floats as float(c3[i, j]), without nine numpy indexings per message)
    (a, b, c), (d, e, f), (g, h, k) = np.asarray(c3, dtype=float).tolist()
    u = 1e6  # z, roll, pitch: not estimated
    return [a, b, 0.0, 0.0, 0.0, c,
            d, e, 0.0, 0.0, 0.0, f,
            0.0, 0.0, u, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, u, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, u, 0.0,
            g, h, 0.0, 0.0, 0.0, k]


def pose_of(msg: Odometry) -> np.ndarray:
    p = msg.pose.pose
    return np.array([p.position.x, p.position.y, yaw_from_quaternion(p.orientation)])


def twist_of(msg: Odometry) -> tuple[float, float]:
    return msg.twist.twist.linear.x, msg.twist.twist.angular.z


def joint_state_msg(t: float, position: np.ndarray | None, velocity: np.ndarray | None,
                    effort: np.ndarray | None = None) -> JointState:
    return JointState(
        header=header(t, "base_link"),
        name=list(JOINT_NAMES),
        position=[] if position is None else [float(v) for v in position],
        velocity=[] if velocity is None else [float(v) for v in velocity],
        effort=[] if effort is None else [float(v) for v in effort],
    )
