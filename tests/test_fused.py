"""The fused localisation filter (core/estimation/fused.py): its Kalman algebra against independent
implementations and closed forms, its measurement Jacobians against finite differences, the
gates, the camera scale's observability, and the default run's figures."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fitorobot_nav.core.estimation.fused import (
    BETA,
    EPS,
    IL,
    IR,
    KAP,
    N_STATE,
    TH,
    THC,
    THK,
    XC,
    YC,
    CameraMeasurement,
    FusedFilter,
    FusedParams,
    LinearGaussian,
)
from fitorobot_nav.core.estimation.fused_sensors import CompassAngle, GroundDisplacement, HeadingChange, RadarSpeed
from fitorobot_nav.core.estimation.slip_filter import SlipFilterParams

B, RHO, L = 0.5, 0.15, 0.6


def _filter(sources=("vo", "vc", "gyro", "radar"), slip: SlipFilterParams | None = None, **kw) -> FusedFilter:
    return FusedFilter(FusedParams(sources=sources, **kw), slip or SlipFilterParams(), B, RHO, L)


def test_linear_gaussian_matches_filterpy_to_1e9() -> None:
    """A constant-velocity model with position fixes: our predict/update against filterpy's
    KalmanFilter (an independent implementation), step by step."""
    filterpy = pytest.importorskip("filterpy.kalman")
    rng = np.random.default_rng(3)
    dt = 0.1
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]) * 0.05
    H = np.array([[1.0, 0.0]])
    R = np.array([[0.04]])
    ours = LinearGaussian(np.array([0.0, 1.0]), np.diag([1.0, 0.5]))
    ref = filterpy.KalmanFilter(dim_x=2, dim_z=1)
    ref.x, ref.P, ref.F, ref.Q, ref.H, ref.R = np.array([0.0, 1.0]), np.diag([1.0, 0.5]), F, Q, H, R
    for k in range(200):
        z = np.array([0.1 * k + rng.normal(0, 0.2)])
        ours.predict(F @ ours.x, F, Q)
        nu, S, _ = ours.innovation(z, H @ ours.x, H, R)
        ours.update(nu, S, H, R)
        ref.predict()
        ref.update(z)
        np.testing.assert_allclose(ours.x, ref.x, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours.P, ref.P, atol=1e-9, rtol=0)


def test_gyro_bias_at_standstill_is_the_closed_form_weighted_mean() -> None:
    """Standing still, each window's gyro integral is z = beta dt + noise: with no bias walk the
    posterior is the prior-weighted least-squares mean, in closed form, through the whole filter
    (encoder prediction, window, gating, Joseph update, clones)."""
    sp = SlipFilterParams(gyro_bias_walk=0.0, gyro_bias_std=0.004)
    f = _filter(sources=("gyro",), slip=sp)
    rng = np.random.default_rng(0)
    beta, var, n_s, dt = 0.0021, 1.9e-6, 20, 0.2
    sums, n = 0.0, 0
    f.on_encoders(0.0, np.zeros(2))
    t = 0.0
    for _ in range(40):
        rates = beta + rng.normal(0.0, math.sqrt(var), n_s)
        for i, r in enumerate(rates):
            f.add_gyro(t + (i + 1) * dt / n_s, float(r), var)
        for i in range(10):
            f.on_encoders(t + (i + 1) * dt / 10, np.zeros(2))
        t += dt
        up = f.close_window(t)
        assert up.used == ("gyro",)
        sums += float(np.mean(rates)) * dt
        n += 1
    r_win = dt * dt * var / n_s
    p0 = sp.gyro_bias_std ** 2
    post_var = 1.0 / (1.0 / p0 + n * dt * dt / r_win)
    post_mean = post_var * (sums * dt / r_win)
    assert f.kf.x[BETA] == pytest.approx(post_mean, abs=1e-9)
    assert f.kf.P[BETA, BETA] == pytest.approx(post_var, abs=1e-12)


def _gyro_windows(f: FusedFilter, values: list[float], var: float, dt: float = 0.2, t0: float = 0.0) -> list:
    ups, t = [], t0
    f.on_encoders(t, np.zeros(2))
    for v in values:
        for i in range(20):
            f.add_gyro(t + (i + 1) * dt / 20, v, var)
        t += dt
        f.on_encoders(t, np.zeros(2))
        ups.append(f.close_window(t))
    return ups


def test_gate_rejects_10_sigma_keeps_1_sigma_and_counts() -> None:
    var = 1.9e-6
    f = _filter(sources=("gyro",))
    _gyro_windows(f, [0.002] * 30, var)  # converge on the bias
    # the innovation std of the next window's mean rate
    h, H, _ = HeadingChange(0.2, np.zeros((1, 1))).h(f.kf.x)
    s = math.sqrt(float((H @ f.kf.P @ H.T)[0, 0]) + 0.04 * var / 20) / 0.2
    ups = _gyro_windows(f, [0.002 + 1.0 * s], var, t0=6.0)
    assert ups[0].used == ("gyro",) and not ups[0].rejected
    ups = _gyro_windows(f, [0.002 + 10.0 * s], var, t0=6.2)
    assert ups[0].rejected == ("gyro",) and ups[0].used == ()
    assert f.counts == {"gate_gyro": 1}


def test_gate_takes_a_persistent_change_after_gate_recover() -> None:
    f = _filter(sources=("gyro",), gate_recover=3)
    var = 1.9e-6
    _gyro_windows(f, [0.002] * 30, var)
    ups = _gyro_windows(f, [0.05] * 3, var, t0=6.0)
    assert [u.rejected for u in ups] == [("gyro",), ("gyro",), ()]
    assert f.resets == 1 and f.counts["gate_gyro"] == 2


def _numeric_jacobian(fn, x: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((fn(x + d) - fn(x - d)) / (2 * eps))
    return np.column_stack(cols)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_measurement_jacobians_match_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    f = _filter()
    x = rng.normal(0.0, 0.3, N_STATE)
    x[[IR, IL]] = rng.uniform(-0.2, 0.2, 2)
    x[[EPS, KAP]] = rng.uniform(-0.05, 0.05, 2)
    x[THC] = x[TH] - rng.uniform(-0.3, 0.3)
    x[THK] = x[TH] - rng.uniform(-0.3, 0.3)
    x[XC], x[YC] = x[0] - rng.uniform(-0.2, 0.2), x[1] - rng.uniform(-0.2, 0.2)

    def at(model):
        def h(xx: np.ndarray) -> np.ndarray:
            f.kf.x = xx.copy()
            return model()[0]
        return h

    R1, R2 = np.eye(1), np.eye(2)
    models = (GroundDisplacement(L, True, R2), GroundDisplacement(L, False, R1), CompassAngle(THK, R1),
              CompassAngle(THC, R1), RadarSpeed(0.2, R1), HeadingChange(0.2, R1))
    for model in (lambda m=m: m.h(f.kf.x)[:2] for m in models):
        f.kf.x = x.copy()
        _, H = model()
        np.testing.assert_allclose(H, _numeric_jacobian(at(model), x), atol=1e-6)


def test_prediction_jacobian_matches_finite_differences() -> None:
    from fitorobot_nav.core.estimation.fused import _F_ROWS

    rng = np.random.default_rng(5)
    f = _filter()
    x = rng.normal(0.0, 0.3, N_STATE)
    x[[IR, IL]] = [0.08, -0.12]
    dphi, dt = np.array([0.09, 0.05]), 0.02
    captured: dict[str, np.ndarray] = {}

    def predict_rows(xn, rows, F_rows, Q):
        F = np.eye(N_STATE)
        F[list(rows)] = F_rows
        captured["F"], captured["x"] = F, xn

    f.kf.predict_rows = predict_rows  # type: ignore[method-assign]

    def step(xx: np.ndarray) -> np.ndarray:
        f.kf.x = xx.copy()
        f._predict(dphi, dt, 0.0)
        return captured["x"]

    step(x)
    F = captured["F"]
    np.testing.assert_allclose(F, _numeric_jacobian(step, x), atol=1e-6)
    # the row-wise covariance product is the full one
    kf = LinearGaussian(x, np.cov(rng.normal(size=(N_STATE, 40))))
    P_full = F @ kf.P @ F.T
    kf.predict_rows(x, _F_ROWS, F[list(_F_ROWS)], np.zeros((N_STATE, N_STATE)))
    np.testing.assert_allclose(kf.P, P_full, atol=1e-12)


def _drive(f: FusedFilter, eps_true: float, radar: bool, seconds: float, rng: np.random.Generator,
           v: float = 0.6, slip: float = 0.05) -> None:
    """A straight drive: encoders at 50 Hz, a frame every 0.2 s with the VO's scaled
    displacement, the gyro and (optionally) the radar with their noise."""
    wr = v / (RHO * (1.0 - slip))
    ang, t = np.zeros(2), 0.0
    f.on_encoders(t, ang)
    x_true = 0.0
    for _ in range(int(seconds / 0.2)):
        x0 = x_true
        for _ in range(10):
            t += 0.02
            ang = ang + wr * 0.02
            x_true += v * 0.02
            f.add_gyro(t, float(rng.normal(0.0, 0.0014)), 0.0014 ** 2)
            if radar:
                f.add_radar(t, v * (1.0 + float(rng.normal(0.0, 0.02))), (0.02 ** 2 + 0.03 ** 2) * v * v)
            f.on_encoders(t, ang)
        d = (x_true - x0) * (1.0 + eps_true) + float(rng.normal(0.0, 0.0003))
        f.close_window(t, CameraMeasurement(forward_m=d, lateral_m=float(rng.normal(0.0, 0.0002)),
                                            sigma_forward_m=0.0003, sigma_lateral_m=0.0002,
                                            compass_dtheta=float(rng.normal(0.0, 0.0007)), compass_keyed=True,
                                            compass_sigma_rad=0.0007))


def test_camera_scale_is_learnt_against_the_radar_and_held_without_it() -> None:
    sp = SlipFilterParams(scale_prior=0.0, scale_std=0.03)
    with_radar = _filter(slip=sp, radar_multipath_std=0.0)
    _drive(with_radar, 0.015, True, 60.0, np.random.default_rng(1))
    est, std = with_radar.kf.x[EPS], math.sqrt(with_radar.kf.P[EPS, EPS])
    # measured: eps 0.0151, std 0.0009 after 36 m (white 2 % radar noise, no multipath)
    assert abs(est - 0.015) < 3.0 * std and std < 0.003
    without = _filter(sources=("vo", "vc", "gyro"), slip=sp)
    _drive(without, 0.015, False, 60.0, np.random.default_rng(1))
    # unobservable: a Schmidt consider state, at its prior, its std carried
    assert without.kf.x[EPS] == 0.0
    assert math.sqrt(without.kf.P[EPS, EPS]) == pytest.approx(0.03, rel=0.01)
    # ... and the slips absorb the product (1 + eps)(1 - i): 0.05 slip read as about 0.036
    assert 0.5 * (without.kf.x[IR] + without.kf.x[IL]) == pytest.approx(1.0 - 0.95 * 1.015, abs=0.004)


def test_clones_move_to_the_pose_at_each_window() -> None:
    f = _filter()
    _drive(f, 0.0, True, 2.0, np.random.default_rng(2))
    x, P = f.kf.x, f.kf.P
    np.testing.assert_array_equal(x[[XC, YC, THC]], x[[0, 1, TH]])
    np.testing.assert_allclose(P[np.ix_([XC, YC, THC], [XC, YC, THC])], P[np.ix_([0, 1, TH], [0, 1, TH])])
    assert np.all(np.linalg.eigvalsh(P) > -1e-12)


def test_sources_are_validated() -> None:
    with pytest.raises(ValueError, match="sources"):
        FusedParams(sources=("vo", "lidar"))
    with pytest.raises(ValueError, match="needs vo"):
        FusedParams(sources=("vc", "gyro"))
    assert dataclasses.replace(FusedParams(), sources=()).sources == ()


def test_default_run_is_fused_and_meets_the_issue_targets(default_run) -> None:
    """The default `fitorobot-nav run` (circle, MPC, gravel, the mis-calibrated cameras)."""
    s = default_run.summary  # run once per session (tests/conftest.py), shared with tests/test_doc_figures.py
    assert s["localization"]["method"] == "fused"
    # measured (seed 0): localisation mean error 0.011 m (VO+VC 0.085), MPC mean |e_x| 0.013 m
    assert s["localization"]["mean_position_error_m"] < 0.03
    assert s["tracking"]["mean_abs_ex_m"] < 0.04


def test_the_book_profile_keeps_vo_vc_and_the_cli_default_follows_the_configuration() -> None:
    from fitorobot_nav.app.launch import RunOptions, load_config

    assert RunOptions().resolved(load_config()).localization == "fused"
    assert RunOptions().resolved(load_config(profile="book")).localization == "vo-vc"
    assert RunOptions(localization="vo").resolved(load_config()).localization == "vo"


def test_twist_covariance_is_the_slips_through_the_ekm() -> None:
    """/odom's twist covariance: the EKM's velocity Jacobian on the full state covariance, plus the
    encoders' reading noise (a finite-difference Jacobian of (v, v_y, w) against the state)."""
    f = _filter()
    _drive(f, 0.0, True, 3.0, np.random.default_rng(4))
    f.on_encoders(f.t + 0.02, f._angles + np.array([0.08, 0.06]), 0.0005)
    v, vy, w, C = f.twist()
    er, el, dt = RHO * 0.08, RHO * 0.06, 0.02
    from fitorobot_nav.core.estimation.fused import VY as fu_VY

    def vel(xx: np.ndarray) -> np.ndarray:
        dr, dl = er * (1 - xx[IR]), el * (1 - xx[IL])
        return np.array([0.5 * (dr + dl) / dt, xx[fu_VY], (dr - dl) / (B * dt)])

    x = f.kf.x.copy()
    np.testing.assert_allclose([v, vy, w], vel(x), rtol=1e-12)
    J = _numeric_jacobian(vel, x)
    enc = 2.0 * (RHO * 0.0005) ** 2 / dt ** 2
    np.testing.assert_allclose(C, J @ f.kf.P @ J.T + np.diag([0.5 * enc, 0.0, 2.0 * enc / B ** 2]), rtol=1e-6, atol=1e-15)


