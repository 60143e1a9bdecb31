"""`fitorobot-nav design tube-mpc`: the offline tube-MPC design -> design.json + figures."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.registry import ControllerConfig
from fitorobot_nav.core.control.tube_design import TubeDesign, TubeDesignError, b_matrix, input_rows

DESIGN_JSON = "design.json"
FIGURES = ("tube_reachable_tightening.png", "tube_terminal_set.png")


def summary(design: TubeDesign) -> dict[str, Any]:
    rep = dict(design.report)
    ts = rep["terminal_set"]
    prm = design.params
    return {
        "status": rep["status"],
        # the ranges the certificate covers: the A_v polytope's reference track speeds and the signed
        # slips of the input mapping (2.33); a run outside them counts params_clipped
        "certified": {"v_ref_mps": list(prm.v_ref_range), "slip": list(prm.slip_range),
                      "nominal_slip": list(prm.nominal_slip)},
        "N": design.horizon, "W_half_widths": rep["W_half_widths"],
        "spectral_radius": rep["spectral_radius"],
        "terminal_set": {k: ts[k] for k in ("iterations", "converged", "facets", "extent", "omega_minus_R_N_inradius")},
        "assumption_4": rep["assumption_4"], "timings": rep["timings"],
    }


def certificate_data(design: TubeDesign) -> dict[str, Any]:
    """Everything needed to verify the tube certificate without the code (issue 25): the vertex
    models A_v^j and B_d of (2.28), the vertex gains K_j, the terminal cost P = mu S^-1 with S,
    Q and R of its LMI (4.19), W (radians), E, the tightenings, the terminal set Omega (H e <= h)
    and Omega - R_N, and the stopping mode (K_s, its speed box, entry box, W_rest, steps)."""
    prm = design.params
    mu = float(design.report["terminal_cost"]["mu"])
    stop = design.report.get("stop_mode") or {}
    return {
        "conventions": "e(k+1) = A_v e + B_d u + w, u = [v^rf - v^sl, omega^rf - omega^sl]; vertices j = (v_r, v_l) "
                       "in {lo, hi}^2, v_r fastest; terminal LMI: (A_j + B_d K_j)' P (A_j + B_d K_j) - P + Q + "
                       "K_j' R K_j <= 0; Omega robustly invariant: H (A_j + B_d K_j) e + h_W(H) <= h on Omega",
        "A_vertices": design.a_vertices.tolist(), "B_d": b_matrix(prm.ts).tolist(),
        "K_vertices": design.k_vertices.tolist(), "P_terminal": np.asarray(design.p_terminal).tolist(),
        "S_terminal": (mu * np.linalg.inv(design.p_terminal)).tolist(), "mu": mu,
        "Q": np.diag(prm.q_lqr).tolist(), "R": np.diag(prm.r_lqr).tolist(),
        "W_half_widths": prm.w_box.tolist(), "W_rest_half_widths": prm.w_rest_box.tolist(),
        "W_coverage": prm.w_coverage, "E_half_widths": prm.e_box.tolist(),
        "input_rows": input_rows(design.b).tolist(), "input_set_U": design.report["input_set_U"],
        "e_tight": design.e_tight.tolist(), "u_tight": design.u_tight.tolist(),
        "terminal_set": {"H": design.terminal_h.tolist(), "h": design.terminal_hv.tolist(),
                         "h_minus_R_N": design.terminal_hv_tight.tolist()},
        "stop_mode": {"K_s": design.stop_gain.tolist(), "entry_half_widths": design.stop_entry.tolist(),
                      "speed_box": stop.get("speed_box"), "steps": prm.stop_steps, "alpha": stop.get("alpha")},
        "track_response": list(prm.track_response),
    }


def run_design(config: ControllerConfig, out_dir: Path, cache_dir: Path | None) -> dict[str, Any]:
    """Design (or reuse from the cache), write design.json and the figures; raises TubeDesignError."""
    from fitorobot_nav.reporting.mpc_plots import plot_tube_design

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for f in FIGURES:  # never leave a previous design's pictures beside a new design.json
        (out_dir / f).unlink(missing_ok=True)
    t0 = time.perf_counter()
    try:
        design = registry.prepare("mpc", config, None, cache_dir)
    except TubeDesignError as exc:
        (out_dir / DESIGN_JSON).write_text(json.dumps({"status": exc.report.get("status", "failed"), "error": str(exc),
                                                        "report": exc.report}, indent=1, default=float) + "\n")
        raise
    wall = time.perf_counter() - t0
    res: dict[str, Any] = {**summary(design), "wall_time_s": wall,
                           "cached": bool(cache_dir is not None and wall < 0.5 * design.report["timings"]["total_s"]),
                           "tightened_state_half_widths": design.e_tight.tolist(),
                           "input_tightening": design.u_tight.tolist(),
                           "terminal_set_facets": {"H": design.terminal_h.tolist(), "h": design.terminal_hv.tolist()},
                           "terminal_cost_P": np.asarray(design.p_terminal).tolist(),
                           "gains": {k: np.asarray(v).tolist() for k, v in design.gains.items()},
                           "report": design.report}
    res["certificate_data"] = certificate_data(design)
    res["figures"] = [p.name for p in plot_tube_design(design, out_dir)]  # beside design.json
    (out_dir / DESIGN_JSON).write_text(json.dumps(res, indent=1, default=float) + "\n")
    return res
