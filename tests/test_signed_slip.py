"""Issue 15, control side: signed per-track slip (negative = skid) through OC/FL/LMI/MPC, the
LMI design over the signed box with a parameter-dependent Lyapunov function, and the tube
certificate in the run's status."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fitorobot_nav.core.control.base import ControllerContext, ReferenceState, SlipEstimate
from fitorobot_nav.core.control.linear import LinearGains
from fitorobot_nav.core.control.lmi import LmiController, weights_closed_form
from fitorobot_nav.core.control.lmi_design import (
    FAMILIES,
    LmiDesign,
    LmiDesignParams,
    solve_lmi_design,
)
from fitorobot_nav.core.control.registry import make_controller
from fitorobot_nav.core.control.tube_design import MpcParams, TubeDesign, design_tube_mpc
from fitorobot_nav.core.control.tube_mpc import TubeMpcController
from fitorobot_nav.core.models import RobotParams, discrete_error_matrices, tracking_error, unicycle_step
from fitorobot_nav.params import ConfigError, from_mapping
from fitorobot_nav.reporting.health import run_status
from fitorobot_nav.reporting.output import certificate_rows

P = RobotParams()
CTX = ControllerContext(robot=P, ts=0.35)
REF = ReferenceState(0, 0, 0, 0, 0.6, 0.5)
# the signed box of config/default.yaml: the plant's true slips on the default scenarios span
# -0.238 .. +0.134 (circle and U-shape, gravel and sand, oracle measurement)
SIGNED = (-0.30, 0.25)


# --------------------------------------------------------------------------- OC / FL


@pytest.mark.parametrize("ir,il", [(0.046, -0.042), (0.09, -0.08), (-0.03, 0.02)])
def test_fl_takes_the_sign_of_the_slip(ir: float, il: float) -> None:
    """(2.19)-(2.21) with signed slips: the commands give the real velocities the law asks for."""
    c = make_controller("fl", CTX)
    e = np.array([0.1, -0.08, 0.05])
    out = c.step(e, REF, SlipEstimate(ir, il))
    vartheta = (out.v_r * ir - out.v_l * il) / P.b
    assert out.diagnostics["vartheta"] == pytest.approx(vartheta, abs=1e-12)
    v_sl = 0.5 * (out.v_r * (1 - ir) + out.v_l * (1 - il))
    w_sl = (out.v_r * (1 - ir) - out.v_l * (1 - il)) / P.b
    k1, k2 = out.diagnostics["k1"], out.diagnostics["k2"]
    assert v_sl == pytest.approx(0.55 * math.cos(0.05) - vartheta * e[1] + k1 * e[0])
    assert w_sl == pytest.approx(0.2 + k2 * e[1] + k1 * e[2])
    # zero error: each track's command is its reference over (1 - i_j); a skidding track slower
    out0 = c.step(np.zeros(3), REF, SlipEstimate(ir, il))
    assert (out0.v_r, out0.v_l) == pytest.approx((0.6 / (1 - ir), 0.5 / (1 - il)))


def test_fl_removes_a_skid_steer_turn_and_oc_does_not() -> None:
    """Exact EKM (2.5) with a signed slip pair (outer slips, inner skids), no lag: FL's error
    goes to zero, OC keeps its closed-form lag on a straight line with the same mean slip."""
    slip = (0.05, -0.05)

    def loop(name: str, n: int = 300, ts: float = 0.35) -> np.ndarray:
        c = make_controller(name, CTX)
        q = np.zeros(3)
        e = np.zeros(3)
        for k in range(n):
            t = k * ts
            ref = ReferenceState(t, 0.5 * t, 0.0, 0.0, 0.5, 0.5)
            e = tracking_error(ref.pose, q)
            out = c.step(e, ref, SlipEstimate(*slip))
            vr, vl = out.v_r * (1 - slip[0]), out.v_l * (1 - slip[1])
            q = unicycle_step(q, 0.5 * (vr + vl), (vr - vl) / P.b, ts)
        return e

    assert np.all(np.abs(loop("fl")) < 1e-6)
    assert np.max(np.abs(loop("oc"))) > 1e-3  # the unequal slips turn OC's robot: a steady error


def test_fl_clips_to_the_signed_range() -> None:
    g = LinearGains(slip_min=-0.2, slip_max=0.3)
    from fitorobot_nav.core.control.linear import SlipCompensatingController

    c = SlipCompensatingController(P, g)
    out = c.step(np.zeros(3), REF, SlipEstimate(0.9, -0.9))
    assert (out.v_r, out.v_l) == pytest.approx((0.6 / (1 - 0.3), 0.5 / (1 + 0.2)))
    with pytest.raises(ConfigError, match="slip_min"):
        from_mapping(LinearGains, {"slip_min": 0.1, "slip_max": 0.05}, "controller.gains")
    with pytest.raises(ConfigError, match="slip_min"):
        from_mapping(LinearGains, {"slip_min": -0.99}, "controller.gains")


# --------------------------------------------------------------------------- LMI over the signed box


@pytest.fixture(scope="module")
def pd_design() -> LmiDesign:
    # 256 pair LMIs: ~5 s with Clarabel on this machine
    out = solve_lmi_design(LmiDesignParams(slip_range=SIGNED, lyapunov="parameter_dependent", integral="none",
                                           psi=(0.2, 0.2)), diagnose=False)
    assert out.design is not None, out.status
    return out.design


def test_common_lyapunov_is_infeasible_on_the_signed_box() -> None:
    # why the design is lifted (docs/lmi.md): certified infeasible, not a solver failure
    out = solve_lmi_design(LmiDesignParams(slip_range=SIGNED, lyapunov="common", integral="none", psi=(0.2, 0.2)), diagnose=False)
    assert out.design is None and out.status == "infeasible"


def test_parameter_dependent_design_is_certified(pd_design: LmiDesign) -> None:
    d = pd_design
    assert d.status == "optimal" and d.s_vertices is not None and d.s_vertices.shape == (16, 3, 3)
    assert set(d.min_eigenvalues) == {"S_positive", *FAMILIES}
    for name, lam in d.min_eigenvalues.items():
        assert lam >= -1e-6 * max(1.0, d.mu), (name, lam)
    assert d.box.lo[2] == SIGNED[0] and d.box.hi[2] == SIGNED[1]
    # measured 140 (common S: infeasible here; 57 on the book's [0, 0.25]); 3x
    assert 0 < d.mu < 420


def test_parameter_dependent_lmis_by_eigenvalue_at_every_vertex_pair(pd_design: LmiDesign) -> None:
    """Independently of the Schur/slack form: for every transition i -> j,
    (A_i + B K_i)' P_j (A_i + B K_i) - P_i + (Q + K_i' R K_i) / mu <= 0 with P_j = S_j^-1;
    every vertex ellipsoid inside E, around Psi, and |c K_j e| <= eta on it."""
    d = pd_design
    p_v = np.array([np.linalg.inv(s) for s in d.s_vertices])
    q, r = d.q_l, d.r_l
    verts = d.box.vertices()
    for i, g in enumerate(verts):
        a, b_d = discrete_error_matrices(g, d.ts, d.b)
        acl = a + b_d @ d.gains[i]
        for j in range(16):
            m = acl.T @ p_v[j] @ acl - p_v[i] + (q + d.gains[i].T @ r @ d.gains[i]) / d.mu
            assert np.linalg.eigvalsh(m).max() <= 1e-6, (i, j)
    prm = d.params
    for j in range(16):
        assert np.all(np.sqrt(np.diag(d.s_vertices[j])) <= prm.e_box * (1 + 1e-6))  # (4.36)
        for v in (np.array([sx, sy, st]) * prm.psi_box for sx in (-1, 1) for sy in (-1, 1) for st in (-1, 1)):
            assert v @ p_v[j] @ v <= 1 + 1e-6  # (4.39)
        for c, eta in ((np.array([-1.0, -0.5 * d.b]), d.eta_r), (np.array([-1.0, 0.5 * d.b]), d.eta_l)):
            assert math.sqrt(c @ d.gains[j] @ d.s_vertices[j] @ d.gains[j].T @ c) <= eta * (1 + 1e-6)


def test_parameter_dependent_level_never_grows_under_arbitrary_switching(pd_design: LmiDesign) -> None:
    """The claim of the all-pairs form: V = e' S(gamma)^-1 e does not grow along the exact
    linear closed loop (2.27) when gamma jumps anywhere in the box at every step, and the
    tracks stay within v_max (4.44)."""
    d = pd_design
    ctrl = LmiController(d)
    rng = np.random.default_rng(5)
    lo, hi = np.asarray(d.box.lo), np.asarray(d.box.hi)
    for _ in range(20):
        g = lo + rng.uniform(size=4) * (hi - lo)
        s_g = np.einsum("j,jab->ab", weights_closed_form(d.box, g), d.s_vertices)
        z = rng.normal(size=3)
        e = z / math.sqrt(z @ np.linalg.solve(s_g, z))  # on the boundary of the gamma ellipsoid
        level = 1.0
        for _k in range(15):
            ref = ReferenceState(0, 0, 0, 0, float(g[0]), float(g[1]))
            out = ctrl.step(e, ref, SlipEstimate(float(g[2]), float(g[3])))
            assert out.diagnostics["lyapunov_level"] == pytest.approx(level, rel=1e-6, abs=1e-12)
            assert not out.saturated
            assert max(abs(out.v_r), abs(out.v_l)) <= d.v_max + 1e-9
            u = np.array([out.diagnostics["u1"], out.diagnostics["u2"]])
            a, b_d = discrete_error_matrices(g, d.ts, d.b)
            e = a @ e + b_d @ u
            g = lo + rng.uniform(size=4) * (hi - lo)
            s_g = np.einsum("j,jab->ab", weights_closed_form(d.box, g), d.s_vertices)
            new = float(e @ np.linalg.solve(s_g, e))
            assert new <= level * (1 + 1e-7) + 1e-12
            level = new


def test_lmi_maps_with_the_signed_slip_and_counts_a_clip(pd_design: LmiDesign) -> None:
    ctrl = LmiController(pd_design)
    e = np.array([0.05, -0.03, 0.02])
    out = ctrl.step(e, REF, SlipEstimate(0.05, -0.05))
    u1, u2 = out.diagnostics["u1"], out.diagnostics["u2"]
    assert out.v_r == pytest.approx((0.6 - u1 - 0.5 * P.b * u2) / (1 - 0.05))  # (2.24)
    assert out.v_l == pytest.approx((0.5 - u1 + 0.5 * P.b * u2) / (1 + 0.05))  # (2.25), skid
    assert out.diagnostics["params_clipped"] == 0.0 and out.status == "ok"
    out = ctrl.step(e, REF, SlipEstimate(0.05, -0.4))  # below the certified -0.30
    assert out.diagnostics["params_clipped"] == 1.0 and out.diagnostics["slip_clipped"] == 1.0
    assert out.diagnostics["speed_clipped"] == 0.0 and "params_clipped" in out.status
    assert out.v_l == pytest.approx((0.5 - out.diagnostics["u1"] + 0.5 * P.b * out.diagnostics["u2"]) / 1.4)


# --------------------------------------------------------------------------- MPC


@pytest.fixture(scope="module")
def signed_tube() -> TubeDesign:
    d = design_tube_mpc(MpcParams(), P)
    # the design depends on slip_range only through its upper end (U of (2.33)), unchanged here
    return dataclasses.replace(d, params=dataclasses.replace(d.params, slip_range=SIGNED))


def test_mpc_maps_with_the_signed_slip_and_counts_a_clip(signed_tube: TubeDesign) -> None:
    ctrl = TubeMpcController(signed_tube)
    ref = ReferenceState(0, 0, 0, 0, 0.6, 0.5)
    out = ctrl.step(np.zeros(3), ref, SlipEstimate(0.046, -0.042))
    u1, u2 = out.diagnostics["u1"], out.diagnostics["u2"]
    assert out.v_r == pytest.approx((0.6 - u1 - 0.5 * P.b * u2) / (1 - 0.046))
    assert out.v_l == pytest.approx((0.5 - u1 + 0.5 * P.b * u2) / (1 + 0.042))
    assert out.diagnostics["params_clipped"] == 0.0
    out = ctrl.step(np.zeros(3), ref, SlipEstimate(0.046, -0.5))
    assert out.diagnostics["slip_clipped"] == 1.0 and "params_clipped" in out.status
    u1, u2 = out.diagnostics["u1"], out.diagnostics["u2"]
    assert out.v_l == pytest.approx((0.5 - u1 + 0.5 * P.b * u2) / (1 + 0.30))  # clipped to the box


# --------------------------------------------------------------------------- certificate in the status


def _cert(checked: int, outside: int, clipped: int = 0) -> dict[str, int]:
    return {"controller_steps": checked + 1, "mismatch_checked_steps": checked, "mismatch_outside_W_steps": outside,
            "mismatch_inside_W_steps": checked - outside, "params_clipped_steps": clipped,
            "speed_clipped_steps": clipped, "slip_clipped_steps": 0, "range_checked_steps": checked + 1}


INPUTS_OK = {"controller_ticks": 102, "idle_fraction": 0.0, "stale_fraction": {}}


def test_mismatch_outside_w_over_ten_percent_degrades_the_run() -> None:
    assert run_status(INPUTS_OK, _cert(100, 10)) == ("ok", [])  # exactly 10 %: not more than
    status, reasons = run_status(INPUTS_OK, _cert(100, 11))
    assert status == "degraded" and "11 of its 100 steps" in reasons[0] and "W" in reasons[0]
    assert run_status(INPUTS_OK, _cert(0, 0)) == ("ok", [])  # no tube MPC in the run
    assert run_status(INPUTS_OK, None) == ("ok", [])


def test_summary_shows_the_certificate() -> None:
    rows = dict(certificate_rows(_cert(101, 4, clipped=17)))
    assert rows["tube certificate: mismatch inside W"] == "97 of 101 MPC steps (96.0 %)"
    assert rows["parameters outside the certified ranges"].startswith("17 of 102 steps (reference speed 17, slip 0")
    # FL/OC: no certificate, no certified ranges
    assert certificate_rows({"controller_steps": 50, "mismatch_checked_steps": 0, "params_clipped_steps": 0,
                             "range_checked_steps": 0}) == []
    # LMI: its ranges, even when nothing left them
    lmi = dict(certificate_rows({"controller_steps": 50, "mismatch_checked_steps": 0, "params_clipped_steps": 0,
                                 "range_checked_steps": 50, "speed_clipped_steps": 0, "slip_clipped_steps": 0}))
    assert list(lmi) == ["parameters outside the certified ranges"] and lmi[next(iter(lmi))].startswith("0 of 50")


def test_evaluation_counts_the_certificate_from_the_topic() -> None:
    from fitorobot_msgs_py import ControllerDiagnostics
    from fitorobot_nav.nodes.evaluation_node import EvaluationNode, EvaluationParams
    from fitorobot_nav.runtime.api import make_transport

    bus = make_transport("inproc")
    ev = EvaluationNode(bus.create_node("evaluation"), EvaluationParams(), RobotParams())
    pub = bus.create_node("src").create_publisher(ControllerDiagnostics, "/controller/diagnostics")
    margins = [None, 0.01, -0.02, 0.0, -1e-12, -0.5]  # the first step has no previous prediction
    for k, mm in enumerate(margins):
        keys = ["params_clipped", "slip_clipped", "speed_clipped"] + ([] if mm is None else ["mismatch_margin"])
        vals = [float(k == 2), float(k == 2), 0.0] + ([] if mm is None else [mm])
        pub.publish(ControllerDiagnostics(controller="mpc", status="ok", params_clipped=k == 2, keys=keys, values=vals))
    bus.spin_until(0.01)
    c = ev.certificate()
    assert c["controller_steps"] == 6 and c["mismatch_checked_steps"] == 5
    assert c["mismatch_outside_W_steps"] == 2 and c["mismatch_inside_W_steps"] == 3  # -1e-12 is float noise
    assert c["params_clipped_steps"] == 1 and c["slip_clipped_steps"] == 1 and c["speed_clipped_steps"] == 0
    assert c["range_checked_steps"] == 6


def test_a_run_reports_its_certificate_and_a_broken_one_degrades_it() -> None:
    """End to end (oracle slip, labelled): the default MPC on the gravel circle with ground-truth
    localisation keeps the mismatch inside W in 100 of 101 steps (measured); the status follows the
    certificate's rule, for a 3 s run as for the whole one."""
    from fitorobot_nav.app.launch import RunOptions, run

    s = run(RunOptions(localization="ground-truth", slip_source="oracle")).summary
    c = s["certificate"]
    assert s["slip"]["source"] == "oracle"
    assert c["mismatch_checked_steps"] == c["controller_steps"] - 1 == 101
    assert c["mismatch_inside_W_fraction"] >= 0.97  # measured 100 of 101 (issue 25's W; main's: 98 of 101)
    assert c["slip_clipped_steps"] == 0  # the signed box covers the plant's slips
    # W is a bound identified with the fused localisation (issue 25): with ground truth the
    # stopping mode's last step left it by 0.3 % (theta 1.003 x W_stop, measured); the status says so
    from fitorobot_nav.reporting.health import certificate_reasons

    assert (s["status"] == "ok") == (not certificate_reasons(c)), s["status_reasons"]
    # a short run is judged by the same rule as a long one (issue 25): degraded only when its steps
    # outside W break the stated W (a bound: any; a coverage set: improbably many), never for being short
    short = run(RunOptions(localization="ground-truth", slip_source="oracle", duration=3.0)).summary
    tube_reasons = [r for r in short["status_reasons"] if "tube" in r]  # (a 3 s run also times out: its own reason)
    assert tube_reasons == certificate_reasons(short["certificate"]), short["status_reasons"]
