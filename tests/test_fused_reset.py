"""The fused filter's gate recovery (WindowKalman.reset): a reset of the slips after the window's
prediction must give the covariance of the same window predicted with the slips reset at its
start (the reference: a copy of the filter reset before the window's encoder steps, predicted
identically). Exact for the linearised model; the in-window slip process noise is switched off
so that both paths hold the same noise."""

from __future__ import annotations

import copy
import math

import numpy as np

from fitorobot_nav.core.estimation.fused import IL, IR, POSE, XC, FusedFilter, FusedParams, X
from fitorobot_nav.core.estimation.kalman import GatedKalman
from fitorobot_nav.core.estimation.slip_filter import SlipFilterParams

B, RHO, L = 0.5, 0.15, 0.6


def _window(f: FusedFilter, angles: np.ndarray, t0: float, steps: int) -> tuple[np.ndarray, float]:
    """Encoder steps of a turning window (the right track faster), 50 Hz."""
    t = t0
    for _ in range(steps):
        t += 0.02
        angles = angles + np.array([0.55, 0.35]) * 0.02 / RHO
        f.on_encoders(t, angles)
    return angles, t


def test_reset_after_the_window_equals_a_reset_at_its_start() -> None:
    slip = SlipFilterParams(slip_walk=0.0, slip_difference_walk=0.0, turn_change_std=0.0)
    f = FusedFilter(FusedParams(sources=("vo", "gyro")), slip, B, RHO, L)
    angles, t = _window(f, np.zeros(2), 0.0, 1)
    angles, t = _window(f, angles, t, 30)
    f.close_window(t)  # the clones at the window's start, the slips correlated with the pose
    f.kf.P[IR, X] = f.kf.P[X, IR] = 0.3 * math.sqrt(f.kf.P[IR, IR] * f.kf.P[X, X])  # (a history's correlation)
    f.kf.clone((XC,), (X,))
    start = copy.deepcopy(f)
    GatedKalman.reset(start.kf)  # reference: the slips forgotten before the window's steps
    after = copy.deepcopy(f)
    _window(start, angles, t, 10)
    _window(after, angles, t, 10)
    assert np.abs(after.kf.slip_jacobian).max() > 1e-3  # the window moved the pose through the slips
    after.kf.reset()  # the recovery: after the window's prediction
    assert after.kf.resets == 1
    np.testing.assert_allclose(after.kf.x, start.kf.x, rtol=0, atol=1e-15)
    scale = float(np.abs(start.kf.P).max())
    np.testing.assert_allclose(after.kf.P, start.kf.P, rtol=0, atol=1e-12 * scale)
    # what the plain reset (rows zeroed) loses: the new slips' covariance with the window's motion
    plain = copy.deepcopy(f)
    _window(plain, angles, t, 10)
    GatedKalman.reset(plain.kf)
    p, s = list(POSE), [IR, IL]
    assert np.abs(plain.kf.P[np.ix_(p, s)]).max() == 0.0
    assert np.abs(start.kf.P[np.ix_(p, s)]).max() > 1e-4