def _window(f: FusedFilter, t: float, gyro_rate: float, compass: float | None, v: float = 0.6) -> tuple:
    wr = v / RHO
    for i in range(10):
        tt = t + (i + 1) * 0.02
        for k in (1, 2):
            f.add_gyro(tt - 0.01 * (2 - k), gyro_rate, 0.0014 ** 2)
        f.on_encoders(tt, f._angles + wr * 0.02)
    cam = CameraMeasurement(compass_dtheta=compass, compass_keyed=False, compass_sigma_rad=0.0007)
    return f.close_window(t + 0.2, cam)


def test_a_turn_both_yaw_sensors_see_is_taken_at_once_one_sensor_alone_is_gated() -> None:
    """Straight on the encoders, the gyro and the compass (against the previous frame) both
    reading 0.1 rad/s: the prediction is wrong, not the sensors, so both are used in the same
    window; the gyro alone reading it is an outlier the first time."""
    both = _filter(sources=("vo", "vc", "gyro"))
    alone = _filter(sources=("gyro",))
    for f in (both, alone):
        f.on_encoders(0.0, np.zeros(2))
        for k in range(20):
            _window(f, 0.2 * k, 0.0, 0.0 if f is both else None)
    up = _window(both, 4.0, 0.1, 0.02)
    assert set(up.used) == {"gyro", "compass"} and both.counts.get("turn_change_accepted") == 1  # the gyro; the compass then agrees
    assert both.kf.x[TH] - both.kf.x[THC] == 0.0  # cloned; the heading took the turn:
    assert both.kf.x[TH] == pytest.approx(0.02, abs=0.002)
    up = _window(alone, 4.0, 0.1, None)
    assert up.rejected == ("gyro",) and alone.counts == {"gate_gyro": 1}


