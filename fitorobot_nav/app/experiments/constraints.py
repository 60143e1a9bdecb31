"""`experiment constraints`: where the constraints bind (Chapter 5's guarantee).

Circle on sand (12 % slip), ground-truth localisation, every registered controller from
the same 8 starts (the corners of the LMI performance region Psi: +-0.2 m, +-0.2 m,
+-8 deg) and the same seed, with the track-speed limit lowered to ``V_MAX`` = 0.85 m/s:
the circle's outer track needs 0.6 / (1 - 0.12) = 0.68 m/s in steady state, so a
0.2 m start error drives FL, OC and the LMI into the limit (at 1.0 m/s none of them
reached it). The MPC and LMI designs are redone for this limit and sand: the MPC for the
circle's reference range [0.45, 0.62] m/s, slip up to 15 %, nominal slip 12 %, N = 6 and
a softer local gain (R = 10 I) so that Assumption 4 holds; the LMI on the trajectory's
box with slip up to 15 %.

Reported per run: peak |e|, command saturations (the controller asked beyond the limit
and was scaled), PI effort saturation steps, state violations of E = (+-0.5 m, +-0.5 m,
+-20 deg), and the largest e'Pe with the MPC's terminal-cost P (one P for all rows).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.control.registry import ControllerSection, controller_names

V_MAX = 0.85
DURATION_S = 20.0
PSI = (0.2, 0.2, 8.0)  # m, m, deg: the LMI's performance region (lmi_controller.psi)
# The experiment is about the constraint geometry at a lowered limit: with the dynamic plant's
# W (a 99th percentile, w_theta 2.55 deg) the tube design's terminal set is empty at 0.85 m/s, and
# the parameter-dependent LMI design on this box is not certified ('optimal_inaccurate'). So both
# keep the designs this experiment had before issue 15: the kinematic plant's W and the book's
# common Lyapunov function (labelled in results.md).
MPC_OVERRIDES = {"v_ref_range": (0.45, 0.62), "slip_range": (0.0, 0.15), "nominal_slip": (0.12, 0.12),
                 "horizon": 6, "r_lqr": (10.0, 10.0), "w_max": (0.019, 0.0055, 0.76)}
LMI_OVERRIDES = {"gamma_box": "trajectory", "slip_range": (0.0, 0.15), "lyapunov": "common"}


def constrained_config(profile: str | None = None) -> Any:
    from fitorobot_nav.app.launch import load_config

    cfg = load_config(None, profile)
    robot = dataclasses.replace(cfg.robot, v_max=V_MAX)
    ctrls = dict(cfg.controllers)
    mpc = ctrls["mpc_controller"]
    ctrls["mpc_controller"] = ControllerSection(dataclasses.replace(mpc.params, **MPC_OVERRIDES), mpc.explicit)  # type: ignore[type-var]
    lmi = ctrls["lmi_controller"]
    ctrls["lmi_controller"] = ControllerSection(dataclasses.replace(lmi.params, **LMI_OVERRIDES), lmi.explicit)  # type: ignore[type-var]
    return dataclasses.replace(cfg, robot=robot, controllers=ctrls)


def _terminal_p(cfg: Any) -> np.ndarray | None:
    """The MPC's terminal-cost P for this limit, or None when the tube design has none here (the
    MPC's own runs then fail with the design's reason, which is a result; e'Pe is not reported)."""
    from fitorobot_nav.app.launch import cache_dir
    from fitorobot_nav.core.control import registry
    from fitorobot_nav.core.control.tube_design import TubeDesignError

    try:
        return np.asarray(registry.prepare("mpc", cfg.controller_config("mpc"), None, cache_dir()).p_terminal)
    except TubeDesignError:
        return None


def _epe(v: float | None) -> str:
    return "n/a (no MPC design)" if v is None else f"{v:.3f}"


