"""Tests of the LMI controller: synthesis (4.40), scheduling (4.8)-(4.10), online step."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import count_colour
from hypothesis import given, settings
from hypothesis import strategies as st

from fitorobot_nav.app.experiments.design_lmi import load_config, run_design
from fitorobot_nav.core.control import lmi_design
from fitorobot_nav.core.control.base import (
    Controller,
    ControllerContext,
    ReferenceState,
    SlipEstimate,
)
from fitorobot_nav.core.control.lmi import (
    LmiController,
    make_lmi_controller,
    weights_closed_form,
    weights_lp,
)
from fitorobot_nav.core.control.lmi_design import (
    FAMILIES,
    LmiDesign,
    LmiDesignParams,
    box_from_params,
    box_from_trajectory,
    load_or_synthesize,
    params_from_mapping,
    solve_lmi_design,
)
from fitorobot_nav.core.models import (
    ParameterBox,
    RobotParams,
    discrete_error_matrices,
    error_step_exact,
    tracks_from_virtual,
)

ROOT = Path(__file__).resolve().parents[1]
ROBOT = RobotParams()


# the book's form: slips in [0, 0.25], one common S (4.19), the three states of (2.27) (the signed
# box with the parameter-dependent S is tested in test_signed_slip.py, the default's integral state
# in test_mpc_cert.py)
BOOK_FORM = LmiDesignParams(slip_range=(0.0, 0.25), lyapunov="common", integral="none", psi=(0.2, 0.2))


@pytest.fixture(scope="module")
def design(tmp_path_factory: pytest.TempPathFactory) -> LmiDesign:
    return load_or_synthesize(BOOK_FORM, cache_dir=tmp_path_factory.mktemp("lmi_cache"))


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory, design: LmiDesign) -> Path:
    d = tmp_path_factory.mktemp("lmi_cache2")
    design.save(lmi_design.artefact_path(d, design.input_hash))
    return d


def _unit(v: list[float]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    n = np.linalg.norm(a)
    return a / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


gamma_t = st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4)
direction = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


def _gamma(box: ParameterBox, t: list[float]) -> np.ndarray:
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    return lo + np.asarray(t) * (hi - lo)


def _on_ellipsoid(design: LmiDesign, d: list[float], r: float) -> np.ndarray:
    z = _unit(d)
    return z * math.sqrt(r / float(z @ design.p @ z))  # e'Pe = r


# --------------------------------------------------------------------------- synthesis


def test_default_design_is_certified(design: LmiDesign) -> None:
    assert design.status == "optimal"
    assert design.solver == "CLARABEL"
    assert math.isfinite(design.mu) and design.mu > 0
    assert set(design.min_eigenvalues) == {"S_positive", *FAMILIES}
    for name, lam in design.min_eigenvalues.items():
        assert lam >= 0.0, (name, lam)  # imposed with a 1e-7 margin, verified afterwards
    assert np.all(np.linalg.eigvalsh(design.p) > 0)
    assert design.gains.shape == (16, 2, 3)


def test_default_design_geometry(design: LmiDesign) -> None:
    p = design.params
    ext = design.extents()
    assert np.all(ext <= p.e_box * (1 + 1e-6))  # (4.36)
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sth in (-1, 1):
                v = np.array([sx, sy, sth]) * p.psi_box
                assert v @ design.p @ v <= 1 + 1e-6  # (4.37)


def test_vertex_lmis_recomputed_independently(design: LmiDesign) -> None:
    """(4.18) at every vertex, written directly in K and P (not via the Schur form)."""
    q, r, mu = design.q_l, design.r_l, design.mu
    for j, g in enumerate(design.box.vertices()):
        a, b_d = discrete_error_matrices(g, design.ts, design.b)
        acl = a + b_d @ design.gains[j]
        m = acl.T @ (mu * design.p) @ acl - mu * design.p + q + design.gains[j].T @ r @ design.gains[j]
        assert np.linalg.eigvalsh(m).max() <= 1e-6 * mu


def test_gain_signs_match_error_model(design: LmiDesign) -> None:
    """u_1 = v^rf - v^sl: a robot behind the reference (e_x > 0) must speed up."""
    assert np.all(design.gains[:, 0, 0] < 0)
    ctrl = LmiController(design)
    ref = ReferenceState(t=0, x=0, y=0, theta=0, v_r=0.5, v_l=0.5)
    out = ctrl.step(np.array([0.2, 0.0, 0.0]), ref, SlipEstimate(0.1, 0.1))
    assert out.v_r + out.v_l > 1.0
    # a reference to the left (e_y > 0) must make the robot turn left: v_r > v_l
    out = ctrl.step(np.array([0.0, 0.2, 0.0]), ref, SlipEstimate(0.1, 0.1))
    assert out.v_r > out.v_l


# --------------------------------------------------------------------------- properties


@settings(max_examples=150, deadline=None)
@given(t=gamma_t, d=direction, r=st.floats(0.0, 1.0))
def test_decrease_and_input_bound_inside_box(design: LmiDesign, t: list[float], d: list[float], r: float) -> None:
    g = _gamma(design.box, t)
    ctrl = LmiController(design)
    k = ctrl.gain(g)
    a, b_d = discrete_error_matrices(g, design.ts, design.b)
    acl = a + b_d @ k
    mu, p = design.mu, design.p
    # (4.41) as a matrix inequality, hence for every e
    m = acl.T @ (mu * p) @ acl - mu * p + design.q_l + k.T @ design.r_l @ k
    assert np.linalg.eigvalsh(m).max() <= 1e-6 * mu
    # (4.44): tracks within v_max for e in the ellipsoid
    e = _on_ellipsoid(design, d, r)
    tracks = tracks_from_virtual(k @ e, g, design.b)
    assert np.all(tracks <= design.v_max + 1e-9)
    # invariance: the next error stays in the ellipsoid
    e1 = acl @ e
    assert e1 @ p @ e1 <= max(r, 1e-12) * (1 + 1e-9)


@settings(max_examples=60, deadline=None)
@given(t=gamma_t, d=direction)
def test_lp_weights_also_keep_input_bound(design: LmiDesign, t: list[float], d: list[float]) -> None:
    g = _gamma(design.box, t)
    w = weights_lp(design.box, g)
    k = np.tensordot(w, design.gains, axes=1)
    e = _on_ellipsoid(design, d, 1.0)
    assert np.all(tracks_from_virtual(k @ e, g, design.b) <= design.v_max + 1e-7)


@settings(max_examples=100, deadline=None)
@given(t=gamma_t)
def test_weights_are_convex_and_reproduce_a(design: LmiDesign, t: list[float]) -> None:
    box = design.box
    g = _gamma(box, t)
    verts = box.vertices()
    a_v = np.array([discrete_error_matrices(v, design.ts, design.b)[0] for v in verts])
    a_g = discrete_error_matrices(g, design.ts, design.b)[0]
    for w in (weights_closed_form(box, g), weights_lp(box, g)):
        assert w.shape == (16,)
        assert np.all(w >= 0.0)
        assert abs(w.sum() - 1.0) <= 1e-9
        np.testing.assert_allclose(np.tensordot(w, a_v, axes=1), a_g, atol=1e-8)  # (4.10)
        np.testing.assert_allclose(w @ verts, g, atol=1e-8)  # gamma reproduced too
    np.testing.assert_allclose(weights_closed_form(box, g), box.multilinear_weights(g), atol=1e-14)


def test_closed_loop_from_psi_corners_stays_in_ellipsoid(design: LmiDesign) -> None:
    """Linear model (2.26) with K(gamma), gamma varying randomly every step."""
    rng = np.random.default_rng(7)
    ctrl = LmiController(design)
    p = design.p
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sth in (-1, 1):
                e = np.array([sx, sy, sth]) * design.params.psi_box
                level = float(e @ p @ e)
                assert level <= 1 + 1e-6
                for _ in range(150):
                    g = rng.uniform(design.box.lo, design.box.hi)
                    a, b_d = discrete_error_matrices(g, design.ts, design.b)
                    e = a @ e + b_d @ (ctrl.gain(g) @ e)
                    new = float(e @ p @ e)
                    assert new <= level * (1 + 1e-9) and new <= 1 + 1e-6
                    level = new
                assert level < 0.2  # and it converges


def test_nonlinear_circle_tracking_converges(design: LmiDesign) -> None:
    """The exact error dynamics (2.10) on the book's circle (0.6 / 0.5 m/s), 10 % slip."""
    ctrl = LmiController(design)
    ref = ReferenceState(t=0, x=0, y=0, theta=0, v_r=0.6, v_l=0.5)
    slip = SlipEstimate(0.1, 0.1)
    e = np.array([0.15, -0.15, math.radians(6)])
    for _ in range(200):
        out = ctrl.step(e, ref, slip)
        e = error_step_exact(e, (out.v_r, out.v_l), (0.6, 0.5), (0.1, 0.1), design.ts, ROBOT)
        assert out.diagnostics["lyapunov_level"] <= 1.0
    assert np.linalg.norm(e) < 0.02


