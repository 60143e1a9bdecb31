"""The vision localiser's algorithm: visual odometry fixes at the frame rate, the
extended model (2.5) in between, and slip from vision against the encoders (2.1).

Plain core code: the localiser node only converts messages and calls it.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.estimation.slip_filter import SlipFilterEstimate, SlipTracker
from fitorobot_nav.core.models import RobotParams, unicycle_step
from fitorobot_nav.core.vision.odometry import VisualOdometry, VOParams, VOResult
from fitorobot_nav.core.vision.slip import SlipEstimator, SlipParams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FrameEstimate:
    """What one frame pair gives: the VO step and the slip estimate after it."""

    vo: VOResult
    slip: tuple[float, float]  # (i_r, i_l) in use after this frame
    slip_updated: bool  # this frame changed the slip estimate
    v_vision: float  # forward speed seen by the ground camera over the frame [m/s]
    filtered: SlipFilterEstimate | None = None  # the signed slip filter's estimate (None: the book's (2.1))


class VisionLocalizer:
    """VO / VO+VC pose and slip from camera frames plus encoder sprocket angles."""

    def __init__(self, vo: VOParams, slip: SlipParams, robot: RobotParams,
                 initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 tracker: SlipTracker | None = None) -> None:
        """``tracker``: the signed per-track slip filter, updated at each frame with the VO
        speed and the camera's yaw rate (and the gyro and radar it was given since the last
        frame); None: the book's (2.1) estimator (:class:`SlipEstimator`)."""
        self.robot = robot
        self.tracker = tracker
        self.vo = VisualOdometry(vo)
        self.vo.reset(np.asarray(initial_pose, dtype=float))
        self.slip_estimator = SlipEstimator(dataclasses.replace(slip, rho=robot.rho, b=robot.b))
        self.slip: tuple[float, float] = (slip.initial_slip, slip.initial_slip)
        self._fix = np.asarray(initial_pose, dtype=float)  # pose at the last frame
        self.covariance: FloatArray = np.zeros((3, 3))
        self._enc: FloatArray | None = None  # latest sprocket angles [rad]
        self._enc_at_fix: FloatArray | None = None
        self._t_fix: float | None = None
        # per-frame slips of the last accepted frames: the encoder prediction and its gate
        self._recent_slip: deque[float] = deque(maxlen=vo.prediction_slip_history)
        self._recent_turn: deque[float] = deque(maxlen=vo.prediction_turn_history)

    def on_encoders(self, angles: FloatArray) -> FloatArray:
        """New sprocket angles: the pose now, the last fix propagated with (2.5), the
        encoder distance since the fix and the estimated slip (2.4)."""
        self._enc = np.asarray(angles, dtype=float)
        if self._enc_at_fix is None:
            self._enc_at_fix = self._enc.copy()
        d = self.robot.rho * (self._enc - self._enc_at_fix) * (1.0 - np.asarray(self.slip))
        return unicycle_step(self._fix, 0.5 * (d[0] + d[1]), (d[0] - d[1]) / self.robot.b, 1.0)

    def on_frame(self, t: float, ground: NDArray[np.uint8], pan: NDArray[np.uint8] | None,
                 encoders: FloatArray | None = None) -> FrameEstimate | None:
        """A frame pair taken at time t; None for the first frame (nothing to match yet).

        ``encoders``: the sprocket angles to pair with the frame (default: the last ones
        given to :meth:`on_encoders`); a node whose messages may arrive out of order
        (multi-process) passes the reading taken just before the frame."""
        enc = self._enc if encoders is None else np.asarray(encoders, dtype=float)
        if self._t_fix is None or enc is None or self._enc_at_fix is None or t <= self._t_fix:
            self.vo.update(ground, pan, 1.0)  # keeps the images as the reference
            self._t_fix = t
            self._enc_at_fix = None if enc is None else enc.copy()
            return None
        dt = t - self._t_fix
        dphi = enc - self._enc_at_fix
        b, rho = self.robot.b, self.robot.rho
        # the encoders predict the motion; the recent slip scales its length (2.4)
        i_pred, sig_i = self._prediction_slip()
        theory = rho * 0.5 * float(dphi[0] + dphi[1])
        pred_fwd = theory * (1.0 - i_pred)
        enc_dth = rho * float(dphi[0] - dphi[1]) / b  # (2.5) without slip
        turn, sig_turn = self._prediction_turn()
        pred_dth = turn * enc_dth
        travel = rho * 0.5 * float(abs(dphi[0]) + abs(dphi[1]))
        # the gate's stds: the track travel times the slip's uncertainty; a turn from the track
        # difference, both tracks' slip uncertain by as much, and the skid-steer's turn (the
        # ratio of the turn seen to the tracks' one) uncertain by its own spread
        sf, st = travel * sig_i, math.hypot(2.0 * travel * sig_i / b, sig_turn * abs(pred_dth))
        r = self.vo.update(ground, pan, dt, predicted_forward_m=pred_fwd, predicted_dtheta=pred_dth,
                           predicted_sigma_forward_m=sf, predicted_sigma_dtheta=st)
        updated = False
        filtered = None
        speed_ok = not r.lost and r.ground_reject in ("", "lateral")  # the ground camera measured the speed
        if self.tracker is not None:
            if speed_ok and theory > 1e-6:
                self._recent_slip.append(1.0 - r.forward_m / theory)
            cam = self.tracker.camera_measurements(r.forward_m / dt if speed_ok else None,
                                                   r.dtheta / dt if self._turn_measured(r) else None)
            filtered = self.tracker.close(dt, rho * float(dphi[0]) / dt, rho * float(dphi[1]) / dt, cam)
            self.slip, updated = (filtered.i_r, filtered.i_l), not filtered.held
        elif not r.lost and r.ground_reject in ("", "outlier", "lateral"):
            book = self.slip_estimator.params.track_slip == "mean"
            s = self.slip_estimator.update(r.forward_m / dt, float(dphi[0]) / dt, float(dphi[1]) / dt, dt,
                                           omega_vision=None if book else r.dtheta / dt)
            if s.valid and speed_ok and theory > 1e-6:
                self._recent_slip.append(1.0 - r.forward_m / theory)
            if s.valid:
                self.slip, updated = ((s.i_mean, s.i_mean) if book else (s.i_r, s.i_l)), True
        if abs(enc_dth) >= self.vo.params.prediction_turn_min_rad and self._turn_measured(r):
            self._recent_turn.append(r.dtheta / enc_dth)
        self._fix, self.covariance = r.pose, r.covariance
        self._t_fix, self._enc_at_fix = t, enc.copy()
        return FrameEstimate(vo=r, slip=self.slip, slip_updated=updated, v_vision=r.forward_m / dt, filtered=filtered)

    def _turn_measured(self, r: VOResult) -> bool:
        """The frame's turn came from a camera (the compass with vo-vc, the ground camera's
        (3.10) with vo), not from the prediction it is compared with."""
        if self.vo.params.method == "vo-vc":
            return not (r.pan_lost or r.pan_outlier) and r.pan_reject == ""
        return not (r.ground_lost or r.ground_outlier) and r.ground_reject == ""

    def _prediction_turn(self) -> tuple[float, float]:
        """Ratio of the turn the camera(s) saw to the encoders' (2.5) turn, for the prediction of
        the next frame, and its std: the median of the last turning frames, else 1 with the
        prior's std (a skid-steered robot turns less than its tracks say, by a ratio that
        depends on the soil and the turn: measured, not assumed)."""
        p = self.vo.params
        if not p.prediction_turn_learn:
            return 1.0, 0.0  # the encoders' (2.5) turn as it is (the book)
        if len(self._recent_turn) < 3:
            return 1.0, p.prediction_turn_prior
        med, spread = _median_and_its_std(self._recent_turn)
        return med, max(p.prediction_turn_min, spread)

    def _prediction_slip(self) -> tuple[float, float]:
        """Slip for the encoder prediction of the next frame and its std: the median of the
        slips seen on the last accepted frames (no filter lag), else the filtered estimate;
        the std from their spread, growing with the slip (it varies in proportion)."""
        p = self.vo.params
        i_est = 0.5 * (self.slip[0] + self.slip[1])
        if len(self._recent_slip) < 3:
            return i_est, p.prediction_slip_prior
        med, spread = _median_and_its_std(self._recent_slip)
        return med, max(p.prediction_slip_min, math.hypot(spread, p.prediction_slip_fraction * abs(med)))


def _median_and_its_std(values: Iterable[float]) -> tuple[float, float]:
    """The median of recent per-frame values and its std (the MAD's normal-equivalent std over
    sqrt(n)): robust to the odd bad frame, no filter lag."""
    a = np.asarray(list(values), dtype=float)
    med = float(np.median(a))
    return med, 1.4826 * float(np.median(np.abs(a - med))) / math.sqrt(a.size)
