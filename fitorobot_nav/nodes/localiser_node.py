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
/slip comes from ``slip_source``: ``vision`` (the VO speed against the encoders; vo/vo-vc
only), ``radar`` (the Doppler radar's forward speed, filtered 0.70 s, against the encoder
track speeds, filtered 0.78 s, by (2.1): :mod:`fitorobot_nav.core.slip`), or ``oracle``
(the plant's /slip_sensor, true slip plus noise, low-pass 0.78 s; only when asked for, and
labelled oracle in every output). ``auto``: vision with vo/vo-vc, radar otherwise.
Output topics can be remapped (``odom_topic``, ``slip_topic``, ``diagnostics_topic``),
so several localisers can run side by side on the same sensors.
"""

from __future__ import annotations

import dataclasses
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
from fitorobot_nav.core.filters import LowPass, WheelOdometry
from fitorobot_nav.core.frames import ODOM, WORLD, RigidTransform
from fitorobot_nav.core.fused import FusedParams, FusedUpdate
from fitorobot_nav.core.fused_localizer import FusedLocalizer
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.slip import SLIP_SOURCES, RadarSlipEstimator, RadarSlipParams
from fitorobot_nav.core.slip_filter import (
    SlipFilterEstimate,
    SlipFilterParams,
    SlipModel,
    SlipSourcesParams,
    SlipTracker,
)
from fitorobot_nav.core.vision import SlipParams, VOParams
from fitorobot_nav.core.vision.localizer import VisionLocalizer
from fitorobot_nav.core.vision.odometry import VOResult
from fitorobot_nav.nodes.common import (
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

LOCALIZATION_METHODS = ("fused", "vo-vc", "vo", "wheel-odometry", "ground-truth")
WHEEL_ODOMETRY_SLIP = ("online", "model", "classic")
VISION_METHODS = ("vo", "vo-vc", "fused")  # the methods that take camera frames (fused: with the vo source)


def resolve_slip_source(source: str, method: str) -> str:
    """``auto`` -> vision with a vision method, radar otherwise; vision needs a vision method
    (with ``fused``, vision means the fused filter's own slip states)."""
    if source == "auto":
        return "vision" if method in VISION_METHODS else "radar"
    if source == "vision" and method not in VISION_METHODS:
        raise ValueError(f"slip source 'vision' needs vo or vo-vc localisation, not {method!r}")
    return source


@dataclass(frozen=True)
class LocaliserNodeParams:
    method: str = field(default="fused", metadata={"choices": LOCALIZATION_METHODS, "doc": "pose source: fused (one EKF on encoders, VO, compass, gyro and radar: core/fused.py, docs/localisation.md), the book's vo-vc or vo, wheel-odometry, or the ground-truth oracle; --localization overrides it (the book profile: vo-vc)"})
    slip_source: str = field(default="auto", metadata={"choices": ("auto", *SLIP_SOURCES), "doc": "where /slip comes from: vision, radar or oracle; auto: vision with vo/vo-vc, radar otherwise; a run sets it from --slip-source"})
    slip_tau_s: float = field(default=0.78, metadata={"range": (0.0, 100.0), "doc": "low-pass time constant of the oracle slip reading [s]"})
    radar_slip: RadarSlipParams = field(default_factory=RadarSlipParams)
    initial_pose: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata={"doc": "dead-reckoning start [x, y, theta]; a run sets it to the true start pose"})
    vo: VOParams = field(default_factory=VOParams)
    slip: SlipParams = field(default_factory=SlipParams)
    slip_filter: SlipFilterParams = field(default_factory=SlipFilterParams)
    slip_sources: SlipSourcesParams = field(default_factory=SlipSourcesParams)
    slip_model: SlipModel = field(default_factory=SlipModel)
    fused: FusedParams = field(default_factory=FusedParams)
    encoder_angle_noise_rad: float = field(default=0.0005, metadata={"range": (0.0, 0.1), "doc": "std of an encoder angle reading [rad] (the encoders' data sheet; the fused filter's prediction noise)"})
    wheel_odometry_slip: str = field(default="online", metadata={"choices": WHEEL_ODOMETRY_SLIP, "doc": "wheel-odometry: the EKM (2.5) with the online signed slip (the radar+gyro filter; the slip model while it has none), with the slip model alone (slip_model, e.g. from `fitorobot-nav calibrate`), or the classic model (2.3)"})
    odom_topic: str = field(default="/odom", metadata={"doc": "output topic of the pose estimate"})
    slip_topic: str = field(default="/slip", metadata={"doc": "output topic of the slip estimate"})
    diagnostics_topic: str = field(default="/localiser/diagnostics", metadata={"doc": "output topic of the per-frame diagnostics"})


