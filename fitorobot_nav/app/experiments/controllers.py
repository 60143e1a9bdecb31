"""The book's chapter 4-5 comparison in simulation: every registered controller on
the circle and the U-shape, on gravel (the book's site) and sand, with the same seeds,
on the configured plant (default: the dynamic track-soil plant). The main table uses the
book's sensing: VO+VC localisation and its slip estimate (vision against encoders); the
second, ground-truth localisation with the Doppler radar's slip (2.1). The true slip is
never given to a controller unless ``slip_source="oracle"`` is asked for (then every
heading says so)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.app.experiments.parallel import run_tasks
from fitorobot_nav.app.launch import RunOptions, run
from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.registry import controller_names

# Section 4.4.1 / 5.4 (physical robot on gravel): mean +- std of e_x, e_y [m], e_th [deg]
BOOK = {
    ("circle", "oc"): ((0.13, 0.10), (-0.02, 0.06), (2.27, 4.73)),
    ("circle", "fl"): ((0.09, 0.10), (-0.01, 0.08), (1.80, 4.84)),
    ("circle", "lmi"): ((0.05, 0.06), (-0.01, 0.03), (0.69, 3.38)),
    ("u-shape", "oc"): ((0.13, 0.06), (0.01, 0.18), (1.09, 8.51)),
    ("u-shape", "fl"): ((0.09, 0.05), (0.02, 0.17), (0.66, 8.16)),
    ("u-shape", "lmi"): ((0.02, 0.03), (-0.004, 0.03), (0.26, 2.45)),
    # Section 5.4 (the MPC runs)
    ("circle", "mpc"): ((0.05, 0.05), (-0.002, 0.05), (0.50, 5.80)),
    ("u-shape", "mpc"): ((0.02, 0.03), (0.0, 0.04), (0.43, 4.74)),
}

SCENARIOS = ("circle", "u-shape")
TERRAINS = ("gravel", "sand")


def matrix_tasks(controllers: Iterable[str], seeds: Iterable[int], localization: str = "ground-truth",
                 terrains: tuple[str, ...] = TERRAINS, duration: float | None = None, slip_source: str = "auto",
                 config: str | None = None, profile: str | None = None) -> list[tuple[Any, ...]]:
    """One task per run: (scenario, controller, terrain, seed, localization, duration, slip_source, config,
    profile)."""
    return [(sc, c, te, s, localization, duration, slip_source, config, profile)
            for sc in SCENARIOS for te in terrains for c in controllers for s in seeds]


def one_run(task: tuple[Any, ...]) -> dict[str, Any]:
    """One run of the matrix (top-level: runs in a worker process)."""
    sc, c, te, s, localization, duration, slip_source, config, profile = task
    r = run(RunOptions(scenario=sc, controller=c, terrain=te, seed=s, localization=localization, duration=duration,
                       slip_source=slip_source, config=config, profile=profile))
    cols = [r.table[k] for k in ("x_est", "y_est", "th_est", "v_r_cmd", "v_l_cmd", "e_x", "e_y", "e_th")]
    return {"scenario": sc, "controller": c, "terrain": te, "seed": s, "localization": localization,
            "plant": r.summary["plant"], "nan_samples": int(sum(int(np.sum(~np.isfinite(x))) for x in cols)),
            "tracking": r.summary["tracking"], "compute": r.summary["compute"],
            "constraints": r.summary["constraints"], "slip": r.summary["slip"],
            "controller_status": r.summary["controller_status"],
            "certificate": r.summary.get("certificate", {}),
            "lyapunov_level_max": r.summary["controller_diagnostics_max"].get("lyapunov_level"),
            "track_saturated_steps": r.summary["track_saturated_steps"],
            # issue 23: the path-following figures beside the time-parametrised errors (2.9)
            "navigation": navigation_figures(r.summary)}


def navigation_figures(summary: dict[str, Any]) -> dict[str, Any]:
    """A run's navigation outcome, cross-track / heading errors to the path, time to goal,
    final errors and track energy (summary["navigation"])."""
    nav = summary.get("navigation") or {}
    pa = summary.get("path") or {}
    return {"outcome": nav.get("outcome"), "time_to_goal_s": nav.get("time_to_goal_s"),
            "final_position_error_m": nav.get("final_position_error_m"),
            "final_heading_error_deg": nav.get("final_heading_error_deg"),
            "track_energy_j": nav.get("track_energy_j"),
            **{k: pa.get(k) for k in ("mean_abs_cross_track_m", "p95_abs_cross_track_m", "max_abs_cross_track_m",
                                      "mean_abs_heading_error_deg")}}


def run_matrix(controllers: Iterable[str], seeds: Iterable[int], quiet: bool = False,
               localization: str = "ground-truth", terrains: tuple[str, ...] = TERRAINS,
               jobs: int | None = 1, duration: float | None = None, slip_source: str = "auto",
               config: str | None = None, profile: str | None = None) -> list[dict[str, Any]]:
    tasks = matrix_tasks(controllers, seeds, localization, terrains, duration, slip_source, config, profile)
    return run_tasks(one_run, tasks, jobs=jobs, desc=f"controllers ({localization})", quiet=quiet)


def aggregate(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    order = list(dict.fromkeys(r["controller"] for r in runs))
    keys = sorted({(r["scenario"], r["terrain"], r["controller"]) for r in runs},
                  key=lambda k: (SCENARIOS.index(k[0]), TERRAINS.index(k[1]), order.index(k[2])))
    agg = []
    for sc, te, c in keys:
        rs = [r for r in runs if (r["scenario"], r["terrain"], r["controller"]) == (sc, te, c)]
        tr = {k: float(np.mean([r["tracking"][k] for r in rs])) for k in rs[0]["tracking"]}
        agg.append({"scenario": sc, "terrain": te, "controller": c, "n_seeds": len(rs), "tracking": tr,
                    "input_violations": int(sum(r["constraints"]["input_violations"] for r in rs)),
                    "nan_samples": int(sum(r.get("nan_samples", 0) for r in rs)),
                    "slip_source": rs[0]["slip"].get("source", ""),
                    "mean_abs_lateral_velocity_mps": float(np.mean([r["plant"]["mean_abs_lateral_velocity_mps"] for r in rs]))
                    if "plant" in rs[0] else 0.0,
                    "track_saturated_steps": int(sum(r["track_saturated_steps"] for r in rs)),
                    "lyapunov_level_max": (max(r["lyapunov_level_max"] for r in rs)
                                           if rs[0]["lyapunov_level_max"] is not None else None),
                    "controller_ms_median": float(np.median([r["compute"]["controller_ms_median"] for r in rs])),
                    # the tube certificate: the worst seed's share of steps with the mismatch inside W
                    "mismatch_inside_W_min": min((f for f in (r.get("certificate", {}).get("mismatch_inside_W_fraction")
                                                              for r in rs) if f is not None), default=None),
                    "params_clipped_steps": int(sum(r.get("certificate", {}).get("params_clipped_steps", 0) for r in rs)),
                    **_navigation_means(rs)})
    return agg


def _navigation_means(rs: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over seeds of the path-following figures; how many seeds reached the goal."""
    nav = [r.get("navigation") or {} for r in rs]
    out: dict[str, Any] = {"goal_reached": sum(n.get("outcome") == "goal_reached" for n in nav)}
    for k in ("mean_abs_cross_track_m", "p95_abs_cross_track_m", "max_abs_cross_track_m", "mean_abs_heading_error_deg",
              "time_to_goal_s", "final_position_error_m", "track_energy_j"):
        vals = [n[k] for n in nav if n.get(k) is not None]
        out[k] = float(np.mean(vals)) if vals else None
    return out


