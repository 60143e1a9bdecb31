"""Issue 25: the certificates where the robot drives.

W's identification against closed forms on synthetic residuals; the tracks' response in the
prediction against the plant's step response; the stopping mode's certificate by Monte Carlo;
design.json verified by an independent eigenvalue / LP check that reads only the JSON.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from fitorobot_nav.core.control.tube_design import MpcParams, design_tube_mpc, lag_weights, stop_gains
from fitorobot_nav.core.models import RobotParams, nominal_error_matrix

ROBOT = RobotParams()


@pytest.fixture(scope="module")
def tube_json(tmp_path_factory: pytest.TempPathFactory) -> dict:
    from fitorobot_nav.app.experiments.design_mpc import run_design
    from fitorobot_nav.core.control.registry import ControllerConfig

    out = tmp_path_factory.mktemp("tube_design")
    run_design(ControllerConfig(robot=ROBOT, ts=0.35, params=MpcParams()), out, None)
    return json.loads((out / "design.json").read_text())


# --------------------------------------------------------------------------- W identification


def test_w_identification_against_closed_forms():
    """identify_bound on residuals uniform in a known box: E[max |w|] = a n / (n + 1) (closed form
    for |w| uniform on [0, a]), and a new residual exceeds the max of n with probability 1/(n + 1)
    (order statistics: the bound's stated confidence)."""
    from fitorobot_nav.app.experiments.design_w import identify_bound

    rng = np.random.default_rng(0)
    a = np.array([0.01, 0.004, 0.03])
    n, trials = 40, 4000
    maxima, exceed = [], 0
    for _ in range(trials):
        w = rng.uniform(-1, 1, (n, 3)) * a
        res = identify_bound(w, margin=1.2)
        assert res["bound"] == pytest.approx(1.2 * np.abs(w).max(axis=0))
        assert res["exceedance_probability_of_max_at_most"] == pytest.approx(1 / (n + 1))
        maxima.append(res["max"])
        exceed += int(abs(rng.uniform(-1, 1) * a[0]) > res["max"][0])
    m = np.mean(maxima, axis=0)
    # E[max] = a n/(n+1); its standard error over 4000 trials is ~a/(n sqrt(4000)) ~ 4e-4 a
    assert np.all(np.abs(m - a * n / (n + 1)) < 3e-3 * a)
    # P(exceed) = 1/41 = 0.0244; binomial sd over 4000 trials 0.0024: 3 sd
    assert abs(exceed / trials - 1 / (n + 1)) < 0.0075


# --------------------------------------------------------------------------- the tracks' response


def _plant_step_response(v0: float, v1: float, ts: float, periods: int) -> np.ndarray:
    """Interval means (per period Ts) of a track's speed after a set-point step v0 -> v1 at t = 0:
    the stack's PI track loop (core.tracks, config defaults, 50 Hz, reading the previous sample as
    /joint_states delivers it) on the plant's actuator (first order, tau 0.25 s, v_max per unit
    effort: core.sim.plant.Plant.step's law)."""
    from fitorobot_nav.core.tracks import PIController, PIParams

    dt, tau, v_max = 0.02, 0.25, ROBOT.v_max
    pi = PIController(PIParams())
    v, meas = v0, v0
    for _ in range(500):  # settled at v0
        u, _ = pi.step(v0, meas, dt)
        meas = v
        target = v_max * u
        v = target + (v - target) * math.exp(-dt / tau)
    means = []
    n = int(round(ts / dt))
    for _ in range(periods):
        acc = 0.0
        for _ in range(n):
            u, _ = pi.step(v1, meas, dt)
            meas = v
            target = v_max * u
            v_new = target + (v - target) * math.exp(-dt / tau)
            acc += 0.5 * (v + v_new)
            v = v_new
        means.append(acc / n)
    return np.array(means)


def test_track_response_prediction_against_the_plant_step_response():
    """The prediction's interval means of a commanded step, 1 + c_m (track_response: least squares on
    runs' commanded against measured track speeds, the dynamic plant under load), against the
    stack's PI loop on the plant's actuator law alone (no soil load): closer in total than the
    book's instantaneous input (c = 0), whose error is the overshoot of the second interval."""
    prm = MpcParams()
    sim = _plant_step_response(0.3, 0.6, prm.ts, 4)
    rel = (sim - 0.6) / 0.3  # c_m of the plant: measured [-0.042, 0.096, 0.023, 0.005]
    c = np.array(list(prm.track_response) + [0.0] * (4 - len(prm.track_response)))
    err_model, err_book = np.abs(rel - c), np.abs(rel)
    assert err_book[1] > 0.06  # measured 0.096: the overshoot the book's model ignores
    assert err_model.max() < 0.1  # measured 0.048 (the first interval: the runs' load lags more)
    assert err_model.sum() < 0.75 * err_book.sum()  # measured 0.085 against 0.165
    # the weights reproduce a held command (sum 1) and the step response's interval means
    w = lag_weights(prm.track_response, prm.track_response_omega)[:, 0]  # the speed channel
    assert w.sum() == pytest.approx(1.0)
    steps = np.cumsum(w)[:3]  # applied mean m intervals after a unit step = sum of the first m+1 weights
    assert steps == pytest.approx(1.0 + c[:3])


# --------------------------------------------------------------------------- the stopping mode


def test_stop_phase_certified_by_monte_carlo():
    """From every corner of the certified entry box alpha E, with any sequence of speeds in the stop
    box [0, v_lo] (the reference at rest in any period), W_stop's corners while moving and W_rest's at
    rest, the stopping mode's law keeps e in E and |C u| inside U for stop_steps steps. Independent
    of the design's box propagation: the true switched system, simulated."""
    prm = MpcParams()
    d = design_tube_mpc(prm, ROBOT)
    stop = d.report["stop_mode"]
    assert stop["certified"] and stop["alpha"] > 0.08  # measured alpha 0.242 with the configured W_stop, W_rest
    k_s = stop_gains(prm, ROBOT.b)["K_n"]
    np.testing.assert_allclose(d.stop_gain, k_s)
    bd = np.array([[prm.ts, 0], [0, 0], [0, prm.ts]])
    c = np.array([[-1.0, -0.5 * ROBOT.b], [-1.0, 0.5 * ROBOT.b]])
    room = ROBOT.v_max * (1 - prm.slip_range[1]) - prm.v_ref_range[0]
    rng = np.random.default_rng(4)
    worst_state, worst_input = 0.0, 0.0
    for corner in itertools.product((-1, 1), repeat=3):
        for _ in range(40):
            e = np.array(corner) * np.array(stop["entry_half_widths"])
            for _k in range(prm.stop_steps):
                rest = rng.random() < 0.3
                v = np.zeros(2) if rest else rng.uniform(0, prm.v_ref_range[0], 2)
                u = np.zeros(2) if rest else k_s @ e
                worst_input = max(worst_input, float(np.max(np.abs(c @ u)) / room))
                w = rng.choice([-1, 1], 3) * (prm.w_rest_box if rest else prm.w_stop_box)
                e = nominal_error_matrix(tuple(v), prm.nominal_slip, prm.ts, ROBOT.b) @ e + bd @ u + w
                worst_state = max(worst_state, float(np.max(np.abs(e) / prm.e_box)))
    assert worst_state <= 1.0 and worst_input <= 1.0  # measured 0.37 / 0.43 (the box tube is conservative)


def test_a_long_rest_does_not_use_up_the_stop_tube():
    """The finite tube counts the stop's moving periods: at rest (the hold, v^rf = 0: e(k+1) = e(k))
    the robot is still for any duration, so a 40-period rest after the stop (the field route ends
    with 28) is inside the certified ranges; a slow moving phase longer than stop_steps is not."""
    from fitorobot_nav.core.control.base import ReferenceState, SlipEstimate
    from fitorobot_nav.core.control.tube_mpc import TubeMpcController

    prm = MpcParams()
    ctrl = TubeMpcController(design_tube_mpc(prm, ROBOT))
    e, slip = np.array([0.01, 0.005, 0.01]), SlipEstimate(0.05, 0.05)

    def tick(t: float, v: float) -> dict:
        out = ctrl.step(e, ReferenceState(t, 0.0, 0.0, 0.0, v, v), slip)
        return {"status": out.status, **out.diagnostics}

    seq = [tick(0.35 * k, 0.1) for k in range(2)] + [tick(0.35 * (2 + k), 0.0) for k in range(40)]
    assert all(d["stop_mode"] == 1.0 for d in seq)
    assert sum(d["at_rest"] for d in seq) == 40
    assert all(d["speed_clipped"] == 0.0 and "stop_longer" not in d["status"] for d in seq)
    assert seq[-1]["stop_steps"] == 2.0  # the moving periods only
    ctrl.reset()
    slow = [tick(0.35 * k, 0.1) for k in range(prm.stop_steps + 1)]
    assert [d["speed_clipped"] for d in slow] == [0.0] * prm.stop_steps + [1.0]
    assert "stop_longer_than_certified" in slow[-1]["status"]


def test_the_stop_is_inside_the_design_on_the_default_run():
    """The default run (circle, gravel, mpc): no step outside the certified ranges; the stop and the
    start run in the stopping mode."""
    from fitorobot_nav.app.launch import RunOptions, load_config, run

    r = run(RunOptions(), cfg=load_config(None))
    cert = r.summary["certificate"]
    assert cert["range_checked_steps"] > 90
    assert cert["params_clipped_steps"] == 0 and cert["speed_clipped_steps"] == 0  # 17 of 102 before issue 25
    assert r.summary["controller_diagnostics_max"]["stop_mode"] == 1.0


# --------------------------------------------------------------------------- design.json alone


def test_tube_design_json_verifies_independently(tube_json):
    """Reads only design.json: the terminal cost decreases at every vertex (eigenvalues of the
    LMI (4.19)'s Schur form), S = mu P^-1 >= I, Omega is robustly invariant under every vertex
    closed loop with W (one LP per facet and vertex, scipy's HiGHS), Omega - R_N and the
    tightened sets are non-empty, and the stopping mode's entry box is inside E."""
    from scipy.optimize import linprog

    cd = tube_json["certificate_data"]
    a, bd, k = np.array(cd["A_vertices"]), np.array(cd["B_d"]), np.array(cd["K_vertices"])
    p, q, r = np.array(cd["P_terminal"]), np.array(cd["Q"]), np.array(cd["R"])
    w = np.array(cd["W_half_widths"])
    worst = -np.inf
    for j in range(len(a)):
        acl = a[j] + bd @ k[j]
        dec = acl.T @ p @ acl - p + q + k[j].T @ r @ k[j]
        worst = max(worst, float(np.linalg.eigvalsh(0.5 * (dec + dec.T)).max()))
    assert worst <= 1e-6 * np.linalg.norm(p)  # measured +9.2e-8 (3.8e-9 of |P|: the LMI solver's tolerance)
    assert np.linalg.eigvalsh(np.array(cd["S_terminal"])).min() >= 1.0 - 1e-6
    h_mat, h_vec = np.array(cd["terminal_set"]["H"]), np.array(cd["terminal_set"]["h"])
    h_w = np.abs(h_mat) @ w  # support of the box W along each facet normal
    slack = np.inf
    for j in range(len(a)):
        m = h_mat @ (a[j] + bd @ k[j])
        for row in range(h_mat.shape[0]):
            lp = linprog(-m[row], A_ub=h_mat, b_ub=h_vec, bounds=[(None, None)] * 3, method="highs")
            assert lp.status == 0
            slack = min(slack, h_vec[row] - h_w[row] - (-lp.fun))
    assert slack >= -1e-7
    e = np.array(cd["E_half_widths"])
    assert np.all(np.array(cd["e_tight"]) > 0) and np.all(np.array(cd["e_tight"]) <= e + 1e-12)
    lp = linprog(np.zeros(3), A_ub=h_mat, b_ub=np.array(cd["terminal_set"]["h_minus_R_N"]) - 1e-6,
                 bounds=[(None, None)] * 3, method="highs")
    assert lp.status == 0  # Omega - R_N not empty
    assert np.all(np.array(cd["stop_mode"]["entry_half_widths"]) <= e) and cd["stop_mode"]["alpha"] > 0


@pytest.fixture(scope="module")
def lmi_shipped(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, object]:
    """`design lmi` on config/default.yaml's lmi_controller (the integral state on e_y): the
    design.json report and the design itself (from the run's own cache)."""
    from fitorobot_nav.app.experiments.design_lmi import run_design
    from fitorobot_nav.app.launch import load_config
    from fitorobot_nav.core.control.lmi_design import LmiDesign
    from fitorobot_nav.params import to_mapping

    params = load_config(None).controller_config("lmi").params
    out = tmp_path_factory.mktemp("lmi_design")
    run_design({"lmi_controller": to_mapping(params)}, out, cache_dir=out / "cache")
    (artefact,) = (out / "cache").glob("lmi_design_*.json")
    return json.loads((out / "design.json").read_text()), LmiDesign.load(artefact)


def test_lmi_design_json_verifies_independently(lmi_shipped):
    """Reads only the shipped LMI's design.json (4 states with the integral of e_y): at every vertex
    pair (i, j) the decrease condition
    (A_i + B K_i)' S_j^-1 (A_i + B K_i) - S_i^-1 + (Q + K_i' R K_i) / mu <= 0 by eigenvalues, and
    every ellipsoid {x' S_j^-1 x <= 1} inside E (diag S_j <= E^2)."""
    report, _ = lmi_shipped
    cd = report["certificate_data"]
    a, bd, k = np.array(cd["A_vertices"]), np.array(cd["B_d"]), np.array(cd["gains"])
    assert cd["integral"] == "lateral" and a.shape == (16, 4, 4) and k.shape == (16, 2, 4)
    s = np.array(cd["S_vertices"])
    q, r, mu = np.array(cd["Q"]), np.array(cd["R"]), float(cd["mu"])
    p = np.array([np.linalg.inv(sj) for sj in s])
    worst = -np.inf
    for i in range(len(a)):
        acl = a[i] + bd @ k[i]
        base = (q + k[i].T @ r @ k[i]) / mu - p[i]
        for j in range(len(a)):
            m = acl.T @ p[j] @ acl + base
            worst = max(worst, float(np.linalg.eigvalsh(0.5 * (m + m.T)).max()) / np.linalg.norm(p[i]))
    # measured +2.3e-7 relative to |S_i^-1| (Clarabel's accuracy on the 14x14 LMIs: the min eigenvalue
    # of (4.19) is -3e-6 against the 1e-7 margin); the Q/mu term it eats into is >= 3.7e-5 x |S_i^-1|,
    # so V strictly decreases at all 256 pairs
    assert worst <= 1e-6
    e = np.array(cd["E_half_widths"])
    assert np.all(np.diagonal(s, axis1=1, axis2=2) <= e**2 + 1e-9)


def test_lmi_integral_action_removes_a_constant_lateral_disturbance(lmi_shipped):
    """The linear error model (2.27) with a constant e_y disturbance d per period (a constant turn's
    lateral skid), closed by the controller at a fixed gamma: with the integral state e_y -> 0; the
    same gains without z (the book's proportional law u = K_e e) settle at the closed-form offset
    e* = (I - A - B K_e)^-1 d, which is not 0."""
    from fitorobot_nav.core.control.base import ReferenceState, SlipEstimate
    from fitorobot_nav.core.control.lmi import LmiController
    from fitorobot_nav.core.models import discrete_error_matrices

    _, design = lmi_shipped
    gamma = (0.6, 0.5, 0.05, -0.04)  # the circle's reference track speeds and slips
    a, b_d = discrete_error_matrices(gamma, design.ts, design.b)
    ctrl = LmiController(design)
    ref = ReferenceState(0.0, 0.0, 0.0, 0.0, gamma[0], gamma[1])
    d = np.array([0.0, 0.002, 0.0])  # 2 mm per period, the order of the gravel circle's skid
    e = np.zeros(3)
    for _ in range(300):
        out = ctrl.step(e, ref, SlipEstimate(gamma[2], gamma[3]))
        e = a @ e + b_d @ np.array([out.diagnostics["u1"], out.diagnostics["u2"]]) + d
    assert abs(e[1]) < 1e-6  # measured 2.4e-8 m after 300 periods: the offset is gone
    k_e = ctrl.gain(gamma)[:, :3]
    offset = np.linalg.solve(np.eye(3) - a - b_d @ k_e, d)
    assert abs(offset[1]) > 5e-3  # measured 0.0217 m: the proportional law's steady offset


# --------------------------------------------------------------------------- what degraded means


def test_degraded_means_a_failed_certificate_not_a_statistical_accident():
    """W a bound: one step outside fails the certificate, named by time, component and size. W a
    99 % set: 2 of 13 steps outside is not improbable (binomial tail 0.0072 > 1e-3: ok), nor 5 of
    101 (0.0036); 8 of 101 is (8.8e-6: degraded), and 25 of 1000 (4.2e-5); one rule for every length."""
    from fitorobot_nav.reporting.health import binomial_tail, certificate_reasons

    worst = {"t_s": 30.45, "step": 88, "component": "x", "ratio_to_W": 1.13, "stop_mode": False}

    def cert(n: int, k: int, level: float) -> dict:
        return {"mismatch_checked_steps": n, "mismatch_outside_W_steps": k, "W_coverage_level": level,
                "worst_exceedance": worst if k else None}

    assert binomial_tail(1, 10, 0.1) == pytest.approx(1 - 0.9**10)  # closed form
    assert binomial_tail(2, 13, 0.01) == pytest.approx(1 - 0.99**13 - 13 * 0.01 * 0.99**12)
    bound = certificate_reasons(cert(101, 1, 1.0))
    assert len(bound) == 1 and "t = 30.45 s" in bound[0] and "x 1.13 x W" in bound[0] and "bound" in bound[0]
    assert certificate_reasons(cert(101, 0, 1.0)) == []
    assert certificate_reasons(cert(13, 2, 0.99)) == []  # the 5 s run of the issue: 2 of 13
    assert certificate_reasons(cert(101, 5, 0.99)) == []
    assert len(certificate_reasons(cert(101, 8, 0.99))) == 1
    assert len(certificate_reasons(cert(1000, 25, 0.99))) == 1  # 2.5 % outside a 99 % set over a long run


# --------------------------------------------------------------------------- the online W's localisation part


def test_localisation_set_covers_a_consistent_gaussian_at_the_stated_level():
    """A Gaussian pose error with exactly the covariance the filter reports (a correlated position
    block, the heading apart), in the error frame of (2.9) as the evaluation forms it: the set the
    box bounds, {d' Sigma_e^-1 d <= r^2} with r^2 the chi-square(3) quantile, holds the stated 95 %
    (closed form); the box itself holds more (it bounds the ellipsoid). The former per-component
    Sidak box at Phi^-1((1 + p^(1/3)) / 2) holds 95 % only when the three components are independent."""
    from fitorobot_nav.core.control.tube_mpc import chi2_radius, localisation_box, localisation_cov

    rng = np.random.default_rng(11)
    cov_xy = np.array([[4e-4, 3e-4], [3e-4, 9e-4]])  # correlation 0.5
    var_yaw, heading, p = 3e-4, 0.7, 0.95
    n = 40000
    d_world = rng.multivariate_normal(np.zeros(2), cov_xy, n)
    c, s_ = math.cos(heading), math.sin(heading)
    delta = np.column_stack([c * d_world[:, 0] + s_ * d_world[:, 1], -s_ * d_world[:, 0] + c * d_world[:, 1],
                             rng.normal(0.0, math.sqrt(var_yaw), n)])
    vx, vy, cxy, vt = localisation_cov(cov_xy, var_yaw, heading)
    sig = np.array([[vx, cxy, 0.0], [cxy, vy, 0.0], [0.0, 0.0, vt]])
    np.testing.assert_allclose(np.cov(delta.T), sig, rtol=0.05, atol=1e-5)  # the rotation, sampled (sd ~3e-6)
    r = chi2_radius(p)
    assert r == pytest.approx(math.sqrt(7.814728), rel=1e-6)  # chi-square(3) 95 % quantile, tables
    inside = np.einsum("ij,ij->i", delta, np.linalg.solve(sig, delta.T).T) <= r * r
    # binomial sd 0.0011; measured 0.949 (the bounding box 0.984, the Sidak box of before 0.952 here)
    assert inside.mean() == pytest.approx(p, abs=0.005)
    box = localisation_box(cov_xy, var_yaw, heading, p)
    assert np.all(np.abs(delta[inside]) <= box + 1e-12)  # the box bounds the ellipsoid