def _markdown(rows: list[dict[str, Any]], ctrls: tuple[str, ...], seed: int) -> str:
    """results.md: every run, then the worst case per controller."""
    lines = ["# Where the constraints bind (circle, sand, track limit "
             f"{V_MAX} m/s)", "",
             f"Starts at the 8 corners of Psi (+-{PSI[0]} m, +-{PSI[1]} m, +-{PSI[2]} deg), {DURATION_S} s, seed {seed}, "
             "ground-truth localisation. e'Pe with the MPC's terminal-cost P for every controller. The MPC is designed "
             "with the kinematic plant's W (0.019 m, 0.0055 m, 0.76 deg; the dynamic plant's empties its terminal set "
             "at this limit) and the LMI with the common Lyapunov function (the parameter-dependent one is not "
             "certified on this box).", "",
             "| controller | start e_x, e_y, e_th | peak abs e_x m | peak abs e_y m | peak abs e_th deg | input sat. | PI sat. steps | state viol. | max e'Pe |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r_ in rows:
        s0 = r_["initial_error"]
        if "error" in r_:
            lines.append(f"| {r_['controller']} | {s0[0]:+.2f}, {s0[1]:+.2f}, {s0[2]:+.1f} | failed: {r_['error'][:80]} ||||||| ")
            continue
        lines.append(f"| {r_['controller']} | {s0[0]:+.2f}, {s0[1]:+.2f}, {s0[2]:+.1f} | {r_['peak_abs_ex_m']:.3f} | "
                     f"{r_['peak_abs_ey_m']:.3f} | {r_['peak_abs_eth_deg']:.2f} | {r_['input_saturations']} | "
                     f"{r_['track_saturated_steps']} | {r_['state_violations']} | {_epe(r_['max_ePe'])} |")
    lines += ["", "| controller | runs | worst peak e_x / e_y / e_th | input saturations | PI sat. steps | state violations | max e'Pe |",
              "|---|---|---|---|---|---|---|"]
    for c in ctrls:
        sel = [r_ for r_ in rows if r_["controller"] == c and "error" not in r_]
        if not sel:
            lines.append(f"| {c} | 0 | failed | | | | |")
            continue
        lines.append(f"| {c} | {len(sel)} | {max(r_['peak_abs_ex_m'] for r_ in sel):.3f} / {max(r_['peak_abs_ey_m'] for r_ in sel):.3f} / "
                     f"{max(r_['peak_abs_eth_deg'] for r_ in sel):.2f} | {sum(r_['input_saturations'] for r_ in sel)} | "
                     f"{sum(r_['track_saturated_steps'] for r_ in sel)} | {sum(r_['state_violations'] for r_ in sel)} | "
                     f"{_epe(None if sel[0]['max_ePe'] is None else max(r_['max_ePe'] for r_ in sel))} |")
    return "\n".join(lines) + "\n"


def main(out_dir: Path, seed: int = 0, quiet: bool = False, controllers: tuple[str, ...] | None = None,
         profile: str | None = None) -> int:
    from tqdm import tqdm

    from fitorobot_nav.app.launch import RunOptions, run

    cfg = constrained_config(profile)
    ctrls = tuple(controllers or controller_names())
    p_mat = _terminal_p(cfg)
    starts = [(sx * PSI[0], sy * PSI[1], st * math.radians(PSI[2])) for sx, sy, st in itertools.product((-1, 1), repeat=3)]
    rows: list[dict[str, Any]] = []
    for e0, c in tqdm([(e0, c) for e0 in starts for c in ctrls], desc="constraints", disable=quiet or None):
        try:
            r = run(RunOptions(scenario="circle", controller=c, terrain="sand", seed=seed, initial_error=e0,
                               localization="ground-truth", duration=DURATION_S), cfg=cfg)
        except Exception as exc:  # a controller that cannot be built for this limit is a result
            rows.append({"controller": c, "initial_error": [e0[0], e0[1], math.degrees(e0[2])], "error": str(exc)})
            continue
        t = r.table
        e = np.stack([t["e_x"], t["e_y"], t["e_th"]], axis=1)
        rows.append({
            "controller": c, "initial_error": [e0[0], e0[1], math.degrees(e0[2])],
            "peak_abs_ex_m": float(np.max(np.abs(e[:, 0]))), "peak_abs_ey_m": float(np.max(np.abs(e[:, 1]))),
            "peak_abs_eth_deg": float(np.degrees(np.max(np.abs(e[:, 2])))),
            "input_saturations": int(r.summary["constraints"]["input_violations"]),
            "track_saturated_steps": int(r.summary["track_saturated_steps"]),
            "state_violations": int(r.summary["constraints"]["state_violations"]),
            "max_ePe": None if p_mat is None else float(np.max(np.einsum("ki,ij,kj->k", e, p_mat, e))),
            "controller_status": r.summary["controller_status"],
        })
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps({"v_max": V_MAX, "duration_s": DURATION_S, "seed": seed,
                                                      "mpc_overrides": MPC_OVERRIDES, "runs": rows}, indent=1) + "\n")
    md = _markdown(rows, ctrls, seed)
    (out_dir / "results.md").write_text(md)
    print(md)  # the command prints the final folder (out_dir is its temporary copy)
    return 0
