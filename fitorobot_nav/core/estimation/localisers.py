"""The localisers and slip sources of the registry (:mod:`fitorobot_nav.core.estimation.registry`),
each behind :class:`~fitorobot_nav.core.estimation.interfaces.Localiser` or
:class:`~fitorobot_nav.core.estimation.interfaces.SlipSource`:

- ``fused``: :class:`~fitorobot_nav.core.estimation.fused_localizer.FusedLocalizer`, one EKF;
- ``vo`` / ``vo-vc``: the book's visual odometry (3.7)-(3.14), the pose propagated between frames
  with (2.5) (:class:`~fitorobot_nav.core.estimation.vision_localizer.VisionLocalizer`), with the
  signed slip filter fed by the frames (slip source ``vision``, estimator ``filter``) or the
  book's (2.1) estimator;
- ``wheel-odometry``: dead reckoning, the classic model (2.3) or the EKM (2.5) with a slip;
- ``ground-truth``: the oracle's pose, relayed (asked for explicitly, labelled);
- slip sources: ``vision`` (the localiser's own), ``radar`` (the filter on radar + gyro, or the
  book's (2.1) low-pass estimator), ``oracle`` (the plant's noisy true slip, low-pass 0.78 s).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.estimation.filters import LowPass, WheelOdometry
from fitorobot_nav.core.estimation.fused_localizer import FusedLocalizer
from fitorobot_nav.core.estimation.interfaces import FrameReport, PoseEstimate, SlipReading
from fitorobot_nav.core.estimation.registry import EstimationContext
from fitorobot_nav.core.estimation.slip import RadarSlipEstimator
from fitorobot_nav.core.estimation.slip_filter import SlipFilterEstimate, SlipTracker
from fitorobot_nav.core.estimation.vision_localizer import VisionLocalizer

FloatArray = NDArray[np.float64]


def filtered_reading(est: SlipFilterEstimate, v_vision: float = 0.0, lost: bool = False) -> SlipReading:
    """/slip from the signed slip filter's estimate (invalid on a lost frame too)."""
    return SlipReading(est.i_r, est.i_l, est.valid and not lost, float(v_vision), (est.var_r, est.var_l, est.cov_rl), est.held)


class LocaliserBase:
    """Defaults of :class:`~fitorobot_nav.core.estimation.interfaces.Localiser`: no camera, and
    every handler a no-op; a localiser overrides what it declares in ``inputs``."""

    inputs: frozenset[str] = frozenset({"encoders"})
    camera = False
    compass = False
    flush_frames_first = False

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> tuple[PoseEstimate | None, SlipReading | None]:
        return None, None

    def on_imu(self, t: float, rate: float, variance: float) -> None:
        return None

    def on_radar(self, t: float, speed: float, variance: float) -> None:
        return None

    def on_ground_truth(self, pose: FloatArray, v: float, w: float) -> PoseEstimate | None:
        return None

    def on_frame(self, t: float, ground: NDArray[np.uint8], pan: NDArray[np.uint8] | None,
                 angles: FloatArray | None) -> FrameReport | None:
        return None


class FusedLocaliser(LocaliserBase):
    """``fused``: its slip is the filter's slip states (the ``vision`` slip source)."""

    flush_frames_first = True  # the filter is predicted to a frame's time before the reading after it

    def __init__(self, ctx: EstimationContext) -> None:
        p = ctx.params
        self.core = FusedLocalizer(p.fused, p.vo, p.slip_filter, ctx.robot, p.initial_pose, p.slip_model,
                                   p.encoder_angle_noise_rad)
        src = p.fused.sources
        self.inputs = frozenset({"encoders"} | ({"imu"} if "gyro" in src else set()) | ({"radar"} if "radar" in src else set()))
        self.camera, self.compass = self.core.camera, self.core.uses_compass

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> tuple[PoseEstimate | None, SlipReading | None]:
        up = self.core.on_encoders(t, angles)
        f = self.core.filter
        v, vy, w, tc = f.twist()
        return (PoseEstimate(f.pose, v, w, pose_cov=f.pose_covariance, twist_cov=tc, v_y=vy),
                None if up is None else filtered_reading(up.slip))

    def on_imu(self, t: float, rate: float, variance: float) -> None:
        self.core.filter.add_gyro(t, rate, variance)

    def on_radar(self, t: float, speed: float, variance: float) -> None:
        if variance > 0:
            self.core.filter.add_radar(t, speed, variance)

    def on_frame(self, t: float, ground: NDArray[np.uint8], pan: NDArray[np.uint8] | None,
                 angles: FloatArray | None) -> FrameReport | None:
        fr = self.core.on_frame(t, ground, pan, angles)
        if fr is None:
            return None
        r, rejected = fr.vo, fr.update.rejected
        return FrameReport(
            r, self.core.reject_counts(r), bool(r.ground_reject or r.pan_reject) or "vo" in rejected,
            (r.ground_reject or ("gate" if "vo" in rejected else ""), r.pan_reject or ("gate" if "compass" in rejected else "")),
            filtered_reading(fr.update.slip, 0.0 if r.camera_forward_m is None else r.camera_forward_m / fr.dt))