def _turn_ramp(steps_per_s: int, k_final: float) -> float:
    """The slip variance a turn's start adds (no measurement, no slip walk): the track-speed ratio
    ramped from 0 to ``k_final`` over 1 s at ``steps_per_s`` encoder readings, then held 1 s."""
    slip = SlipFilterParams(slip_walk=0.0, slip_difference_walk=0.0, turn_change_std=0.5)
    f = _filter(slip=slip)
    v = 0.4  # mean track speed [m/s]
    ang, dt = np.zeros(2), 1.0 / steps_per_s
    f.on_encoders(0.0, ang.copy())
    p0 = f.kf.P[IR, IR]
    for i in range(1, 2 * steps_per_s + 1):
        k = k_final * min(1.0, i * dt)
        ang += np.array([v * (1 + k), v * (1 - k)]) * dt / RHO
        f.on_encoders(i * dt, ang.copy())
    return float(f.kf.P[IR, IR] - p0)


def test_turn_change_noise_is_the_std_times_the_ratio_change_whatever_the_encoder_rate() -> None:
    """turn_change_std 0.5 and a ratio change of 0.4 within one window: each slip's variance grows
    by (0.5 x 0.4)^2 = 0.04, at 50 and at 500 readings a second (the per-step form gave 1/n of it;
    the change counts from the first step's ratio, 0.4 / rate)."""
    for rate in (50, 500):
        # measured 0.038415 (50/s) and 0.039840 (500/s), the closed form to 1e-4 relative
        assert _turn_ramp(rate, 0.4) == pytest.approx((0.5 * (0.4 - 0.4 / rate)) ** 2, rel=2e-3)


