"""Tuning of Nav2's followers for the headline (issue 24, docs/nav2.md), on routes and seeds the
headline does not use.

Routes: two short courses with the S-shape's and the square's 1.1 m-radius turns at their
0.45 m/s (``tune-l``: 10 m, left 90 deg, 5 m, left 90 deg, 10 m; ``tune-s``: 10 m, left 90 deg,
4 m, right 90 deg, 10 m), ``tune-l`` on gravel with seed 100, ``tune-s`` on sand with seed 101.
The objective: the least mean cross-track error over the four runs among the candidates that
reach every goal no later than the planned reference (the book's controllers' time budget).

    python3 -m fitorobot_nav.app.experiments.nav2_tune [rpp|mppi]
"""

from __future__ import annotations

import itertools
import json
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from fitorobot_nav.core.planning import Scenario, Segment, plan

ROUTES: Mapping[str, Scenario] = {
    "tune-l": Scenario("tune-l", (Segment(0.45, 0.45, length_m=10.0), Segment(0.55, 0.35, angle_deg=90.0),
                                  Segment(0.45, 0.45, length_m=5.0), Segment(0.55, 0.35, angle_deg=90.0),
                                  Segment(0.45, 0.45, length_m=10.0)), accel=0.3),
    "tune-s": Scenario("tune-s", (Segment(0.45, 0.45, length_m=10.0), Segment(0.55, 0.35, angle_deg=90.0),
                                  Segment(0.45, 0.45, length_m=4.0), Segment(0.35, 0.55, angle_deg=-90.0),
                                  Segment(0.45, 0.45, length_m=10.0)), accel=0.3),
}
RUNS: Sequence[tuple[str, str, int]] = (("tune-l", "gravel", 100), ("tune-s", "sand", 101))

RPP_GRID: Sequence[dict[str, Any]] = [
    {"desired_linear_vel": v, "lookahead_dist": la}
    for v, la in itertools.product((0.5, 0.6), (0.3, 0.45, 0.6))]
MPPI_GRID: Sequence[dict[str, Any]] = [
    {},  # the plugin's defaults
    {"path_align_weight": 14.0, "path_angle_weight": 2.0, "path_follow_offset": 5},  # nav2_bringup's
    {"path_align_weight": 20.0, "path_follow_weight": 10.0, "wz_std": 0.3},
    {"path_align_weight": 30.0, "path_follow_weight": 15.0, "vx_std": 0.15, "wz_std": 0.3},
]


def evaluate(controller: str, section: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """The candidate's runs: mean cross-track error, and whether it met the time budget."""
    from fitorobot_nav.app.launch import RunOptions, load_config, run
    from fitorobot_nav.app.sweep.task import apply_overlay

    cfg = apply_overlay(load_config(), {section: {"ros__parameters": dict(values)}})
    rows = []
    for route, terrain, seed in RUNS:
        scen = ROUTES[route]
        budget = plan(scen, cfg.robot.b, cfg.planner.grid_dt).duration
        s = run(RunOptions(controller=controller, terrain=terrain, seed=seed, duration=budget + 30.0), cfg=cfg,
                scenario_override=scen).summary["path"]
        rows.append({"route": route, "terrain": terrain, "seed": seed, "budget_s": budget,
                     "cross_track_m": s["mean_abs_cross_track_m"], "time_to_goal_s": s["time_to_goal_s"]})
    ok = all(r["time_to_goal_s"] is not None and r["time_to_goal_s"] <= r["budget_s"] for r in rows)
    return {"values": dict(values), "feasible": ok,
            "mean_cross_track_m": sum(r["cross_track_m"] for r in rows) / len(rows), "runs": rows}


def tune(which: str) -> list[dict[str, Any]]:
    controller, section, grid = {"rpp": ("rpp-tuned", "rpp_tuned_controller", RPP_GRID),
                                 "mppi": ("mppi-tuned", "mppi_tuned_controller", MPPI_GRID)}[which]
    out = []
    for values in grid:
        res = evaluate(controller, section, values)
        print(json.dumps(res), flush=True)
        out.append(res)
    best = min((r for r in out if r["feasible"]), key=lambda r: r["mean_cross_track_m"], default=None)
    print(json.dumps({"best": best}), flush=True)
    return out


if __name__ == "__main__":
    for name in sys.argv[1:] or ["rpp", "mppi"]:
        tune(name)
