"""`fitorobot-nav design tube-mpc`: the offline tube-MPC design -> design.json + figures."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.registry import ControllerConfig
from fitorobot_nav.core.control.tube_design import TubeDesign, TubeDesignError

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
    res["figures"] = [p.name for p in plot_tube_design(design, out_dir)]  # beside design.json
    (out_dir / DESIGN_JSON).write_text(json.dumps(res, indent=1, default=float) + "\n")
    return res
