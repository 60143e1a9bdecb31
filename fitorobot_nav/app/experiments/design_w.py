"""`fitorobot-nav design tube-w`: identify the tube MPC's W as a bound (issue 25).

The residuals are the controller's own: each MPC step publishes the one-step mismatch
w(k) = e(k) - x_1(k-1) (``mismatch_x/y/t`` on /controller/diagnostics), the very quantity its
certificate checks against R_1 = W, with the configured prediction (the tracks' response
included) and the default localisation. Runs: every scenario x terrain x seed asked for, in
process, recorded by a tap node on the topic (no simulation truth is read).

W = margin x max |w| per component, over the steps the MPC itself predicted (the stopping mode's
steps while moving too; the steps predicted at rest give W_rest). The stated confidence is
distribution-free: for n exchangeable residuals a new one exceeds their maximum with probability
at most 1/(n + 1) (order statistics), before the margin. The bound is tried in the tube design
(configured E, U, N); the report says whether Assumption 4, the terminal set and the stopping
mode hold with it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.control.tube_design import MpcParams, TubeDesignError, design_tube_mpc
from fitorobot_nav.core.models import RobotParams

#: columns of :func:`controller_residuals`' array
COLUMNS = ("t", "w_x", "w_y", "w_theta", "from_stop", "from_rest")


def identify_bound(residuals: np.ndarray, margin: float) -> dict[str, Any]:
    """W = margin x max |w| per component of (n, 3) residuals, with the order-statistics confidence."""
    a = np.abs(np.asarray(residuals, dtype=float).reshape(-1, 3))
    n = int(a.shape[0])
    if n == 0:
        raise ValueError("no residuals to identify W from")
    mx = a.max(axis=0)
    return {"n": n, "max": mx.tolist(), "margin": margin, "bound": (margin * mx).tolist(),
            "p99": np.percentile(a, 99, axis=0).tolist(),
            "exceedance_probability_of_max_at_most": 1.0 / (n + 1)}


class _Tap:
    """Records the MPC's published one-step mismatch per step."""

    def __init__(self, node: Any) -> None:
        from fitorobot_msgs_py import ControllerDiagnostics

        self.rows: list[tuple[float, ...]] = []
        node.create_subscription(ControllerDiagnostics, "/controller/diagnostics", self._on)

    def _on(self, m: Any) -> None:
        from fitorobot_msgs_py import nanoseconds_from_time

        d = dict(zip(m.keys, m.values))
        if "mismatch_x" not in d:
            return
        self.rows.append((nanoseconds_from_time(m.header.stamp) * 1e-9, float(d["mismatch_x"]), float(d["mismatch_y"]),
                          float(d["mismatch_t"]), float(d.get("mismatch_from_stop", 0.0)), float(d.get("mismatch_from_rest", 0.0))))


def controller_residuals(cfg: Any, scenario: str, terrain: str, seed: int, transport: str = "inproc"
                         ) -> tuple[np.ndarray, dict[str, Any]]:
    """(n, 6) rows of COLUMNS from one MPC run, and the run's summary."""
    from fitorobot_nav.app.launch import RunOptions, run

    taps: list[_Tap] = []

    def factory(node: Any) -> _Tap:
        taps.append(_Tap(node))
        return taps[-1]

    r = run(RunOptions(scenario=scenario, controller="mpc", terrain=terrain, seed=seed), cfg=cfg,
            extra_nodes={"w_tap": factory})
    rows = np.array(taps[0].rows, dtype=float).reshape(-1, len(COLUMNS)) if taps else np.zeros((0, len(COLUMNS)))
    return rows, r.summary


def design_with(mpc: MpcParams, robot: RobotParams, w: Sequence[float], w_rest: Sequence[float] | None = None
                ) -> dict[str, Any]:
    """The tube design with W (and W_rest) [m, m, rad]: status and the margins that decide it."""
    kw: dict[str, Any] = {"w_max": (float(w[0]), float(w[1]), math.degrees(float(w[2])))}
    if w_rest is not None:
        kw["w_rest"] = (float(w_rest[0]), float(w_rest[1]), math.degrees(float(w_rest[2])))
    prm = dataclasses.replace(mpc, **kw)
    try:
        d = design_tube_mpc(prm, robot)
    except TubeDesignError as exc:
        return {"status": exc.report.get("status", "failed"), "error": str(exc),
                "assumption_4": exc.report.get("assumption_4"), "stop_mode": exc.report.get("stop_mode", {}).get("alpha")}
    rep = d.report
    return {"status": rep["status"], "assumption_4": rep["assumption_4"],
            "omega_minus_R_N_inradius": rep["terminal_set"]["omega_minus_R_N_inradius"],
            "stop_mode_alpha": rep.get("stop_mode", {}).get("alpha")}


