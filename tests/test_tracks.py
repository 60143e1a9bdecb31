"""PI track loops: anti-windup against plain PI under saturation."""

import math

import numpy as np
import pytest

from fitorobot_nav.core.tracks import PIController, PIParams


def _simulate(scheme: str):
    """First-order track (the plant's actuator) asked for more than it can give for 3 s,
    then for a reachable speed: windup shows as overshoot and slow recovery."""
    pi = PIController(PIParams(anti_windup=scheme))
    tau, v_max, dt = 0.25, 2.0, 0.02
    v, trace = 0.0, []
    for k in range(400):
        t = k * dt
        sp = 3.0 if t < 3.0 else 1.0
        u, _ = pi.step(sp, v, dt)
        v = v_max * u + (v - v_max * u) * math.exp(-dt / tau)
        trace.append((t, v))
    return np.asarray(trace)


@pytest.mark.parametrize("scheme", ["back-calculation", "conditional"])
def test_anti_windup_recovers_faster_than_plain_pi(scheme):
    plain, aw = _simulate("none"), _simulate(scheme)
    after = plain[:, 0] >= 3.0
    # plain PI's integrator wound up: it stays saturated long after the set-point drops
    settle = lambda tr: tr[after][np.argmax(np.abs(tr[after, 1] - 1.0) < 0.05), 0] - 3.0  # noqa: E731
    assert settle(aw) < 0.5 * settle(plain)
    assert np.max(np.abs(aw[after][50:, 1] - 1.0)) < 0.02  # settled 1 s after the drop


def test_pi_tracks_a_reachable_setpoint_without_error():
    tr = _simulate("back-calculation")
    pi = PIController(PIParams())
    v = 0.0
    for _ in range(300):
        u, sat = pi.step(0.8, v, 0.02)
        v = 2.0 * u + (v - 2.0 * u) * math.exp(-0.02 / 0.25)
    assert v == pytest.approx(0.8, abs=1e-3) and not sat
    assert tr.shape == (400, 2)
