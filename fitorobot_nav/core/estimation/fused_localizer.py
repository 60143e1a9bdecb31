"""The fused localiser (``localiser.method: fused``): the visual odometry's per-frame
measurements, the encoders, the gyro and the radar into :class:`~fitorobot_nav.core.estimation.fused.FusedFilter`.

Plain core code: the localiser node converts messages and calls it. The VO keeps its own
matching and integrity checks on the match itself (score, second peak, peak curvature): a match
they reject is not measured; a match they keep enters the filter with a covariance from its
quality (peak curvature, second-peak ratio) and is gated by the filter's Mahalanobis distance,
with the filter's own prediction of the frame's motion centring the search window. The checks
against a prediction (the VO's encoder gate and threshold filter) are the filter's gate's: the
ground matcher runs without them here (``localiser.vo.ground.encoder_gate`` and
``outlier_filter`` apply to the vo / vo-vc localisers).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.estimation.fused import CameraMeasurement, FusedFilter, FusedParams, FusedUpdate
from fitorobot_nav.core.estimation.slip_filter import SlipFilterParams, SlipModel
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.vision.odometry import VisualOdometry, VOParams, VOResult

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FusedFrame:
    vo: VOResult
    update: FusedUpdate
    camera: CameraMeasurement
    dt: float  # time since the previous frame [s]


def match_sigmas_px(p: FusedParams, r: VOResult, forward_px: float) -> tuple[float, float]:
    """The stds (forward, lateral) of the ground measurement [px] from the match quality: a flat
    peak locates worse (std ~ 1 / sqrt(curvature)), a strong second peak may be the true one;
    the forward one also carries the per-frame scale noise (the camera's height over the bumps)."""
    s = p.vo_sigma_px
    if p.vo_sigma_curvature_ref > 0:
        s *= math.sqrt(p.vo_sigma_curvature_ref / max(r.ground_curvature, 1e-3 * p.vo_sigma_curvature_ref))
    s *= 1.0 + p.vo_sigma_second_ratio * max(0.0, r.ground_second_ratio - 0.6)
    s = min(s, p.vo_sigma_max_px)
    return math.hypot(s, p.vo_scale_noise * forward_px), s


class FusedLocalizer:
    """Encoders, camera frames, gyro and radar samples in; pose, twist and slips (with covariance) out."""

    def __init__(self, params: FusedParams, vo: VOParams, slip: SlipFilterParams, robot: RobotParams,
                 initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0), model: SlipModel | None = None,
                 encoder_angle_noise_rad: float = 0.0) -> None:
        self.params, self.robot = params, robot
        self.filter = FusedFilter(params, slip, robot.b, robot.rho, vo.ground_camera.offset_m, initial_pose, model)
        self.camera = "vo" in params.sources
        method = "vo-vc" if "vc" in params.sources else "vo"
        # the filter's gate replaces the VO's encoder gate (the same prediction, the filter's, with a
        # cruder spread; in series with the filter's gate, while the slips were wrong, one ground
        # match in 12 reached the filter: the bogged run, docs/planning.md). The VO's threshold
        # filter stays: it is what catches the shadow edges' false steps (S-shape with shadows
        # 3.66 % without it, 1.10 % with it; the bogged outcome 1 s later, docs/localisation.md)
        ground = dataclasses.replace(vo.ground, encoder_gate=False)
        self.vo_params = dataclasses.replace(vo, method=method, ground=ground)
        self.vo = VisualOdometry(self.vo_params) if self.camera else None
        if self.vo is not None:
            self.vo.reset(np.asarray(initial_pose, dtype=float))
        self.angle_noise = encoder_angle_noise_rad
        self._t_frame: float | None = None
        self.frames = 0

    @property
    def uses_compass(self) -> bool:
        return self.vo_params.method == "vo-vc"

    def on_encoders(self, t: float, angles: FloatArray) -> FusedUpdate | None:
        """An encoder reading: the prediction; without a camera the window closes every window_s."""
        f = self.filter
        f.on_encoders(t, angles, self.angle_noise)
        if not self.camera and f.t_clone is not None and t - f.t_clone >= self.params.window_s - 1e-9:
            return f.close_window(t)
        return None

    def on_frame(self, t: float, ground: NDArray[np.uint8], pan: NDArray[np.uint8] | None,
                 angles: FloatArray | None) -> FusedFrame | None:
        """A frame pair taken at t with the encoder angles at t (None: no reading yet)."""
        assert self.vo is not None, "on_frame without the vo source"
        f = self.filter
        if angles is not None:
            f.on_encoders(t, angles, self.angle_noise)
        if self._t_frame is None or t <= self._t_frame or angles is None:
            r0 = self.vo.update(ground, pan, 1.0)  # the first frame: the reference images
            self._t_frame = t
            cam = CameraMeasurement(compass_key_renewed=r0.compass_key_renewed,
                                    compass_key_sigma_rad=self.params.compass_key_sigma_px / self.vo_params.pan_camera.fx)
            f.close_window(t, cam)
            return None
        dt = t - self._t_frame
        self._t_frame = t
        fwd, dth, sf, st = f.predicted_relative()
        r = self.vo.update(ground, pan, dt, predicted_forward_m=fwd, predicted_dtheta=dth,
                           predicted_sigma_forward_m=sf, predicted_sigma_dtheta=st)
        g, pg = self.vo_params.ground_camera, self.vo_params.pan_camera
        sf, sl = match_sigmas_px(self.params, r, abs(r.camera_forward_m or 0.0) / g.metres_per_px_u)
        cam = CameraMeasurement(
            forward_m=r.camera_forward_m, lateral_m=r.camera_lateral_m,
            sigma_forward_m=sf * g.metres_per_px_u, sigma_lateral_m=sl * g.metres_per_px_v,
            compass_dtheta=r.compass_dtheta if self.uses_compass else None, compass_keyed=r.compass_keyed,
            compass_sigma_rad=self.params.compass_sigma_px / pg.fx, compass_key_renewed=r.compass_key_renewed,
            compass_key_sigma_rad=self.params.compass_key_sigma_px / pg.fx)
        self.frames += 1
        return FusedFrame(vo=r, update=f.close_window(t, cam), camera=cam, dt=dt)

    def reject_counts(self, vo: VOResult | None) -> dict[str, int]:
        """Every rejection by reason: the VO's integrity checks (``vo:<reason>``) and the filter's
        gates (``gate_<measurement>``, ``radar_below_min_speed``)."""
        out = {f"vo:{k}": int(n) for k, n in (vo.reject_counts.items() if vo is not None else ()) if n}
        out.update(self.filter.counts)
        return out
