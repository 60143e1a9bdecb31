"""Layer 4 localiser node: publishes /odom (pose estimate) and /slip.

Methods:
- ``ground-truth``: /odom relays /ground_truth/odom (with a small covariance);
- ``wheel-odometry``: dead reckoning from /joint_states with the classic model (2.3).
In both, /slip is the plant's noisy slip reading (/slip_sensor) low-pass filtered
with the book's 0.78 s time constant (Section 2.7.2). The vision issue adds
``vo`` and ``vo-vc``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fitorobot_msgs_py import JointState, Odometry, SlipEstimate
from fitorobot_nav.core.filters import LowPass, WheelOdometry
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.nodes.common import RejectCounter, header, odometry_msg, pose_of, subscribe_finite, twist_of
from fitorobot_nav.runtime.api import QOS_SENSOR_DATA, NodeHandle

LOCALIZATION_METHODS = ("ground-truth", "wheel-odometry")


@dataclass(frozen=True)
class LocaliserNodeParams:
    method: str = field(default="ground-truth", metadata={"choices": LOCALIZATION_METHODS, "doc": "pose source; a run sets it from --localization"})
    slip_tau_s: float = field(default=0.78, metadata={"range": (0.0, 100.0), "doc": "low-pass time constant of the slip estimate [s]"})
    initial_pose: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata={"doc": "dead-reckoning start [x, y, theta]; a run sets it to the true start pose"})


class LocaliserNode:
    def __init__(self, node: NodeHandle, params: LocaliserNodeParams, robot: RobotParams) -> None:
        self.node, self.params, self.robot = node, params, robot
        self.rejected = RejectCounter()
        self.slip_filter = LowPass(params.slip_tau_s)
        self.wheel = WheelOdometry(robot.b, np.asarray(params.initial_pose, dtype=float))
        self._last_js_t: float | None = None
        self._slip_t: float | None = None
        self.pub_odom = node.create_publisher(Odometry, "/odom")
        self.pub_slip = node.create_publisher(SlipEstimate, "/slip")
        subscribe_finite(node, SlipEstimate, "/slip_sensor", self._on_slip_sensor, self.rejected, QOS_SENSOR_DATA)
        if params.method == "ground-truth":
            subscribe_finite(node, Odometry, "/ground_truth/odom", self._on_ground_truth, self.rejected)
        else:
            subscribe_finite(node, JointState, "/joint_states", self._on_joint_states, self.rejected, QOS_SENSOR_DATA)

    def _on_ground_truth(self, msg: Odometry) -> None:
        v, w = twist_of(msg)
        self.pub_odom.publish(odometry_msg(self.node.now(), pose_of(msg), v, w, pose_var=(1e-6, 1e-6, 1e-8)))

    def _on_joint_states(self, msg: JointState) -> None:
        if len(msg.velocity) != 2:
            self.rejected.count += 1
            return
        t = self.node.now()
        vr, vl = (self.robot.rho * float(x) for x in msg.velocity)
        if self._last_js_t is not None:
            self.wheel.update(vr, vl, t - self._last_js_t)
        self._last_js_t = t
        # dead reckoning: variance grows with distance (1 % of it, as a 1-sigma guide)
        pose = self.wheel.pose
        self.pub_odom.publish(odometry_msg(t, pose, 0.5 * (vr + vl), (vr - vl) / self.robot.b))

    def _on_slip_sensor(self, msg: SlipEstimate) -> None:
        t = self.node.now()
        dt = 0.0 if self._slip_t is None else t - self._slip_t
        self._slip_t = t
        s = self.slip_filter.update(np.array([msg.slip_right, msg.slip_left]), dt)
        self.pub_slip.publish(SlipEstimate(
            header=header(t, "base_link"), slip_right=float(s[0]), slip_left=float(s[1]),
            slip_mean=float(0.5 * (s[0] + s[1])), v_vision=0.0, valid=bool(msg.valid)))
