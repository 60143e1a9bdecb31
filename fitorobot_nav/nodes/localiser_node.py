"""Layer 4 localiser node: publishes /odom (pose estimate) and /slip.

Methods:
- ``ground-truth``: /odom relays /ground_truth/odom (with a small covariance);
- ``wheel-odometry``: dead reckoning from /joint_states with the classic model (2.3);
- ``vo`` / ``vo-vc``: visual odometry on /groundcam/image_raw (3.7)-(3.9), heading from
  the ground camera (3.10)-(3.11) or from the pan camera's visual compass (3.12)-(3.14).
  Between frames the pose is propagated from the last visual fix with the extended
  model (2.5), the encoder track speeds and the estimated slip, so /odom keeps the
  encoder rate. Slip is estimated from the visual speed against the encoders (2.1),
  low-pass filtered (0.78 s), and published on /slip.
The localiser and the slip source come from the registry (core/estimation/registry.py): this
node subscribes to the inputs they declare, converts the messages, pairs camera frames with the
encoder readings, and publishes what their handlers return (one :meth:`LocaliserNode.publish_slip`).
/slip comes from ``slip_source``: ``vision`` (the VO speed against the encoders; vo/vo-vc
only), ``radar`` (the Doppler radar's forward speed, filtered 0.70 s, against the encoder
track speeds, filtered 0.78 s, by (2.1): :mod:`fitorobot_nav.core.estimation.slip`), or ``oracle``
(the plant's /slip_sensor, true slip plus noise, low-pass 0.78 s; only when asked for, and
labelled oracle in every output). ``auto``: vision with vo/vo-vc, radar otherwise.
Output topics can be remapped (``odom_topic``, ``slip_topic``, ``diagnostics_topic``),
so several localisers can run side by side on the same sensors.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fitorobot_msgs_py import (
    Image,
    Imu,
    JointState,
    LocalizerDiagnostics,
    Odometry,
    SlipEstimate,
    TwistWithCovarianceStamped,
    nanoseconds_from_time,
    sec_from_time,
)
from fitorobot_nav.core.estimation.interfaces import FrameReport, PoseEstimate, SlipReading
from fitorobot_nav.core.estimation.registry import (
    LOCALISER_NAMES,
    LOCALISERS,
    WHEEL_ODOMETRY_SLIP,
    LocaliserParams,
    build,
    resolve_slip_source,
)
from fitorobot_nav.core.estimation.slip_filter import SlipTracker
from fitorobot_nav.core.frames import ODOM, WORLD, RigidTransform
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.nodes.common import (
    NodeParameters,
    RejectCounter,
    StatusReporter,
    header,
    node_inputs,
    odometry_msg,
    pose_of,
    subscribe_finite,
    twist_of,
)
from fitorobot_nav.nodes.tf import OdometryWithTf
from fitorobot_nav.runtime.api import QOS_SENSOR_DATA, NodeHandle

LOCALIZATION_METHODS = LOCALISER_NAMES
VISION_METHODS = tuple(n for n, s in LOCALISERS.items() if s.vision)  # the methods that take camera frames (fused: with the vo source)
__all__ = ["LOCALIZATION_METHODS", "VISION_METHODS", "WHEEL_ODOMETRY_SLIP", "LocaliserNode", "LocaliserNodeParams",
           "make_node", "resolve_slip_source"]


@dataclass(frozen=True)
class LocaliserNodeParams(LocaliserParams):
    """The localiser's parameters (core/estimation/registry.py) and the node's output topics."""

    odom_topic: str = field(default="/odom", metadata={"doc": "output topic of the pose estimate"})
    slip_topic: str = field(default="/slip", metadata={"doc": "output topic of the slip estimate"})
    diagnostics_topic: str = field(default="/localiser/diagnostics", metadata={"doc": "output topic of the per-frame diagnostics"})


class LocaliserNode:
    """Wiring: the registry's localiser and slip source, their subscriptions, the frame pairing,
    and the publishers of /odom (with /tf), /slip and the per-frame diagnostics."""

    def __init__(self, node: NodeHandle, params: LocaliserNodeParams, robot: RobotParams) -> None:
        self.node, self.params, self.robot = node, params, robot
        self.rejected = RejectCounter()
        self.status = StatusReporter(node, self.rejected)
        self.pub_odom = node.create_publisher(Odometry, params.odom_topic)
        # odom -> base_link on /tf with every /odom; world -> odom fixed (the identity: the estimate
        # starts at initial_pose, given in world; core/frames.py)
        self.pub_odom = OdometryWithTf(node, self.pub_odom, {(WORLD, ODOM): RigidTransform()})
        self.pub_slip = node.create_publisher(SlipEstimate, params.slip_topic)
        self.slip_source = resolve_slip_source(params.slip_source, params.method)
        self.loc, self.slip = build(params, robot, params.slip_source)
        self.vision = self.loc.camera
        wants = self.loc.inputs | self.slip.inputs
        if "imu" in wants:
            subscribe_finite(node, Imu, "/imu", self._on_imu, self.rejected, QOS_SENSOR_DATA)
        if "radar" in wants:
            subscribe_finite(node, TwistWithCovarianceStamped, "/radar/velocity", self._on_radar, self.rejected, QOS_SENSOR_DATA)
        if "slip_sensor" in wants:
            subscribe_finite(node, SlipEstimate, "/slip_sensor", self._on_slip_sensor, self.rejected, QOS_SENSOR_DATA)
        if self.vision:
            self.pub_diag = node.create_publisher(LocalizerDiagnostics, params.diagnostics_topic)
            self._ground: tuple[float, np.ndarray] | None = None
            # encoder readings by stamp, to pair each frame with the reading just before it
            # whatever the arrival order (multi-process); a frame waits for its encoders
            self._enc_hist: deque[tuple[int, np.ndarray]] = deque(maxlen=64)
            self._pending: tuple[float, np.ndarray, np.ndarray | None] | None = None
            self.frames = 0
            self.frame_ms: list[float] = []
            self.lost_frames = 0
            self.outliers = 0
            self.reject_counts: dict[str, int] = {}  # cumulative per reason, as in the diagnostics
            self.flagged_frames = 0  # frames whose ground or pan match was not (fully) used
            subscribe_finite(node, Image, "/groundcam/image_raw", self._on_ground_image, self.rejected, QOS_SENSOR_DATA)
            if self.loc.compass:
                subscribe_finite(node, Image, "/pancam/image_raw", self._on_pan_image, self.rejected, QOS_SENSOR_DATA)
        if "ground_truth" in wants:
            subscribe_finite(node, Odometry, "/ground_truth/odom", self._on_ground_truth, self.rejected)
        if "encoders" in wants:
            subscribe_finite(node, JointState, "/joint_states", self._on_joint_states, self.rejected, QOS_SENSOR_DATA)

    @property
    def tracker(self) -> SlipTracker | None:
        """The signed slip filter in use (the localiser's or the slip source's), if any."""
        for part in (self.loc, self.slip):
            t = getattr(part, "tracker", None)
            if isinstance(t, SlipTracker):
                return t
        return None

    def publish_slip(self, t: float, s: SlipReading | None) -> None:
        if s is None:
            return
        self.pub_slip.publish(SlipEstimate(
            header=header(t, "base_link"), slip_right=float(s.i_r), slip_left=float(s.i_l),
            slip_mean=float(0.5 * (s.i_r + s.i_l)), v_vision=float(s.v_vision), valid=bool(s.valid),
            slip_right_variance=s.covariance[0], slip_left_variance=s.covariance[1], slip_covariance=s.covariance[2],
            held=s.held))

    def _publish_pose(self, t: float, e: PoseEstimate | None) -> None:
        if e is not None:
            self.pub_odom.publish(odometry_msg(t, e.pose, e.v, e.w, pose_var=e.pose_var, pose_cov=e.pose_cov,
                                               twist_cov=e.twist_cov, v_y=e.v_y))

    def _on_ground_truth(self, msg: Odometry) -> None:
        v, w = twist_of(msg)
        self._publish_pose(self.node.now(), self.loc.on_ground_truth(pose_of(msg), v, w))

    def _on_joint_states(self, msg: JointState) -> None:
        if len(msg.velocity) != 2 or len(msg.position) != 2:
            self.rejected.add()
            return
        t_ns = nanoseconds_from_time(msg.header.stamp)
        t = t_ns / 1e9  # the measurement's time (on inproc also the arrival time)
        vr, vl = (self.robot.rho * float(x) for x in msg.velocity)
        angles = np.asarray(msg.position, dtype=float)
        if "encoders" in self.slip.inputs:
            self.publish_slip(t, self.slip.on_encoders(t, angles, vr, vl))
        if "encoders" not in self.loc.inputs:
            return
        if self.vision:
            self._enc_hist.append((t_ns, angles))
        due = self.vision and self._pending is not None and t_ns >= round(self._pending[0] * 1e9)
        if due and self.loc.flush_frames_first:
            self._flush_pending()
        pose, slip = self.loc.on_encoders(t, angles, vr, vl)
        if self.slip.from_localiser:
            self.publish_slip(t, slip)
        self._publish_pose(t, pose)
        if due and not self.loc.flush_frames_first:
            self._flush_pending()

    def _on_imu(self, msg: Imu) -> None:
        var = float(msg.angular_velocity_covariance[8])
        if not var > 0:  # <= 0: the driver gives no yaw rate variance; -1: no rate at all
            self.rejected.add()
            return
        t, rate = sec_from_time(msg.header.stamp), float(msg.angular_velocity.z)
        for part in (self.loc, self.slip):
            if "imu" in part.inputs:
                part.on_imu(t, rate, var)

    def _on_radar(self, msg: TwistWithCovarianceStamped) -> None:
        var, speed = float(msg.twist.covariance[0]), float(msg.twist.twist.linear.x)
        if "radar" in self.loc.inputs:
            self.loc.on_radar(sec_from_time(msg.header.stamp), speed, var)
        if "radar" in self.slip.inputs:
            t = self.node.now()
            self.publish_slip(t, self.slip.on_radar(t, speed, var))

    def _on_slip_sensor(self, msg: SlipEstimate) -> None:
        t = self.node.now()
        self.publish_slip(t, self.slip.on_slip_sensor(t, float(msg.slip_right), float(msg.slip_left), bool(msg.valid)))

    # ------------------------------------------------------------------ vision

    def _on_ground_image(self, msg: Image) -> None:
        img = _image_array(msg)
        if img is None:
            self.rejected.add()
            return
        if not self.loc.compass:
            self._frame(sec_from_time(msg.header.stamp), img, None)
        else:
            self._ground = (sec_from_time(msg.header.stamp), img)

    def _on_pan_image(self, msg: Image) -> None:
        img = _image_array(msg)
        if img is None or self._ground is None:
            if img is None:
                self.rejected.add()
            return
        t, ground = self._ground
        if abs(t - sec_from_time(msg.header.stamp)) > 1e-6:  # frames are taken together
            return
        self._ground = None
        self._frame(t, ground, img)

    def _frame(self, t: float, ground: np.ndarray, pan: np.ndarray | None) -> None:
        """Pair the frame with the encoder angles at its own time: the reading stamped at the
        frame, else the two readings around it interpolated. The plant publishes a tick's frame
        before its encoder reading, so the frame usually waits for the next reading; a frame
        paired with the reading before it instead would see the encoders 1/50 s early, which on
        an acceleration ramp reads as slip (6 mm/s at 0.3 m/s^2, 5 % at 0.1 m/s)."""
        if self._pending is not None:
            self._flush_pending()
        hist = self._enc_hist
        if hist and hist[-1][0] >= round(t * 1e9):
            self._process_frame(t, ground, pan, self._encoders_at(round(t * 1e9)))
        else:
            self._pending = (t, ground, pan)

    def _encoders_at(self, t_ns: int) -> np.ndarray | None:
        """Encoder angles at t_ns, linear between the readings around it (the latest before if
        none is later; None if none is before)."""
        before = [(s, a) for s, a in self._enc_hist if s <= t_ns]
        if not before:
            return None
        s0, a0 = before[-1]
        after = [(s, a) for s, a in self._enc_hist if s > t_ns]
        if s0 == t_ns or not after:
            return a0
        s1, a1 = after[0]
        return a0 + (a1 - a0) * ((t_ns - s0) / (s1 - s0))

    def _flush_pending(self) -> None:
        assert self._pending is not None
        t, ground, pan = self._pending
        self._pending = None
        self._process_frame(t, ground, pan, self._encoders_at(round(t * 1e9)))

    def _process_frame(self, t: float, ground: np.ndarray, pan: np.ndarray | None, enc: np.ndarray | None) -> None:
        t0 = time.perf_counter()
        rep = self.loc.on_frame(t, ground, pan, enc)
        if rep is None:
            return
        self._count_frame(rep)
        now = self.node.now()
        if self.slip.from_localiser:
            self.publish_slip(now, rep.slip)
        self._publish_diagnostics(now, t0, rep)

    def _count_frame(self, rep: FrameReport) -> None:
        r = rep.vo
        self.frames += 1
        self.lost_frames += int(r.lost)
        self.outliers = r.outlier_count
        self.reject_counts = rep.reject_counts
        self.flagged_frames += int(rep.flagged)

    def _publish_diagnostics(self, now: float, t0: float, rep: FrameReport) -> None:
        """The frame's /localiser/diagnostics, its time measured from t0 (perf_counter)."""
        ms = 1000.0 * (time.perf_counter() - t0)
        self.frame_ms.append(ms)
        r = rep.vo
        self.pub_diag.publish(LocalizerDiagnostics(
            header=header(now, "base_link"), method=self.params.method, frame_time_ms=ms,
            ground_score=float(r.ground_score), pan_score=float(r.pan_score), lost=bool(r.lost),
            lost_frames=self.lost_frames, rejected_outliers=self.outliers, rejected_messages=self.rejected.count,
            ground_reject=rep.reasons[0], pan_reject=rep.reasons[1], reject_reasons=list(self.reject_counts),
            reject_counts=[int(n) for n in self.reject_counts.values()]))


def _image_array(msg: Image) -> np.ndarray | None:
    """mono8 image as an (H, W) array, or None if the message is malformed."""
    if msg.encoding != "mono8" or msg.step != msg.width or len(msg.data) != msg.height * msg.width:
        return None
    return np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width)


@dataclass(frozen=True)
class LocaliserInputs:
    """The localiser's run-level inputs (beside its own section), filled in by the run plan."""

    robot: RobotParams = field(default_factory=RobotParams)


def make_node(node: NodeHandle, parameters: NodeParameters = None) -> LocaliserNode:
    """Factory: the node's own section and its :class:`LocaliserInputs`."""
    params, x = node_inputs(node, LocaliserNodeParams, LocaliserInputs, parameters)
    return LocaliserNode(node, params, x.robot)