def markdown(agg: list[dict[str, Any]], seeds: list[int], heading: str, setting: str) -> str:
    lines = [
        heading, "",
        f"{setting}, seeds {seeds} (means over seeds).",
        "Book figures: the physical Fitorobot on gravel with VO+VC localisation (Sections 4.4.1, 5.4), mean +- std.", "",
        "Saturations: commands beyond the track limit (controller) / PI effort saturated steps (tracks).",
        "max e'Pe: the LMI controller's largest Lyapunov level over the runs (<= 1: inside the invariant ellipsoid).", "",
        "NaN: non-finite samples of the estimate, commands and errors. |v_y|: the true lateral skid (mean).",
        "in W: the tube MPC's steps with the one-step mismatch inside W, worst seed; clipped: controller steps "
        "whose parameters left the certified ranges (all seeds).", "",
        "| scenario | terrain | controller | slip | e_x m (mean +- std) | e_y m | e_th deg | mean abs e_x / e_y / e_th | saturations | max e'Pe | in W | clipped | NaN | mean abs v_y m/s | book e_x / e_y / e_th |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a in agg:
        t = a["tracking"]
        book = BOOK.get((a["scenario"], a["controller"]))
        bs = " / ".join(f"{m:+.2f}+-{s:.2f}" for m, s in book) if book and a["terrain"] == "gravel" else ""
        lines.append(
            f"| {a['scenario']} | {a['terrain']} | {a['controller']} | {a.get('slip_source', '')} | "
            f"{t['mean_ex_m']:+.3f} +- {t['std_ex_m']:.3f} | "
            f"{t['mean_ey_m']:+.3f} +- {t['std_ey_m']:.3f} | {t['mean_eth_deg']:+.2f} +- {t['std_eth_deg']:.2f} | "
            f"{t['mean_abs_ex_m']:.3f} / {t['mean_abs_ey_m']:.3f} / {t['mean_abs_eth_deg']:.2f} | "
            f"{a['input_violations']} / {a['track_saturated_steps']} | "
            f"{'' if a['lyapunov_level_max'] is None else format(a['lyapunov_level_max'], '.3f')} | "
            f"{'' if a.get('mismatch_inside_W_min') is None else format(100 * a['mismatch_inside_W_min'], '.1f') + ' %'} | "
            f"{a.get('params_clipped_steps', 0)} | "
            f"{a.get('nan_samples', 0)} | {a.get('mean_abs_lateral_velocity_mps', 0.0):.3f} | {bs} |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Extra command-line options of ``experiment controllers`` (see cli.py)."""
    p.add_argument("--controllers", nargs="+", default=None, choices=controller_names(), metavar="NAME",
                   help="the controllers (default: the book's; Nav2's rpp, mppi and their -tuned variants "
                        "on request, judged on the path: config/sweeps/nav2.yaml)")


def main(out_dir: Path, seed: int = 0, quiet: bool = False, n_seeds: int = 3,
         controllers: Iterable[str] | None = None, with_vision: bool = True, jobs: int | None = None,
         duration: float | None = None, slip_source: str | None = None, config: str | None = None,
         profile: str | None = None) -> int:
    from fitorobot_nav.reporting.plots import bar_chart

    seeds = list(range(seed, seed + n_seeds))
    # default: the book's controllers (Nav2's path followers, --controllers rpp mppi, are judged on the
    # path, not on these tracking errors: config/sweeps/nav2.yaml)
    ctrls = list(controllers or [n for n in controller_names() if not registry.spec(n).path_follower])
    src = slip_source or "auto"
    if src == "vision" and not with_vision:
        src = "auto"
    oracle = " -- ORACLE slip (true slip + noise)" if src == "oracle" else ""
    # the book's conditions: VO+VC localisation and its slip estimate (auto: vision)
    loc = "vo-vc" if with_vision else "ground-truth"
    gt_src = "auto" if src == "vision" else src  # ground truth has no cameras: radar
    tasks = matrix_tasks(ctrls, seeds, loc, duration=duration, slip_source=src, config=config, profile=profile)
    tasks_gt = matrix_tasks(ctrls, seeds, "ground-truth", duration=duration, slip_source=gt_src,
                            config=config, profile=profile) if with_vision else []
    every = run_tasks(one_run, tasks + tasks_gt, jobs=jobs, desc="controllers", quiet=quiet)  # one progress bar
    runs, runs_gt = every[:len(tasks)], every[len(tasks):]
    agg = aggregate(runs)
    agg_gt = aggregate(runs_gt) if runs_gt else []
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps({"runs": runs, "aggregate": agg, "seeds": seeds,
                                                      "runs_ground_truth": runs_gt, "aggregate_ground_truth": agg_gt},
                                                     indent=2) + "\n")
    model = runs[0]["plant"]["model"] if runs else ""
    from fitorobot_nav.app.launch import load_config

    book_slip = load_config(config, profile).localiser.slip_sources.estimator == "book"
    vis_slip = ("vision against encoders, (2.1) clipped to [0, 1)" if book_slip else
                "the signed per-track slip filter: VO and compass against the encoders, with the gyro and the radar")
    radar_slip = ("the Doppler radar and the encoders (2.1)" if book_slip else
                  "the signed per-track slip filter on the Doppler radar and the gyro (docs/slip.md)")
    setting = (f"Plant {model}; VO+VC localisation and its slip estimate ({vis_slip}){oracle}" if with_vision
               else f"Plant {model}; ground-truth localisation, slip: {runs[0]['slip']['source'] if runs else ''}{oracle}")
    md = markdown(agg, seeds, "# Controller comparison (chapters 4-5) in simulation", setting)
    if agg_gt:
        md += "\n" + markdown(agg_gt, seeds, "## Ground-truth localisation, radar slip",
                               f"Plant {model}; ground-truth pose, slip from {radar_slip}; the radar is "
                               f"usable above 0.4 m/s (the U-shape's 0.3 m/s is below it){oracle}")
    (out_dir / "results.md").write_text(md)
    for sc in SCENARIOS:
        sel = [a for a in agg if a["scenario"] == sc]
        labels = [f"{a['controller']}/{a['terrain']}" for a in sel]
        bar_chart(labels, {"mean |e_x| [m]": [a["tracking"]["mean_abs_ex_m"] for a in sel],
                           "mean |e_y| [m]": [a["tracking"]["mean_abs_ey_m"] for a in sel],
                           "mean |e_th| [deg/100]": [a["tracking"]["mean_abs_eth_deg"] / 100 for a in sel]},
                  "error", f"Tracking errors, {sc}", out_dir / f"errors_{sc}.png")
    print(md)
    return 0
