"""Oracle tests of the signed per-track slip filter (core/estimation/slip_filter.py) and the gyro model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fitorobot_nav.core.estimation.slip_filter import (
    SlipFilter,
    SlipFilterEstimate,
    SlipFilterParams,
    SlipMeasurement,
    SlipModel,
    SlipModelFit,
    SlipSourcesParams,
    SlipTracker,
)
from fitorobot_nav.core.sim.imu import Gyro, GyroParams

B = 0.5


def _truth(vr: float, vl: float, ir: float, il: float) -> tuple[float, float]:
    """(v, w) of (2.4)-(2.6) for signed slips."""
    return 0.5 * (vr * (1 - ir) + vl * (1 - il)), (vr * (1 - ir) - vl * (1 - il)) / B


def test_filter_equals_an_independent_kalman_filter_on_a_linear_gaussian_case() -> None:
    """Radar speed + gyro rate are linear in [i_r, i_l, eps, beta]: the filter must be the exact
    Kalman filter. filterpy's KalmanFilter (an independent implementation) on the same model."""
    from filterpy.kalman import KalmanFilter

    p = SlipFilterParams(turn_change_std=0.0, gate_chi2=1e6)
    f = SlipFilter(p, B)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = f.x.copy()
    kf.P = f.P.copy()
    kf.F = np.eye(4)
    rng = np.random.default_rng(1)
    for k in range(200):
        vr, vl = 0.6 + 0.2 * math.sin(k / 9), 0.5 - 0.2 * math.sin(k / 13)
        v, w = _truth(vr, vl, 0.05, -0.04)
        zv, zw = v + 0.01 * rng.standard_normal(), w + 0.002 + 0.001 * rng.standard_normal()
        dt = 0.2
        f.update(dt, vr, vl, [SlipMeasurement("radar_speed", zv, 1e-4), SlipMeasurement("gyro_rate", zw, 1e-6),
                              SlipMeasurement("yaw_rate", w, 1e-4)])
        kf.Q = f._q * dt
        h = np.array([[-vr / 2, -vl / 2, 0, 0], [-vr / B, vl / B, 0, 1], [-vr / B, vl / B, 0, 0]])
        c = np.array([0.5 * (vr + vl), (vr - vl) / B, (vr - vl) / B])  # the affine part of the model
        kf.predict()
        kf.update(np.array([zv, zw, w]) - c, R=np.diag([1e-4, 1e-6, 1e-4]), H=h)
    np.testing.assert_allclose(f.x, kf.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(f.P, kf.P, rtol=0, atol=1e-9)


def test_constant_signed_slips_are_recovered_from_vo_and_the_compass() -> None:
    f = SlipFilter(SlipFilterParams(), B)
    rng = np.random.default_rng(2)
    sp = SlipSourcesParams()
    tr = SlipTracker(SlipFilterParams(), sp, B, 0.15, timed=False)
    for _ in range(300):
        vr, vl = 0.62, 0.47
        v, w = _truth(vr, vl, 0.046, -0.042)
        est = tr.close(0.2, vr, vl, tr.camera_measurements(v * (1 + 0.003 * rng.standard_normal()),
                                                           w + 0.004 * rng.standard_normal()))
    # measured error 0.30 pp on i_r (seed 2): the common walk lets the 0.3 % VO noise through
    assert est.i_r == pytest.approx(0.046, abs=0.008)
    assert est.i_l == pytest.approx(-0.042, abs=0.008)
    assert est.valid and not est.held
    assert f.estimate().held  # nothing used yet


def test_a_step_in_the_slips_is_followed_within_the_stated_time_constant() -> None:
    """Noise-free measurements: the mean error decays as (I - K H)^k; after the filter's own
    steady-state time constant (from the Riccati equation) at most 1/e of the step is left
    (plus one update), and after three time constants at most 5 %."""
    p = SlipFilterParams(turn_change_std=0.0)
    f = SlipFilter(p, B)
    sp = SlipSourcesParams()
    dt, vr, vl = 0.2, 0.6, 0.5
    kinds, var = ("yaw_rate", "radar_speed"), (sp.camera_yaw_rate_std_rps ** 2, 0.015 ** 2)
    for _ in range(400):  # converge on (0.02, 0.02) to the steady state
        v, w = _truth(vr, vl, 0.02, 0.02)
        f.update(dt, vr, vl, [SlipMeasurement("yaw_rate", w, var[0]), SlipMeasurement("radar_speed", v, var[1])])
    tau = f.steady_time_constant(dt, vr, vl, kinds, var)
    assert 0.2 < tau < 60.0
    v, w = _truth(vr, vl, 0.08, -0.03)
    errs = []
    for _ in range(int(3 * tau / dt) + 2):
        est = f.update(dt, vr, vl, [SlipMeasurement("yaw_rate", w, var[0]), SlipMeasurement("radar_speed", v, var[1])])
        errs.append(max(abs(est.i_r - 0.08) / 0.06, abs(est.i_l + 0.03) / 0.05))
    n_tau = int(round(tau / dt))
    assert errs[n_tau] <= math.exp(-1) + 0.05
    assert errs[-1] <= 0.05


def test_gate_rejects_a_10_sigma_outlier_and_keeps_1_sigma_data() -> None:
    f = SlipFilter(SlipFilterParams(), B)
    vr, vl = 0.6, 0.5
    for _ in range(100):
        v, w = _truth(vr, vl, 0.03, 0.0)
        f.update(0.2, vr, vl, [SlipMeasurement("yaw_rate", w, 1e-6), SlipMeasurement("radar_speed", v, 1e-4)])
    v, w = _truth(vr, vl, 0.03, 0.0)
    h, _ = f.row("radar_speed", vr, vl)
    s = math.sqrt(float(h @ f.P @ h) + 1e-4)
    kept = f.update(0.0, vr, vl, [SlipMeasurement("radar_speed", v + 1.0 * s, 1e-4)])
    assert kept.rejected == () and kept.used == 1
    x0 = f.x.copy()
    out = f.update(0.0, vr, vl, [SlipMeasurement("radar_speed", v + 10.0 * s, 1e-4)])
    assert out.rejected == ("radar_speed",) and out.held
    np.testing.assert_array_equal(f.x, x0)
    assert f.rejected_counts["radar_speed"] == 1


def test_no_measurement_holds_the_value_and_grows_the_variance() -> None:
    f = SlipFilter(SlipFilterParams(), B)
    for _ in range(50):
        v, w = _truth(0.6, 0.5, 0.05, -0.02)
        f.update(0.2, 0.6, 0.5, [SlipMeasurement("yaw_rate", w, 1e-6), SlipMeasurement("radar_speed", v, 1e-4)])
    a = f.estimate()
    b = f.update(5.0, 0.6, 0.5, [])
    assert b.held and (b.i_r, b.i_l) == (a.i_r, a.i_l)
    assert b.var_r > a.var_r and b.var_l > a.var_l


def test_without_a_radar_the_camera_scale_is_not_learnt() -> None:
    """eps is unobservable from VO + the compass alone: it must stay at its prior (a consider
    state), whatever the slips do; with a radar it converges to the truth."""
    rng = np.random.default_rng(3)
    for with_radar in (False, True):
        tr = SlipTracker(SlipFilterParams(), SlipSourcesParams(), B, 0.15, timed=False)
        for k in range(600):
            vr, vl = (0.62, 0.47) if (k // 50) % 2 else (0.55, 0.55)
            ir, il = (0.05, -0.04) if (k // 50) % 2 else (0.01, 0.01)
            v, w = _truth(vr, vl, ir, il)
            if with_radar:
                tr.add_radar(v * (1 + 0.02 * rng.standard_normal()), (0.02 * v) ** 2)
            est = tr.close(0.2, vr, vl, tr.camera_measurements(1.015 * v, w))
        if with_radar:
            assert est.scale_error == pytest.approx(0.015, abs=0.003)
        else:
            assert est.scale_error == 0.0


def test_slip_model_fit_recovers_gauge_and_common_slip() -> None:
    truth = SlipModel(i0=0.012, chi=1.6)
    fit = SlipModelFit()
    for vr, vl in [(0.6, 0.6), (0.7, 0.5), (0.5, 0.7), (0.75, 0.45), (0.45, 0.75)] * 10:
        ir, il = truth.slips(vr, vl, B)
        fit.add(vr, vl, B, SlipFilterEstimate(
            i_r=ir, i_l=il, var_r=1e-5, var_l=1e-5, cov_rl=0.0, scale_error=0.0, scale_std=0.0, gyro_bias=0.0,
            gyro_bias_std=0.0, held=False, valid=True, used=2, rejected=()))
    m = fit.model(min_turn=0.1)
    assert m is not None
    assert m.i0 == pytest.approx(0.012, abs=1e-9) and m.chi == pytest.approx(1.6, abs=1e-9)
    v, w = m.velocities(0.7, 0.5, B)
    ir, il = m.slips(0.7, 0.5, B)
    assert _truth(0.7, 0.5, ir, il) == pytest.approx((v, w), abs=1e-12)


def test_gyro_step_rates_are_measure_step_bit_for_bit() -> None:
    """The plain-float samples of a physics step (the plant's /imu) are measure_step's, bit for
    bit, with the same bias after and the same Generator state."""
    ga, gb = Gyro(GyroParams(), np.random.default_rng(3)), Gyro(GyroParams(), np.random.default_rng(3))
    ra, rb, rng = np.random.default_rng(7), np.random.default_rng(7), np.random.default_rng(9)
    w0 = 0.0
    for i in range(3000):
        w1 = float(rng.normal()) if i % 7 else 0.0
        n = 2 if i % 5 else int(rng.integers(1, 6))
        a = ga.measure_step(w0, w1, n, ra)
        b = np.array(gb.measure_step_rates(w0, w1, n, rb))
        assert b.shape == a.shape and b.tobytes() == a.tobytes()
        assert gb.bias.tobytes() == ga.bias.tobytes()
        w0 = w1
    assert ra.random() == rb.random()


def test_gyro_allan_deviation_matches_its_noise_density_and_bias_stability() -> None:
    """The simulated gyro at rest against its configuration through allantools (an independent
    implementation of the overlapping Allan deviation): white noise N / sqrt(tau) at short tau,
    the rate random walk K sqrt(tau / 3) at long tau, the minimum at the bias stability."""
    import allantools

    p = GyroParams(rate_hz=100.0, turn_on_bias_dps=0.0)
    g = Gyro(p, np.random.default_rng(4))
    n = 400_000  # 4000 s
    z = g.measure_block(np.zeros((n, 3)), np.random.default_rng(5))[:, 2]
    taus = np.array([0.1, 1.0, 10.0, 100.0, 400.0])
    t2, ad, _, _ = allantools.oadev(z, rate=p.rate_hz, data_type="freq", taus=taus)
    model = np.sqrt(p.noise_density ** 2 / t2 + p.rate_random_walk ** 2 * t2 / 3.0)
    # measured: within 2 % up to 10 s, +14 % at 100 s, +5 % at 400 s (the estimate of a 4000 s record
    # scatters by ~10-20 % at long tau)
    np.testing.assert_allclose(ad, model, rtol=0.3)
    assert ad[0] == pytest.approx(p.noise_density / math.sqrt(0.1), rel=0.05)
    b = p.bias_stability_dph * math.pi / 180 / 3600
    assert math.sqrt(2 * p.noise_density * p.rate_random_walk / math.sqrt(3)) == pytest.approx(b, rel=1e-9)