# --------------------------------------------------------------------------- online step


def test_step_diagnostics_and_clipping(design: LmiDesign) -> None:
    ctrl = LmiController(design)
    assert isinstance(ctrl, Controller) and ctrl.name == "lmi"
    inside = ctrl.step(np.zeros(3), ReferenceState(0, 0, 0, 0, 0.5, 0.4), SlipEstimate(0.1, 0.05))
    assert inside.status == "ok" and inside.diagnostics["params_clipped"] == 0.0
    assert {f"w{j}" for j in range(16)} <= set(inside.detail)
    assert abs(sum(inside.detail[f"w{j}"] for j in range(16)) - 1) < 1e-12
    # zero error: the tracks compensate the slip exactly, v_j = v_j^rf / (1 - i_j) (2.24)-(2.25)
    assert inside.v_r == pytest.approx(0.5 / 0.9) and inside.v_l == pytest.approx(0.4 / 0.95)
    out = ctrl.step(np.zeros(3), ReferenceState(0, 0, 0, 0, 1.0, 0.4), SlipEstimate(0.4, 0.1))
    assert out.diagnostics["params_clipped"] == 1.0
    assert "params_clipped" in out.status


def test_saturation_is_flagged(design: LmiDesign) -> None:
    ctrl = LmiController(design)
    out = ctrl.step(np.array([3.0, 0.0, 0.0]), ReferenceState(0, 0, 0, 0, 0.6, 0.6), SlipEstimate(0.2, 0.2))
    assert out.saturated and "saturated" in out.status and "outside_ellipsoid" in out.status
    assert max(abs(out.v_r), abs(out.v_l)) <= design.v_max + 1e-12
    assert out.diagnostics["margin_v_r"] < 0