class LocaliserNode:
    def __init__(self, node: NodeHandle, params: LocaliserNodeParams, robot: RobotParams) -> None:
        self.node, self.params, self.robot = node, params, robot
        self.rejected = RejectCounter()
        self.status = StatusReporter(node, self.rejected)
        self.slip_filter = LowPass(params.slip_tau_s)
        self.wheel = WheelOdometry(robot.b, np.asarray(params.initial_pose, dtype=float))
        self._last_js_t: float | None = None
        self._slip_t: float | None = None
        self.pub_odom = node.create_publisher(Odometry, params.odom_topic)
        # odom -> base_link on /tf with every /odom; world -> odom fixed (the identity: the estimate
        # starts at initial_pose, given in world; core/frames.py)
        self.pub_odom = OdometryWithTf(node, self.pub_odom, {(WORLD, ODOM): RigidTransform()})
        self.pub_slip = node.create_publisher(SlipEstimate, params.slip_topic)
        self.fused: FusedLocalizer | None = None
        if params.method == "fused":
            self.fused = FusedLocalizer(params.fused, params.vo, params.slip_filter, robot, params.initial_pose,
                                        params.slip_model, params.encoder_angle_noise_rad)
        self.vision = params.method in VISION_METHODS and (self.fused is None or self.fused.camera)
        self.slip_source = resolve_slip_source(params.slip_source, params.method)
        self._radar_t: float | None = None
        self._enc_t: float | None = None
        sp = params.slip_sources
        # the signed per-track filter (issue 15) unless the book's (2.1) estimators are asked for
        self.tracker: SlipTracker | None = None
        if self.fused is not None:
            self._subscribe_fused(self.fused)
        elif sp.estimator == "filter" and self.slip_source in ("vision", "radar"):
            self.tracker = SlipTracker(params.slip_filter, sp, robot.b, robot.rho, timed=self.slip_source == "radar",
                                       model=params.slip_model)
            if sp.use_gyro:
                subscribe_finite(node, Imu, "/imu", self._on_imu, self.rejected, QOS_SENSOR_DATA)
            if sp.use_radar:
                subscribe_finite(node, TwistWithCovarianceStamped, "/radar/velocity", self._on_radar, self.rejected, QOS_SENSOR_DATA)
        elif self.slip_source == "radar":
            self.radar_slip = RadarSlipEstimator(params.radar_slip)
            subscribe_finite(node, TwistWithCovarianceStamped, "/radar/velocity", self._on_radar, self.rejected, QOS_SENSOR_DATA)
        if self.slip_source == "oracle":
            subscribe_finite(node, SlipEstimate, "/slip_sensor", self._on_slip_sensor, self.rejected, QOS_SENSOR_DATA)
        self._oracle_slip: tuple[float, float] | None = None
        if self.vision and self.fused is None:
            self.core = VisionLocalizer(dataclasses.replace(params.vo, method=params.method), params.slip, robot,
                                        params.initial_pose, tracker=self.tracker if self.slip_source == "vision" else None)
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
            if params.method == "vo-vc" or (self.fused is not None and self.fused.uses_compass):
                subscribe_finite(node, Image, "/pancam/image_raw", self._on_pan_image, self.rejected, QOS_SENSOR_DATA)
        if params.method == "ground-truth":
            subscribe_finite(node, Odometry, "/ground_truth/odom", self._on_ground_truth, self.rejected)
        if params.method != "ground-truth" or self.slip_source == "radar":
            subscribe_finite(node, JointState, "/joint_states", self._on_joint_states, self.rejected, QOS_SENSOR_DATA)

    def _subscribe_fused(self, fused: FusedLocalizer) -> None:
        src, node = fused.params.sources, self.node
        if "gyro" in src:
            subscribe_finite(node, Imu, "/imu", self._on_imu, self.rejected, QOS_SENSOR_DATA)
        if "radar" in src or self.slip_source == "radar":
            subscribe_finite(node, TwistWithCovarianceStamped, "/radar/velocity", self._on_radar, self.rejected, QOS_SENSOR_DATA)
        if self.slip_source == "radar":
            self.radar_slip = RadarSlipEstimator(self.params.radar_slip)

    def _on_joint_states_fused(self, t: float, t_ns: int, angles: np.ndarray) -> None:
        """Fused: a frame waiting for this reading is processed first (the filter is predicted to
        the frame's time, the window closed), then the prediction to this reading, then /odom."""
        assert self.fused is not None
        if self.vision:
            self._enc_hist.append((t_ns, angles))
            if self._pending is not None and t_ns >= round(self._pending[0] * 1e9):
                self._flush_pending()
        up = self.fused.on_encoders(t, angles)
        if up is not None:
            self._publish_fused_slip(t, up)
        f = self.fused.filter
        v, vy, w, tc = f.twist()
        self.pub_odom.publish(odometry_msg(t, f.pose, v, w, pose_cov=f.pose_covariance, twist_cov=tc, v_y=vy))

    def _publish_fused_slip(self, t: float, up: FusedUpdate, v_vision: float = 0.0) -> None:
        if self.slip_source == "vision":
            self._publish_filtered(t, up.slip, v_vision)

    def _on_ground_truth(self, msg: Odometry) -> None:
        v, w = twist_of(msg)
        self.pub_odom.publish(odometry_msg(self.node.now(), pose_of(msg), v, w, pose_var=(1e-6, 1e-6, 1e-8)))

    def _on_joint_states(self, msg: JointState) -> None:
        if len(msg.velocity) != 2 or len(msg.position) != 2:
            self.rejected.add()
            return
        t_ns = nanoseconds_from_time(msg.header.stamp)
        t = t_ns / 1e9  # the measurement's time (on inproc also the arrival time)
        vr, vl = (self.robot.rho * float(x) for x in msg.velocity)
        if self.slip_source == "radar" and self.tracker is not None:
            est = self.tracker.on_encoders(t, np.asarray(msg.position, dtype=float))
            if est is not None:
                self._publish_filtered(t, est)
        elif self.slip_source == "radar":
            self.radar_slip.update_encoders(vr, vl, 0.0 if self._enc_t is None else t - self._enc_t)
            self._enc_t = t
        if self.params.method == "ground-truth":
            return
        if self.fused is not None:
            self._on_joint_states_fused(t, t_ns, np.asarray(msg.position, dtype=float))
            return
        if self.vision:
            angles = np.asarray(msg.position, dtype=float)
            self._enc_hist.append((t_ns, angles))
            pose = self.core.on_encoders(angles)
            cov = np.diag(self.core.covariance)
            self.pub_odom.publish(odometry_msg(t, pose, 0.5 * (vr + vl), (vr - vl) / self.robot.b,
                                               pose_var=(float(cov[0]), float(cov[1]), float(cov[2]))))
            if self._pending is not None and t_ns >= round(self._pending[0] * 1e9):
                self._flush_pending()
            return
        if self._last_js_t is not None:
            self.wheel.update(vr, vl, t - self._last_js_t, self._wheel_slip(vr, vl))
        self._last_js_t = t
        pose = self.wheel.pose
        self.pub_odom.publish(odometry_msg(t, pose, 0.5 * (vr + vl), (vr - vl) / self.robot.b))

    def _wheel_slip(self, vr: float, vl: float) -> tuple[float, float]:
        """The slip wheel odometry propagates the EKM with (``wheel_odometry_slip``)."""
        mode = self.params.wheel_odometry_slip
        if mode == "classic":
            return 0.0, 0.0
        if mode == "online":
            if self.tracker is not None and self.tracker.updates and self.tracker.last.valid:
                return self.tracker.last.i_r, self.tracker.last.i_l
            if self._oracle_slip is not None:
                return self._oracle_slip
        return self.params.slip_model.slips(vr, vl, self.robot.b)

    def _on_imu(self, msg: Imu) -> None:
        var = float(msg.angular_velocity_covariance[8])
        if not var > 0:  # <= 0: the driver gives no yaw rate variance; -1: no rate at all
            self.rejected.add()
        elif self.fused is not None:
            self.fused.filter.add_gyro(sec_from_time(msg.header.stamp), float(msg.angular_velocity.z), var)
        else:
            assert self.tracker is not None
            self.tracker.add_gyro(float(msg.angular_velocity.z), var)

    def _publish_filtered(self, t: float, est: SlipFilterEstimate, v_vision: float = 0.0, lost: bool = False) -> None:
        """/slip from the signed slip filter's estimate (invalid on a lost frame too)."""
        self.pub_slip.publish(SlipEstimate(
            header=header(t, "base_link"), slip_right=est.i_r, slip_left=est.i_l, slip_mean=0.5 * (est.i_r + est.i_l),
            v_vision=float(v_vision), valid=est.valid and not lost, slip_right_variance=est.var_r,
            slip_left_variance=est.var_l, slip_covariance=est.cov_rl, held=est.held))

    # ------------------------------------------------------------------ vision

    def _on_ground_image(self, msg: Image) -> None:
        img = _image_array(msg)
        if img is None:
            self.rejected.add()
            return
        if self.params.method == "vo" or (self.fused is not None and not self.fused.uses_compass):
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
        if self.fused is not None:
            self._process_frame_fused(t, ground, pan, enc)
            return
        t0 = time.perf_counter()
        est = self.core.on_frame(t, ground, pan, enc)
        if est is None:
            return
        r = est.vo
        self._count_frame(r, dict(r.reject_counts), bool(r.ground_reject or r.pan_reject))
        now = self.node.now()
        ir, il = est.slip
        if self.slip_source == "vision" and est.filtered is not None:
            self._publish_filtered(now, est.filtered, est.v_vision, r.lost)
        elif self.slip_source == "vision":
            self.pub_slip.publish(SlipEstimate(
                header=header(now, "base_link"), slip_right=float(ir), slip_left=float(il),
                slip_mean=float(0.5 * (ir + il)), v_vision=float(est.v_vision), valid=not r.lost))
        self._publish_diagnostics(now, t0, r, r.ground_reject, r.pan_reject)

    def _count_frame(self, r: VOResult, reject_counts: dict[str, int], flagged: bool) -> None:
        self.frames += 1
        self.lost_frames += int(r.lost)
        self.outliers = r.outlier_count
        self.reject_counts = reject_counts
        self.flagged_frames += int(flagged)

    def _publish_diagnostics(self, now: float, t0: float, r: VOResult, ground_reject: str, pan_reject: str) -> None:
        """The frame's /localiser/diagnostics, its time measured from t0 (perf_counter)."""
        ms = 1000.0 * (time.perf_counter() - t0)
        self.frame_ms.append(ms)
        self.pub_diag.publish(LocalizerDiagnostics(
            header=header(now, "base_link"), method=self.params.method, frame_time_ms=ms,
            ground_score=float(r.ground_score), pan_score=float(r.pan_score), lost=bool(r.lost),
            lost_frames=self.lost_frames, rejected_outliers=self.outliers, rejected_messages=self.rejected.count,
            ground_reject=ground_reject, pan_reject=pan_reject, reject_reasons=list(self.reject_counts),
            reject_counts=[int(n) for n in self.reject_counts.values()]))

    def _process_frame_fused(self, t: float, ground: np.ndarray, pan: np.ndarray | None, enc: np.ndarray | None) -> None:
        assert self.fused is not None
        t0 = time.perf_counter()
        fr = self.fused.on_frame(t, ground, pan, enc)
        if fr is None:
            return
        r, rejected = fr.vo, fr.update.rejected
        self._count_frame(r, self.fused.reject_counts(r), bool(r.ground_reject or r.pan_reject) or "vo" in rejected)
        now = self.node.now()
        self._publish_fused_slip(now, fr.update, 0.0 if r.camera_forward_m is None else r.camera_forward_m / fr.dt)
        self._publish_diagnostics(now, t0, r, r.ground_reject or ("gate" if "vo" in rejected else ""),
                                  r.pan_reject or ("gate" if "compass" in rejected else ""))

    def _on_radar(self, msg: TwistWithCovarianceStamped) -> None:
        if self.fused is not None:
            var = float(msg.twist.covariance[0])
            if var > 0:
                self.fused.filter.add_radar(sec_from_time(msg.header.stamp), float(msg.twist.twist.linear.x), var)
            if self.slip_source != "radar":
                return
        if self.tracker is not None:
            var = float(msg.twist.covariance[0])
            if var > 0:
                self.tracker.add_radar(float(msg.twist.twist.linear.x), var)
            return
        t = self.node.now()
        self.radar_slip.update_radar(msg.twist.twist.linear.x, 0.0 if self._radar_t is None else t - self._radar_t)
        self._radar_t = t
        est = self.radar_slip.estimate()
        ir, il = est.slip
        self.pub_slip.publish(SlipEstimate(
            header=header(t, "base_link"), slip_right=float(ir), slip_left=float(il),
            slip_mean=float(0.5 * (ir + il)), v_vision=0.0, valid=bool(est.valid)))

    def _on_slip_sensor(self, msg: SlipEstimate) -> None:
        t = self.node.now()
        dt = 0.0 if self._slip_t is None else t - self._slip_t
        self._slip_t = t
        s = self.slip_filter.update(np.array([msg.slip_right, msg.slip_left]), dt)
        self._oracle_slip = (float(s[0]), float(s[1]))
        self.pub_slip.publish(SlipEstimate(
            header=header(t, "base_link"), slip_right=float(s[0]), slip_left=float(s[1]),
            slip_mean=float(0.5 * (s[0] + s[1])), v_vision=0.0, valid=bool(msg.valid)))


def _image_array(msg: Image) -> np.ndarray | None:
    """mono8 image as an (H, W) array, or None if the message is malformed."""
    if msg.encoding != "mono8" or msg.step != msg.width or len(msg.data) != msg.height * msg.width:
        return None
    return np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width)


@dataclass(frozen=True)
class LocaliserInputs:
    """The localiser's run-level inputs (beside its own section), filled in by the run plan."""

    robot: RobotParams = field(default_factory=RobotParams)


def make_node(node: NodeHandle) -> LocaliserNode:
    """Factory: the node's own section and its :class:`LocaliserInputs`."""
    params, x = node_inputs(node, LocaliserNodeParams, LocaliserInputs)
    return LocaliserNode(node, params, x.robot)