class BookVisionLocaliser(LocaliserBase):
    """``vo`` / ``vo-vc``: with the vision slip source and the filter estimator, the signed slip
    filter is updated at each frame (with the gyro and radar samples since the last one)."""

    camera = True

    def __init__(self, ctx: EstimationContext) -> None:
        p, sp, robot = ctx.params, ctx.params.slip_sources, ctx.robot
        self.tracker: SlipTracker | None = None
        if ctx.slip_source == "vision" and sp.estimator == "filter":
            self.tracker = SlipTracker(p.slip_filter, sp, robot.b, robot.rho, timed=False, model=p.slip_model)
        t = self.tracker is not None
        self.inputs = frozenset({"encoders"} | ({"imu"} if t and sp.use_gyro else set())
                                | ({"radar"} if t and sp.use_radar else set()))
        self.compass = p.method == "vo-vc"
        self.b = robot.b
        self.core = VisionLocalizer(dataclasses.replace(p.vo, method=p.method), p.slip, robot, p.initial_pose,
                                    tracker=self.tracker)

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> tuple[PoseEstimate | None, SlipReading | None]:
        pose = self.core.on_encoders(angles)
        cov = np.diag(self.core.covariance)
        return PoseEstimate(pose, 0.5 * (v_r + v_l), (v_r - v_l) / self.b,
                            pose_var=(float(cov[0]), float(cov[1]), float(cov[2]))), None

    def on_imu(self, t: float, rate: float, variance: float) -> None:
        assert self.tracker is not None
        self.tracker.add_gyro(rate, variance)

    def on_radar(self, t: float, speed: float, variance: float) -> None:
        if self.tracker is not None and variance > 0:
            self.tracker.add_radar(speed, variance)

    def on_frame(self, t: float, ground: NDArray[np.uint8], pan: NDArray[np.uint8] | None,
                 angles: FloatArray | None) -> FrameReport | None:
        est = self.core.on_frame(t, ground, pan, angles)
        if est is None:
            return None
        r = est.vo
        if est.filtered is not None:
            slip = filtered_reading(est.filtered, est.v_vision, r.lost)
        else:
            ir, il = est.slip
            slip = SlipReading(float(ir), float(il), not r.lost, float(est.v_vision))
        return FrameReport(r, dict(r.reject_counts), bool(r.ground_reject or r.pan_reject), (r.ground_reject, r.pan_reject), slip)


class WheelOdometryLocaliser(LocaliserBase):
    """``wheel-odometry``: (2.3), or (2.5) with the slip source's slip (``online``) or the slip
    model's (``model``) (``wheel_odometry_slip``)."""

    def __init__(self, ctx: EstimationContext) -> None:
        self.robot, self.mode, self.model, self.slip = ctx.robot, ctx.params.wheel_odometry_slip, ctx.params.slip_model, ctx.slip
        self.wheel = WheelOdometry(ctx.robot.b, np.asarray(ctx.params.initial_pose, dtype=float))
        self._t: float | None = None

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> tuple[PoseEstimate | None, SlipReading | None]:
        if self._t is not None:
            self.wheel.update(v_r, v_l, t - self._t, self._slip(v_r, v_l))
        self._t = t
        return PoseEstimate(self.wheel.pose, 0.5 * (v_r + v_l), (v_r - v_l) / self.robot.b), None

    def _slip(self, v_r: float, v_l: float) -> tuple[float, float]:
        if self.mode == "classic":
            return 0.0, 0.0
        now = self.slip.current() if self.mode == "online" and self.slip is not None else None
        return now if now is not None else self.model.slips(v_r, v_l, self.robot.b)


