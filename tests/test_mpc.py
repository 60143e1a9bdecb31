"""Tube MPC (Chapter 5): sets, design, online QP, Monte-Carlo guarantees on the linear model."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fitorobot_nav.core.control.base import ReferenceState, SlipEstimate
from fitorobot_nav.core.control.sets import Polytope, Zonotope, maximal_rpi
from fitorobot_nav.core.control.tube_design import (
    MpcParams,
    TubeDesign,
    TubeDesignError,
    b_matrix,
    design_tube_mpc,
    input_bounds,
    input_rows,
)
from fitorobot_nav.core.control.tube_mpc import TubeMpcController
from fitorobot_nav.core.models import RobotParams, nominal_error_matrix

ROBOT = RobotParams()


@pytest.fixture(scope="module")
def design() -> TubeDesign:
    # the book's model (2.28), instantaneous input: the tube's theory on the linear model
    return design_tube_mpc(MpcParams(track_response=(), track_response_omega=()), ROBOT)


@pytest.fixture(scope="module")
def design_lag() -> TubeDesign:
    # the configured prediction: the closed track loops' response in the model (issue 25)
    return design_tube_mpc(MpcParams(), ROBOT)


# --------------------------------------------------------------------------- sets


def test_zonotope_support_matches_vertex_enumeration():
    rng = np.random.default_rng(0)
    for _ in range(20):
        z = Zonotope(rng.normal(size=3), rng.normal(size=(3, 5)))
        verts = np.array([z.c + z.g @ np.array(s) for s in itertools.product((-1, 1), repeat=5)])
        a = rng.normal(size=3)
        assert z.support(a) == pytest.approx(float(np.max(verts @ a)), abs=1e-12)
        # Minkowski sum and linear map: supports add / transform
        z2 = Zonotope(rng.normal(size=3), rng.normal(size=(3, 2)))
        assert (z + z2).support(a) == pytest.approx(z.support(a) + z2.support(a), abs=1e-12)
        m = rng.normal(size=(3, 3))
        assert z.map(m).support(a) == pytest.approx(z.support(m.T @ a), abs=1e-12)


def test_redundancy_removal_and_emptiness():
    box = Polytope.box(-np.ones(3), np.ones(3))
    extra = Polytope(np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), np.array([5.0, 0.5]))
    red = box.intersect(extra).remove_redundant()
    assert red.n_facets == 6 and red.contains([0.5, 0, 0]) and not red.contains([0.6, 0, 0])
    assert box.intersect(Polytope(np.array([[1.0, 0, 0]]), np.array([-2.0]))).is_empty()


def test_rpi_of_a_contraction_is_invariant():
    # x+ = 0.5 x + w, |w| <= 0.1, inside |x| <= 1: the maximal RPI set is the box itself
    res = maximal_rpi(Polytope.box(-np.ones(2), np.ones(2)), [0.5 * np.eye(2)], Zonotope.box([0.1, 0.1]))
    assert res.converged and not res.empty and res.omega.n_facets == 4
    # a too-large W empties it (clear failure, not a crash)
    res = maximal_rpi(Polytope.box(-np.ones(2), np.ones(2)), [0.99 * np.eye(2)], Zonotope.box([0.5, 0.5]))
    assert res.empty


# --------------------------------------------------------------------------- design


def test_design_reports_and_assumption_4(design):
    rep = design.report
    assert rep["status"] == "ok" and rep["assumption_4"]["state_sets_nonempty"]
    assert rep["terminal_set"]["converged"] and rep["terminal_set"]["facets"] >= 6
    assert max(rep["spectral_radius"]["vertex_closed_loops"]) < 1.0
    # R_1 = W: the first tightening is exactly the W half-widths
    assert np.allclose(design.params.e_box - design.e_tight[1], design.params.w_box)
    # reachable sets grow monotonically (R_i subset R_{i+1} for these contractive loops)
    hull = [design.reachable(i).interval_hull() for i in range(design.horizon + 1)]
    assert all(np.all(hull[i + 1] >= hull[i] - 1e-12) for i in range(design.horizon))


def test_design_fails_clearly():
    with pytest.raises(TubeDesignError, match="Assumption 4|terminal set"):
        design_tube_mpc(MpcParams(w_max=(0.2, 0.2, 5.0)), ROBOT)


def test_terminal_set_is_robustly_invariant(design):
    rng = np.random.default_rng(1)
    omega = design.terminal
    bd = b_matrix(design.params.ts)
    c = input_rows(design.b)
    box = design.params.e_box
    pts = [p for p in rng.uniform(-box, box, size=(4000, 3)) if omega.contains(p)][:300]
    assert len(pts) > 50
    w_half = design.params.w_box
    for p in pts:
        lam = rng.dirichlet(np.ones(4))
        a = np.einsum("j,jab->ab", lam, design.a_vertices)
        k = np.einsum("j,jab->ab", lam, design.k_vertices)
        u = k @ p
        cu = c @ u
        u_set = design.report["input_set_U"]  # U of (2.33), worst case over the reference and slip ranges
        assert np.all(cu <= u_set["hi"] + 1e-9) and np.all(cu >= u_set["lo"] - 1e-9)
        for s in itertools.product((-1, 1), repeat=3):  # W's corners
            assert omega.contains((a + bd @ k) @ p + np.array(s) * w_half, tol=1e-9)


# --------------------------------------------------------------------------- closed loop on the linear model


def _run_linear(design, rng, corners: bool, steps: int = 25):
    prm = design.params
    n = prm.horizon
    lo_v, hi_v = prm.v_ref_range
    # a reference whose track speeds wander inside the box (time-varying A_v)
    v = np.empty((steps + n + 1, 2))
    v[0] = rng.uniform(lo_v, hi_v, 2)
    for k in range(1, len(v)):
        v[k] = np.clip(v[k - 1] + rng.normal(0, 0.03, 2), lo_v, hi_v)
    ts = prm.ts

    def preview(t0, m, dt):
        k0 = int(np.floor(t0 / ts + 1e-9))  # the controller asks for the midpoints (k - 1/2) ts + j ts
        return [ReferenceState(t0 + j * dt, 0, 0, 0, *v[k0 + j]) for j in range(1, m + 1)]

    ctrl = TubeMpcController(design, preview)
    bd = b_matrix(ts)
    c = input_rows(design.b)
    e = rng.uniform(-1, 1, 3) * np.array([0.15, 0.15, np.radians(6)])
    w_half = prm.w_box
    tube_checks = 0
    for k in range(steps):
        out = ctrl.step(e, ReferenceState(k * ts, 0, 0, 0, *v[k]), SlipEstimate(*prm.nominal_slip))
        assert out.status in ("ok", "mismatch_outside_W") and out.diagnostics["fallback_level"] == 0.0, out.status
        u = np.array([out.diagnostics["u1"], out.diagnostics["u2"]])
        lo, hi = input_bounds(v[k:k + 1], design.v_max, prm.slip_range[1])
        assert np.all(c @ u <= hi[0] + 1e-6) and np.all(c @ u >= lo[0] - 1e-6)
        assert out.diagnostics["margin_terminal"] >= -1e-6 and out.diagnostics["margin_state"] >= -1e-6
        if k % 5 == 0:  # the tube: open-loop nominal plan + local feedback (5.2), mismatch in R_i
            z = ctrl._prev_z
            g = z[:2 * n].reshape(n, 2)
            xb = np.vstack([e, z[2 * n:].reshape(n, 3)])
            ee = e.copy()
            vbar = design.gains["vbar"]
            for i in range(n):
                dv = v[k + i] - vbar
                kt = design.gains["K_n"] + design.gains["K_r"] * dv[0] + design.gains["K_l"] * dv[1]
                ui = g[i] + kt @ (ee - xb[i])
                wi = (rng.choice([-1, 1], 3) if corners else rng.uniform(-1, 1, 3)) * w_half
                ee = nominal_error_matrix(v[k + i], prm.nominal_slip, ts, design.b) @ ee + bd @ ui + wi
                assert design.reachable(i + 1).contains(ee - xb[i + 1], tol=1e-7)
                assert np.all(np.abs(ee) <= prm.e_box + 1e-9)
                tube_checks += 1
        w = (rng.choice([-1, 1], 3) if corners else rng.uniform(-1, 1, 3)) * w_half
        e = nominal_error_matrix(v[k], prm.nominal_slip, ts, design.b) @ e + bd @ u + w
        assert np.all(np.abs(e) <= prm.e_box)
    assert ctrl.counters["mismatch_outside_W"] == 0
    return tube_checks


@pytest.mark.parametrize("corners", [False, True])
def test_monte_carlo_linear_model(design, corners):
    rng = np.random.default_rng(7 if corners else 8)
    checks = sum(_run_linear(design, rng, corners) for _ in range(6))
    assert checks == 6 * 5 * design.horizon


@pytest.mark.parametrize("lag", [False, True])
def test_osqp_matches_an_independent_cvxpy_formulation(design, design_lag, lag):
    from fitorobot_nav.core.control.tube_cvxpy import ParametrisedQp

    design = design_lag if lag else design
    rng = np.random.default_rng(3)
    ctrl = TubeMpcController(design)
    ref = ParametrisedQp(design)
    n = design.horizon
    lo_v, hi_v = design.params.v_ref_range
    compared = 0
    for _ in range(200):
        v_ref = rng.uniform(lo_v, hi_v, (n, 2))
        e0 = rng.uniform(-1, 1, 3) * np.array([0.2, 0.2, np.radians(8)])
        # the commands of the last periods (body v, omega near the reference's)
        past = np.array([0.5 * v_ref[0].sum(), (v_ref[0, 0] - v_ref[0, 1]) / design.b]) + rng.normal(0, 0.05, (3, 2))
        z, level, _ = ctrl.solve(e0, v_ref, past if lag else None)
        g_ref, status = ref.solve(e0, v_ref, past if lag else None)
        if g_ref is None:  # infeasible start: OSQP must not claim a solution either
            assert z is None or level != "osqp"
            continue
        assert z is not None
        ctrl._prev_z = z
        assert np.max(np.abs(z[:2 * n].reshape(n, 2) - g_ref)) < 1e-4
        compared += 1
    assert compared > 150


def test_a_ctrl_c_that_osqp_swallows_still_stops_the_controller(design, monkeypatch):
    """OSQP's own SIGINT handler, installed for each solve, is read between iterations only: a
    Ctrl-C in the solution polishing was swallowed and the run went on (a CI run of the Ctrl-C
    test exited 0). Here the SIGINT reaches OSQP's handler right at the end of a real solve,
    as one landing in the polishing does; the step must end with KeyboardInterrupt."""
    import ctypes
    import os
    import signal

    ctrl = TubeMpcController(design)
    assert ctrl._interrupted is not None  # the wheel's extension exports the flag
    lib = ctypes.CDLL(ctrl._osqp.ext.__file__)
    real = ctrl._osqp.solve
    took = []

    def solve_then_ctrl_c_in_polishing(*a, **k):
        res = real(*a, **k)
        lib.osqp_start_interrupt_listener()  # OSQP's handler, as during its polishing
        os.kill(os.getpid(), signal.SIGINT)  # delivered to this thread before kill returns
        lib.osqp_end_interrupt_listener()
        took.append(bool(lib.osqp_is_interrupted()))  # OSQP's handler had it, not Python's
        return res

    monkeypatch.setattr(ctrl._osqp, "solve", solve_then_ctrl_c_in_polishing)
    prm = design.params
    v = np.mean(prm.v_ref_range)
    with pytest.raises(KeyboardInterrupt):
        ctrl.step(np.zeros(3), ReferenceState(0.0, 0, 0, 0, v, v), SlipEstimate(*prm.nominal_slip))
    assert took == [True]
    # and a solve without a Ctrl-C leaves the flag clear
    monkeypatch.setattr(ctrl._osqp, "solve", real)
    ctrl.step(np.zeros(3), ReferenceState(0.0, 0, 0, 0, v, v), SlipEstimate(*prm.nominal_slip))
