"""Tuning of Nav2's followers for the headline (issue 24, docs/nav2.md), on routes and seeds the
headline does not use.

Routes: two short courses with the S-shape's and the square's 1.1 m-radius turns at their
0.45 m/s (``tune-l``: 10 m, left 90 deg, 5 m, left 90 deg, 10 m; ``tune-s``: 10 m, left 90 deg,
4 m, right 90 deg, 10 m), ``tune-l`` on gravel with seed 100, ``tune-s`` on sand with seed 101.
The objective: the least mean cross-track error over the runs among the candidates that reach
every goal (Nav2's outcome goal_reached); for RPP also no later than the planned reference (the
book's controllers' time budget). MPPI has no budget: its speed is capped by ``vx_max``, which is
not among its tuned parameters (the issue tunes its critic weights and noise).

RPP: a grid of ``desired_linear_vel`` x ``lookahead_dist``. MPPI: a coordinate search from the
plugin's defaults, one pass over ``MPPI_COORDS`` in order, each coordinate set to the best of its
values (the current one included) before the next is tried.

    python3 -m fitorobot_nav.app.experiments.nav2_tune [rpp|mppi]
"""

from __future__ import annotations

import itertools
import json
import sys
from collections.abc import Callable, Mapping, Sequence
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
#: MPPI's coordinates in search order (the critic weights that pull to the path, then the noise),
#: each with its values besides the plugin's default: nav2_bringup's PathAlign 14, heavier path
#: weightings, less noise
MPPI_COORDS: Sequence[tuple[str, Sequence[float]]] = (
    ("path_align_weight", (14.0, 20.0)),
    ("path_follow_weight", (10.0,)),
    ("path_angle_weight", (5.0,)),
    ("wz_std", (0.3,)),
    ("vx_std", (0.15,)),
)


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
                     "cross_track_m": s["mean_abs_cross_track_m"], "time_to_goal_s": s["time_to_goal_s"],
                     "final_position_error_m": s.get("final_position_error_m")})
    timed = controller.startswith("rpp")  # MPPI: no budget (module docstring)
    ok = all(r["time_to_goal_s"] is not None and (not timed or r["time_to_goal_s"] <= r["budget_s"]) for r in rows)
    return {"values": dict(values), "feasible": ok,
            "mean_cross_track_m": sum(r["cross_track_m"] for r in rows) / len(rows), "runs": rows}


def better(a: Mapping[str, Any], b: Mapping[str, Any] | None) -> bool:
    """Whether candidate ``a`` beats ``b``: feasible first, then the least mean cross-track."""
    if b is None:
        return True
    return (not a["feasible"], a["mean_cross_track_m"]) < (not b["feasible"], b["mean_cross_track_m"])


def coordinate_search(coords: Sequence[tuple[str, Sequence[float]]],
                      evaluate_fn: Callable[[Mapping[str, Any]], dict[str, Any]]) -> list[dict[str, Any]]:
    """One pass from the defaults ({}): each coordinate in turn set to the best of its current
    value and ``values``; returns every evaluation in order, the last row {"best": ...}."""
    current: dict[str, Any] = {}
    best = evaluate_fn(current)
    out = [best]
    for key, values in coords:
        step_best = best
        for v in values:
            res = evaluate_fn({**current, key: v})
            out.append(res)
            if better(res, step_best):
                step_best = res
        best = step_best
        current = dict(best["values"])
    out.append({"best": best})
    return out


def tune(which: str) -> list[dict[str, Any]]:
    if which == "mppi":
        def ev(values: Mapping[str, Any]) -> dict[str, Any]:
            res = evaluate("mppi-tuned", "mppi_tuned_controller", values)
            print(json.dumps(res), flush=True)
            return res
        out = coordinate_search(MPPI_COORDS, ev)
        print(json.dumps(out[-1]), flush=True)
        return out
    out = []
    for values in RPP_GRID:
        res = evaluate("rpp-tuned", "rpp_tuned_controller", values)
        print(json.dumps(res), flush=True)
        out.append(res)
    best = min((r for r in out if r["feasible"]), key=lambda r: r["mean_cross_track_m"], default=None)
    print(json.dumps({"best": best}), flush=True)
    return out


if __name__ == "__main__":
    for name in sys.argv[1:] or ["rpp", "mppi"]:
        tune(name)