class GroundTruthLocaliser(LocaliserBase):
    """``ground-truth``: the oracle's /ground_truth/odom relayed with a small covariance."""

    inputs = frozenset({"ground_truth"})

    def __init__(self, ctx: EstimationContext) -> None:
        pass

    def on_ground_truth(self, pose: FloatArray, v: float, w: float) -> PoseEstimate | None:
        return PoseEstimate(pose, v, w, pose_var=(1e-6, 1e-6, 1e-8))


class SlipSourceBase:
    """Defaults of :class:`~fitorobot_nav.core.estimation.interfaces.SlipSource`."""

    inputs: frozenset[str] = frozenset()
    from_localiser = False

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> SlipReading | None:
        return None

    def on_imu(self, t: float, rate: float, variance: float) -> None:
        return None

    def on_radar(self, t: float, speed: float, variance: float) -> SlipReading | None:
        return None

    def on_slip_sensor(self, t: float, i_r: float, i_l: float, valid: bool) -> SlipReading | None:
        return None

    def current(self) -> tuple[float, float] | None:
        return None


class LocaliserSlip(SlipSourceBase):
    """``vision``: the localiser's own slip readings are published."""

    from_localiser = True

    def __init__(self, ctx: EstimationContext) -> None:
        pass


class RadarFilterSlip(SlipSourceBase):
    """``radar`` with the filter estimator: the signed slip filter on the radar and the gyro,
    updated every ``slip_sources.window_s`` of encoder time."""

    def __init__(self, ctx: EstimationContext) -> None:
        p, sp = ctx.params, ctx.params.slip_sources
        self.tracker = SlipTracker(p.slip_filter, sp, ctx.robot.b, ctx.robot.rho, timed=True, model=p.slip_model)
        self.inputs = frozenset({"encoders"} | ({"imu"} if sp.use_gyro else set()) | ({"radar"} if sp.use_radar else set()))

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> SlipReading | None:
        est = self.tracker.on_encoders(t, np.asarray(angles, dtype=float))
        return None if est is None else filtered_reading(est)

    def on_imu(self, t: float, rate: float, variance: float) -> None:
        self.tracker.add_gyro(rate, variance)

    def on_radar(self, t: float, speed: float, variance: float) -> SlipReading | None:
        if variance > 0:
            self.tracker.add_radar(speed, variance)
        return None

    def current(self) -> tuple[float, float] | None:
        last = self.tracker.last
        return (last.i_r, last.i_l) if self.tracker.updates and last.valid else None


class RadarBookSlip(SlipSourceBase):
    """``radar`` as the book: (2.1) on the low-pass filtered radar and encoder speeds
    (:class:`RadarSlipEstimator`), published with each radar message."""

    inputs = frozenset({"encoders", "radar"})

    def __init__(self, ctx: EstimationContext) -> None:
        self.est = RadarSlipEstimator(ctx.params.radar_slip)
        self._enc_t: float | None = None
        self._radar_t: float | None = None

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> SlipReading | None:
        self.est.update_encoders(v_r, v_l, 0.0 if self._enc_t is None else t - self._enc_t)
        self._enc_t = t
        return None

    def on_radar(self, t: float, speed: float, variance: float) -> SlipReading | None:
        self.est.update_radar(speed, 0.0 if self._radar_t is None else t - self._radar_t)
        self._radar_t = t
        e = self.est.estimate()
        ir, il = e.slip
        return SlipReading(float(ir), float(il), bool(e.valid))


def radar_slip_source(ctx: EstimationContext) -> RadarFilterSlip | RadarBookSlip:
    """The signed filter unless the book's estimator is asked for. Beside the fused localiser the
    radar source is the book's (2.1): the fused filter holds the slip states itself."""
    if ctx.params.slip_sources.estimator == "filter" and ctx.params.method != "fused":
        return RadarFilterSlip(ctx)
    return RadarBookSlip(ctx)


class OracleSlip(SlipSourceBase):
    """``oracle``: the plant's /slip_sensor (true slip plus noise), low-pass ``slip_tau_s``."""

    inputs = frozenset({"slip_sensor"})

    def __init__(self, ctx: EstimationContext) -> None:
        self.lp = LowPass(ctx.params.slip_tau_s)
        self._t: float | None = None
        self._now: tuple[float, float] | None = None

    def on_slip_sensor(self, t: float, i_r: float, i_l: float, valid: bool) -> SlipReading | None:
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        s = self.lp.update(np.array([i_r, i_l]), dt)
        self._now = (float(s[0]), float(s[1]))
        return SlipReading(float(s[0]), float(s[1]), bool(valid))

    def current(self) -> tuple[float, float] | None:
        return self._now
