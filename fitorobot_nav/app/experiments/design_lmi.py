"""Experiment: offline design of the LMI controller (4.40) -> design.json + figure.

CLI (wired by the lead): ``fitorobot-nav design lmi [--config PATH] [--out DIR]``,
with `the `lmi_controller` section of `config/default.yaml`` = ``lmi_controller: {ros__parameters: {...LmiDesignParams...}}``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fitorobot_nav.core.control.lmi_design import (
    LmiDesign,
    LmiDesignError,
    LmiSolveOutcome,
    box_from_params,
    load_or_synthesize,
    params_from_mapping,
    problem_data,
    solve_lmi_design,
)
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.params import to_mapping

DESIGN_JSON = "design.json"
FIGURE_PNG = "lmi_ellipsoid.png"


def load_config(path: Path | None) -> dict[str, Any]:
    """The YAML mapping of ``path`` (ROS 2 layout accepted by :func:`run_design`); {} for None."""
    if path is None:
        return {}
    data = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    return data


def design_checks(design: LmiDesign, tol: float = 1e-6) -> dict[str, Any]:
    """Geometric checks of a design, independent of the solver's report."""
    params = design.params
    data = problem_data(params, design.box, RobotParams(b=design.b, v_max=design.v_max))
    ss = design.s_stack()  # S_j per vertex (the common S repeated for the book's form)
    psi_levels = [float(v @ np.linalg.solve(sj, v)) for v in data.psi_vertices for sj in ss]  # (4.37)
    extents = design.extents()  # (4.35)
    if design.s_vertices is None:
        input_ratio = max(
            max(math.sqrt(float(c @ design.gains[j] @ ss[j] @ design.gains[j].T @ c)) / eta
                for c, eta in ((data.c_r[j], data.eta_r[j]), (data.c_l[j], data.eta_l[j])))
            for j in range(16))  # (4.24)/(4.26): a*/eta
    else:  # slip-free rows with the one bound eta_pd on each vertex ellipsoid (docs/lmi.md)
        input_ratio = max(
            max(math.sqrt(float(c @ design.gains[j] @ ss[j] @ design.gains[j].T @ c)) / eta
                for c, eta in ((data.c_r0, data.eta_pd_r), (data.c_l0, data.eta_pd_l)))
            for j in range(16))
    lam, vec = design.ellipsoid_semi_axes()
    return {
        "psi_inside": bool(max(psi_levels) <= 1.0 + tol),
        "psi_max_level": max(psi_levels),
        "state_constraints_ok": bool(np.all(extents <= params.e_box * (1 + tol))),
        "ellipsoid_extents": {"e_x_m": float(extents[0]), "e_y_m": float(extents[1]),
                              "e_theta_deg": math.degrees(float(extents[2])),
                              **({"z_m2": float(extents[3])} if extents.size == 4 else {})},
        "input_constraints_ok": bool(input_ratio <= 1.0 + tol),
        "input_max_ratio": float(input_ratio),
        "ellipsoid_semi_axes": {"lengths": lam.tolist(), "directions": vec.T.tolist()},
    }


def _feasible(status: str) -> bool:
    return status in ("optimal", "optimal_inaccurate")


def explain_infeasibility(inf: dict[str, Any]) -> dict[str, Any]:
    """The diagnosis in words. ``drop_one`` holds the solver status of (4.40) with one family
    left out, so "optimal" there means *feasible without that family*, which read beside a
    failed design looked like a contradiction; it is restated as ``feasible_without`` and a
    ``verdict`` says what failed."""
    drop = dict(inf.get("drop_one", {}))
    out = {k: v for k, v in inf.items() if k != "drop_one"}
    out.update(drop_one_solver_status=drop, feasible_without={fam: _feasible(st) for fam, st in drop.items()})
    culprits, pairs = list(inf.get("culprits", [])), [tuple(p) for p in inf.get("culprit_pairs", [])]
    if _feasible(str(inf.get("feasibility_status", ""))):
        text = (f"the LMIs are feasible without the objective (feasibility problem: {inf['feasibility_status']}): "
                f"the minimisation of mu failed (status {inf.get('status')}), not the constraints; "
                "a design at a slightly smaller Psi or E is certified")
    elif culprits and len(culprits) == len(drop):
        text = ("infeasible with every LMI family, feasible with any one of them left out: "
                "the families conflict jointly, none alone is to blame")
    elif culprits:
        text = f"infeasible; feasible when one of these families is left out: {', '.join(culprits)}"
    elif pairs:
        text = "infeasible; feasible only when a pair is left out: " + ", ".join("+".join(p) for p in pairs)
    else:
        text = "infeasible even with any one or two families left out"
    scale = inf.get("psi_scale_max")
    if scale is not None and scale < 1.0:
        text += f"; the largest feasible Psi scaling is {scale:.3g} x psi"
    if inf.get("geometric_psi_in_e") is False:
        text += "; Psi's corners do not even fit in the ellipsoid of E (a necessary condition)"
    out["verdict"] = text
    return out