def test_lp_controller_and_factory(design: LmiDesign) -> None:
    ctx = ControllerContext(robot=ROBOT, ts=design.ts, options={"design": design, "weights": "lp"})
    ctrl = make_lmi_controller(ctx)
    out = ctrl.step(np.array([0.1, 0.05, 0.02]), ReferenceState(0, 0, 0, 0, 0.3, 0.25), SlipEstimate(0.1, 0.2))
    assert out.status == "ok"
    with pytest.raises(ValueError):
        make_lmi_controller(ControllerContext(robot=ROBOT, ts=0.2, options={"design": design}))


# --------------------------------------------------------------------------- artefacts


def test_json_round_trip(design: LmiDesign, tmp_path: Path) -> None:
    design.save(tmp_path / "d.json")
    back = LmiDesign.load(tmp_path / "d.json")
    np.testing.assert_array_equal(back.gains, design.gains)
    np.testing.assert_array_equal(back.p, design.p)
    assert back.params == design.params and back.box == design.box and back.input_hash == design.input_hash


def test_cache_reuse_and_invalidation(design: LmiDesign, cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[LmiDesignParams] = []
    real = lmi_design.synthesize_lmi

    def counting(params, box=None, robot=None):  # type: ignore[no-untyped-def]
        calls.append(params)
        return real(params, box, robot)

    monkeypatch.setattr(lmi_design, "synthesize_lmi", counting)
    again = load_or_synthesize(BOOK_FORM, cache_dir=cache_dir)
    assert calls == [] and again.input_hash == design.input_hash
    changed = dataclasses.replace(BOOK_FORM, r_l=(5.0, 5.0))
    d2 = load_or_synthesize(changed, cache_dir=cache_dir)
    assert len(calls) == 1 and d2.input_hash != design.input_hash
    load_or_synthesize(changed, cache_dir=cache_dir)
    assert len(calls) == 1  # now cached too


def test_box_from_trajectory() -> None:
    box = box_from_trajectory([0.6, 0.6, 0.55], [0.5, 0.45], (0.0, 0.25))
    assert box.lo == (0.55, 0.45, 0.0, 0.0)
    assert box.hi == (0.6, 0.5, 0.25, 0.25)
    with pytest.raises(ValueError):
        box_from_trajectory([], [0.5], (0, 0.2))


# --------------------------------------------------------------------------- infeasibility


def test_table_4_1_literal_is_infeasible_and_diagnosed() -> None:
    """The book's Section 4.4 box (v^rf in [0.1, 1.4]) with Table 4.1's Psi."""
    params = dataclasses.replace(BOOK_FORM, v_ref_range=(0.1, 1.4), psi=(0.25, 0.25), psi_theta_deg=10.0)
    out = solve_lmi_design(params)
    assert out.design is None and out.status == "infeasible"
    rep = out.infeasibility
    assert rep is not None and rep.feasibility_status == "infeasible"
    assert "psi_4_39" in rep.culprits and "stability_4_19" in rep.culprits
    assert rep.psi_scale_max is not None and 0.0 < rep.psi_scale_max < 0.2
    # just inside the reported scale the minimisation is certified optimal (at the
    # boundary itself mu blows up and Clarabel reports optimal_inaccurate, rejected)
    p = 0.9 * rep.psi_scale_max
    ok = solve_lmi_design(dataclasses.replace(BOOK_FORM, v_ref_range=(0.1, 1.4), psi=(0.25 * p, 0.25 * p),
                                              psi_theta_deg=10.0 * p), diagnose=False)
    assert ok.status == "optimal"


def test_run_design_writes_artefacts(tmp_path: Path) -> None:
    cfg = {"lmi_controller": load_config(ROOT / "config" / "default.yaml")["lmi_controller"]}
    assert params_from_mapping(cfg) == LmiDesignParams()  # the YAML mirrors the defaults
    res = run_design(cfg, tmp_path / "out")
    on_disk = json.loads((tmp_path / "out" / "design.json").read_text())
    assert on_disk["status"] == res["status"] == "optimal"
    assert on_disk["psi_inside"] and on_disk["state_constraints_ok"]
    # the ellipsoid (tab:blue wireframe) and the boxes Psi (tab:green) and E (tab:red) are drawn
    png = tmp_path / "out" / "lmi_ellipsoid.png"
    for colour in ((0.12, 0.47, 0.71), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16)):
        assert count_colour(png, colour) > 100, colour
    bad = run_design({"psi": [0.45, 0.45], "psi_theta_deg": 18.0, "lyapunov": "common", "slip_range": [0.0, 0.25],
                      "integral": "none"},
                     tmp_path / "bad")
    assert bad["status"] == "infeasible" and not bad["psi_inside"]
    assert bad["infeasibility"]["culprits"] and bad["infeasibility"]["geometric_psi_in_e"] is False


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        params_from_mapping({"lmi_controller": {"ros__parameters": {"ts": -1.0}}})
    with pytest.raises(ValueError):
        params_from_mapping({"nonsense": 1})
    with pytest.raises(ValueError):
        params_from_mapping({"input_bound": "whatever"})
    assert box_from_params(LmiDesignParams()).hi == (0.6, 0.6, 0.25, 0.25)


