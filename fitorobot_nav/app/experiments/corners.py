"""Starts at the corners of the LMI performance region Psi (issue: LMI constraint claims).

Each of the 8 corners (+-psi_x, +-psi_y, +-psi_theta) is the initial tracking error of a
circle run on sand; the MPC, LMI, FL and OC closed loops are run from the same starts and
seed. Reported per run: peak |e_x|, |e_y|, |e_theta|, violations of the state box E,
commands beyond the track limit, PI effort saturation, and (LMI) the largest e'Pe.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.app.launch import RunOptions, load_config, run
from fitorobot_nav.core.control.lmi_design import LmiDesignParams


def corners(params: LmiDesignParams) -> list[tuple[float, float, float]]:
    px, py = params.psi
    pt = math.radians(params.psi_theta_deg)
    return [(sx * px, sy * py, st * pt) for sx, sy, st in itertools.product((-1, 1), repeat=3)]


def _lmi_params(cfg: Any) -> LmiDesignParams:
    params = cfg.controller_config("lmi").params
    if not isinstance(params, LmiDesignParams):
        raise TypeError(f"the lmi controller's parameters are {type(params).__name__}, not LmiDesignParams")
    return params


def corner_run(task: tuple[Any, ...]) -> dict[str, Any]:
    """One start (top-level: runs in a worker process): (controller, initial error, seed, profile)."""
    c, e0, seed, profile = task
    cfg = load_config(None, profile)
    params = _lmi_params(cfg)
    e_box = (params.e_max[0], params.e_max[1], params.e_theta_max_deg)
    r = run(RunOptions(scenario="circle", controller=c, terrain="sand", seed=seed, initial_error=e0,
                       localization="ground-truth"), cfg=cfg)
    t = r.table
    peak = (float(np.max(np.abs(t["e_x"]))), float(np.max(np.abs(t["e_y"]))), float(np.degrees(np.max(np.abs(t["e_th"])))))
    return {
        "controller": c, "initial_error": [e0[0], e0[1], math.degrees(e0[2])],
        "peak_abs_ex_m": peak[0], "peak_abs_ey_m": peak[1], "peak_abs_eth_deg": peak[2],
        "inside_E": bool(all(p <= b for p, b in zip(peak, e_box))),
        "command_saturations": r.summary["constraints"]["input_violations"],
        "track_saturated_steps": r.summary["track_saturated_steps"],
        "lyapunov_level_max": r.summary["controller_diagnostics_max"].get("lyapunov_level"),
    }


def main(out_dir: Path, seed: int = 0, quiet: bool = False, controllers: tuple[str, ...] = ("mpc", "lmi", "fl", "oc"),
         jobs: int | None = None, profile: str | None = None) -> int:
    from fitorobot_nav.app.experiments.parallel import run_tasks

    params = _lmi_params(load_config(None, profile))
    e_box = (params.e_max[0], params.e_max[1], params.e_theta_max_deg)
    tasks = [(c, e0, seed, profile) for e0 in corners(params) for c in controllers]
    rows: list[dict[str, Any]] = run_tasks(corner_run, tasks, jobs=jobs, desc="corners", quiet=quiet)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps({"scenario": "circle", "terrain": "sand", "seed": seed,
                                                      "state_box_E": e_box, "runs": rows}, indent=2) + "\n")
    lines = ["# Starts at the corners of the performance region Psi (circle, sand)", "",
             f"Psi = +-{params.psi[0]} m, +-{params.psi[1]} m, +-{params.psi_theta_deg} deg; "
             f"E = +-{e_box[0]} m, +-{e_box[1]} m, +-{e_box[2]} deg; seed {seed}.", "",
             "| controller | start e_x, e_y, e_th | peak abs e_x m | peak abs e_y m | peak abs e_th deg | inside E | command sat. | PI sat. steps | max e'Pe |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r_ in rows:
        lv = r_["lyapunov_level_max"]
        lines.append(f"| {r_['controller']} | {r_['initial_error'][0]:+.2f}, {r_['initial_error'][1]:+.2f}, {r_['initial_error'][2]:+.1f} | "
                     f"{r_['peak_abs_ex_m']:.3f} | {r_['peak_abs_ey_m']:.3f} | {r_['peak_abs_eth_deg']:.2f} | {r_['inside_E']} | "
                     f"{r_['command_saturations']} | {r_['track_saturated_steps']} | {'' if lv is None else format(lv, '.3f')} |")
    for c in controllers:
        sel = [r_ for r_ in rows if r_["controller"] == c]
        lines.append(f"\n{c}: all inside E: {all(r_['inside_E'] for r_ in sel)}; worst peaks "
                     f"{max(r_['peak_abs_ex_m'] for r_ in sel):.3f} m / {max(r_['peak_abs_ey_m'] for r_ in sel):.3f} m / "
                     f"{max(r_['peak_abs_eth_deg'] for r_ in sel):.2f} deg; command saturations "
                     f"{sum(r_['command_saturations'] for r_ in sel)}; PI saturated steps {sum(r_['track_saturated_steps'] for r_ in sel)}")
    (out_dir / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0