def certified_ranges(design: LmiDesign) -> dict[str, Any]:
    """The reference-speed and signed-slip ranges the design is certified for (the box Gamma)."""
    lo, hi = design.box.lo, design.box.hi
    return {"v_r_ref_mps": [lo[0], hi[0]], "v_l_ref_mps": [lo[1], hi[1]],
            "slip_right": [lo[2], hi[2]], "slip_left": [lo[3], hi[3]],
            "lyapunov": design.params.lyapunov}


def certificate_data(design: LmiDesign) -> dict[str, Any]:
    """Everything needed to verify the LMI certificate without the code (issue 25): the 16 vertex
    models A_j and B_d of (2.27) (vertices in the order of box.vertices(): v_r, v_l, i_r, i_l),
    the gains K_j, the vertex Lyapunov matrices S_j (the common S repeated for the book's form),
    mu, Q_L, R_L and E; with ``integral: lateral`` all of them over the 4 states [e; z] (the
    augmented A_j of lmi_design.augment_integral). The decrease condition at every vertex pair (i, j):
    (A_i + B K_i)' S_j^-1 (A_i + B K_i) - S_i^-1 + (Q + K_i' R K_i) / mu <= 0."""
    from fitorobot_nav.core.control.lmi_design import problem_data

    data = problem_data(design.params, design.box, RobotParams(b=design.b, v_max=design.params.v_max))
    return {"A_vertices": data.a.tolist(), "B_d": data.b_d.tolist(), "gains": design.gains.tolist(),
            "S_vertices": design.s_stack().tolist(), "mu": design.mu, "Q": design.q_l.tolist(),
            "R": design.r_l.tolist(), "E_half_widths": design.params.e_box.tolist(),
            "vertices": design.box.vertices().tolist(), "lyapunov": design.params.lyapunov,
            "integral": design.params.integral}


def run_design(config: Mapping[str, Any] | None, out_dir: Path, cache_dir: Path | None = None) -> dict[str, Any]:
    """Solve (4.40) for ``config`` (ROS 2 layout or bare fields), write design.json and the figure."""
    from fitorobot_nav.reporting.lmi_plots import plot_lmi_design

    params = params_from_mapping(config)
    robot = RobotParams(v_max=params.v_max)
    box = box_from_params(params)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    outcome: LmiSolveOutcome
    import time

    t0 = time.perf_counter()
    if cache_dir is not None:
        try:
            design = load_or_synthesize(params, box, robot, Path(cache_dir))
            outcome = LmiSolveOutcome(status=design.status, design=design, infeasibility=None,
                                      solve_time_s=design.solve_time_s)
        except LmiDesignError as err:
            outcome = err.outcome
    else:
        outcome = solve_lmi_design(params, box, robot, diagnose=True)
    wall = time.perf_counter() - t0
    result: dict[str, Any] = {
        "status": outcome.status,
        "solver": "CLARABEL",
        "solve_time_s": outcome.solve_time_s,  # of the solve that made the design (a cached one: the original's)
        "wall_time_s": wall,
        "cached": bool(cache_dir is not None and outcome.design is not None and wall < 0.5 * outcome.solve_time_s),
        "params": to_mapping(params),
        "box": {"lo": list(box.lo), "hi": list(box.hi),
                "order": ["v_r_rf", "v_l_rf", "i_r", "i_l"]},
    }
    if outcome.design is not None:
        d = outcome.design
        result.update({
            # the ranges the certificate covers: the box Gamma (reference track speeds, signed slips)
            "certified": certified_ranges(d),
            "mu": d.mu,
            "min_eigenvalues": dict(d.min_eigenvalues),
            "eta": {"right": d.eta_r, "left": d.eta_l},
            "gains": d.gains.tolist(),
            "P": d.p.tolist(),
            "input_hash": d.input_hash,
        })
        result.update(design_checks(d))
        result["certificate_data"] = certificate_data(d)
        # the name within the design folder: out_dir is a temporary folder until the command commits it
        result["figure"] = plot_lmi_design(d, out_dir / FIGURE_PNG).name
    else:
        result.update({"mu": None, "min_eigenvalues": {}, "ellipsoid_semi_axes": None, "psi_inside": False,
                       "state_constraints_ok": False, "gains": None, "P": None})
        if outcome.infeasibility is not None:
            result["infeasibility"] = explain_infeasibility(outcome.infeasibility.to_json_dict())
    (out_dir / DESIGN_JSON).write_text(json.dumps(result, indent=1))
    return result


__all__ = ["DESIGN_JSON", "FIGURE_PNG", "certified_ranges", "design_checks", "load_config", "run_design"]