def test_lp_failure_falls_back_to_the_closed_form_and_says_so(monkeypatch, design: LmiDesign) -> None:
    import fitorobot_nav.core.control.lmi as lmi_mod

    ctrl = lmi_mod.LmiController(design, weights="lp")

    def broken(*args, **kwargs):
        raise RuntimeError("LP (4.10) failed: simulated")

    monkeypatch.setattr(lmi_mod, "weights_lp", broken)
    ref = ReferenceState(0.0, 0.0, 0.0, 0.0, 0.5, 0.4)
    out = ctrl.step(np.array([0.05, -0.02, 0.01]), ref, SlipEstimate(0.1, 0.1))
    assert "lp_failed_closed_form_used" in out.status and ctrl.lp_failures == 1
    ref_ctrl = lmi_mod.LmiController(design)  # closed form: the same command
    same = ref_ctrl.step(np.array([0.05, -0.02, 0.01]), ref, SlipEstimate(0.1, 0.1))
    assert (out.v_r, out.v_l) == pytest.approx((same.v_r, same.v_l))


def test_infeasible_design_stops_the_cli_with_the_diagnosis(tmp_path, capsys) -> None:
    from fitorobot_nav.app.cli import main

    cfg = tmp_path / "c.yaml"
    # the book's common-S form: its diagnosis is quick (the default's 256-pair problem takes ~4 s a solve)
    cfg.write_text("lmi_controller: {ros__parameters: {psi: [0.45, 0.45], psi_theta_deg: 18.0, lyapunov: common, "
                   "slip_range: [0.0, 0.25], integral: none}}\n")
    assert main(["run", "--controller", "lmi", "--config", str(cfg), "--duration", "2", "--quiet",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "status 'infeasible'" in err and "psi_4_39" in err and "largest feasible Psi scaling" in err