def e_scale_needed(mpc: MpcParams, robot: RobotParams, w: Sequence[float], w_rest: Sequence[float] | None,
                   hi: float = 4.0, tol: float = 0.02) -> float | None:
    """The smallest factor on E (e_max and e_theta_max together) at which the tube design is feasible
    with W (bisection; None if not even at ``hi``). 1.0: feasible at the configured E."""
    def ok(scale: float) -> bool:
        prm = dataclasses.replace(mpc, e_max=(mpc.e_max[0] * scale, mpc.e_max[1] * scale),
                                  e_theta_max_deg=mpc.e_theta_max_deg * scale)
        return design_with(prm, robot, w, w_rest)["status"] == "ok"

    if ok(1.0):
        return 1.0
    if not ok(hi):
        return None
    lo = 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def main(cfg: Any, out_dir: Path, scenarios: Sequence[str], terrains: Sequence[str], seeds: Sequence[int],
         margin: float, quiet: bool = False) -> dict[str, Any]:
    from tqdm import tqdm

    mpc = cfg.controller_config("mpc").params
    assert isinstance(mpc, MpcParams)
    runs: list[dict[str, Any]] = []
    parts: dict[str, list[np.ndarray]] = {"mpc": [], "stop": [], "rest": []}
    all_rows = []
    jobs = [(sc, te, s) for sc in scenarios for te in terrains for s in seeds]
    for sc, te, s in tqdm(jobs, desc="tube-w", disable=quiet or None):
        rows, summary = controller_residuals(cfg, sc, te, s)
        all_rows.append(rows)
        sel = {"rest": rows[:, 5] >= 0.5, "stop": (rows[:, 4] >= 0.5) & (rows[:, 5] < 0.5),
               "mpc": (rows[:, 4] < 0.5) & (rows[:, 5] < 0.5)}
        entry: dict[str, Any] = {"scenario": sc, "terrain": te, "seed": s, "steps": int(len(rows)),
                                 "inside_configured_W": (summary.get("certificate") or {}).get("mismatch_inside_W_fraction")}
        for k, m in sel.items():
            parts[k].append(rows[m, 1:4])
            entry[f"max_abs_w_{k}"] = np.abs(rows[m, 1:4]).max(axis=0).tolist() if m.any() else None
        runs.append(entry)
    ident = {k: identify_bound(np.vstack(v), margin) if sum(len(x) for x in v) else None for k, v in parts.items()}
    w, w_s, w_r = ident["mpc"], ident["stop"], ident["rest"]
    assert w is not None
    mpc2 = mpc
    if w_s is not None:
        mpc2 = dataclasses.replace(mpc, w_stop=(w_s["bound"][0], w_s["bound"][1], math.degrees(w_s["bound"][2])))
    feas = design_with(mpc2, cfg.robot, w["bound"], w_r["bound"] if w_r else None)
    feas["E_scale_needed"] = e_scale_needed(mpc2, cfg.robot, w["bound"], w_r["bound"] if w_r else None)

    def deg(x: dict[str, Any] | None) -> list[float] | None:
        return None if x is None else [x["bound"][0], x["bound"][1], math.degrees(x["bound"][2])]

    res = {"rule": f"W = {margin:g} x max |w| per component of the MPC's own one-step mismatch (its prediction, "
                   "default localisation), per mode of the predicting step: the MPC (w_max), the stopping mode "
                   "moving (w_stop), at rest (w_rest)",
           "scenarios": list(scenarios), "terrains": list(terrains), "seeds": list(seeds),
           "W": w, "W_stop": w_s, "W_rest": w_r, "design": feas, "runs": runs,
           "config_values": {"w_max": deg(w), "w_stop": deg(w_s), "w_rest": deg(w_r)}}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "w.json").write_text(json.dumps(res, indent=1) + "\n")
    np.savez_compressed(out_dir / "residuals.npz", columns=np.array(COLUMNS), rows=np.vstack(all_rows),
                        runs=np.array([f"{r['scenario']}/{r['terrain']}/{r['seed']}" for r in runs]),
                        counts=np.array([len(r) for r in all_rows]))
    return res


__all__ = ["COLUMNS", "controller_residuals", "design_with", "e_scale_needed", "identify_bound", "main"]