class _Direct:
    """A scalar state measured directly, R given (a stand-in for one VO component)."""

    kind, angular = "vo", False

    def __init__(self, r: float) -> None:
        self.R = np.array([[r]])

    def h(self, x):
        return x[:1].copy(), np.array([[1.0]]), self.R


def test_adaptive_r_grows_to_the_innovations_and_covers_a_shadowed_stretch() -> None:
    """Covariance matching (kalman.AdaptiveNoise) on a random walk measured directly: while the
    sensor's errors keep its model's std the factor stays near 1; over a stretch where they are
    4x it (a shadow's edge crossing the VO's template) it grows to about 16 and the grown R covers
    the errors (2-sigma share near 95 %), where the model's R covers a third of them."""
    from fitorobot_nav.core.estimation.kalman import AdaptiveNoise, Gate, GatedKalman, Measurement
    rng = np.random.default_rng(3)
    q, r = 1e-4, 1e-2
    kf = GatedKalman(np.zeros(1), np.eye(1), Gate(lambda d: 1e9, 3, (0,), 1.0), adaptive={"vo": AdaptiveNoise(25)})
    x, model = 0.0, _Direct(r)
    lam_clean, inside_grown, inside_model = [], [], []
    for k in range(600):
        x += rng.normal(0.0, math.sqrt(q))
        shadow = 300 <= k < 500
        e = rng.normal(0.0, (4.0 if shadow else 1.0) * math.sqrt(r))
        lam = float(kf.adaptive["vo"].factor(1)[0])
        if 100 <= k < 300:
            lam_clean.append(lam)
        if 350 <= k < 500:  # once the window holds the shadow
            inside_grown.append(abs(e) <= 2.0 * math.sqrt(lam * r))
            inside_model.append(abs(e) <= 2.0 * math.sqrt(r))
        kf.predict(kf.x, np.eye(1), np.array([[q]]))
        kf.update_all([Measurement(np.array([x + e]), model)], ())
    # measured: factor 1.03 on average without the shadow (>= 1 by construction), 2-sigma shares
    # 90.7 % (grown) / 33.3 % (model's R) over the shadowed stretch
    assert 1.0 <= np.mean(lam_clean) < 1.3
    assert np.mean(inside_grown) > 0.85 and np.mean(inside_model) < 0.5
