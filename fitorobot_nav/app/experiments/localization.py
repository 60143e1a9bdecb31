"""Chapter 3 in simulation: VO+VC, VO and wheel odometry on the book's three trajectories.

The robot drives each trajectory on gravel with about 6 % slip (Section 3.3.2) at
0.45 m/s, with the FL controller on ground-truth localisation so that every method
sees the same path; the localisers under test run side by side on the same camera
and encoder data (remapped outputs), each dead-reckoning from the true start:
VO+VC, VO, wheel odometry, and VO+VC / VO with the outlier filter off. Each
trajectory runs with and without shadows (the robot's own shadow and drifting
world shadows). Errors follow the book: per part of the trajectory, the distance
between the estimated and the true displacement, summed over the travelled
distance (%), and the mean absolute heading error. A speed sweep on a straight line
shows where motion blur breaks matching (lost frames).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.app.launch import RunOptions, StackConfig, load_config, load_terrain, run
from fitorobot_nav.core.metrics import leg_relative_error, nees_stats, path_length
from fitorobot_nav.core.models import wrap_angle
from fitorobot_nav.core.planning import Scenario, Segment
from fitorobot_nav.nodes.localiser_node import LocaliserNodeParams

TRAJECTORIES = ("square", "s-shape", "loc-circle")
BOOK = {  # relative error %, mean heading error deg (Section 3.3.2)
    ("square", "vo-vc"): (1.45, 8.2), ("square", "vo"): (2.33, 14.1), ("square", "wheel-odometry"): (16.0, 39.37),
    ("s-shape", "vo-vc"): (2.46, 4.8), ("s-shape", "vo"): (19.5, 148.2), ("s-shape", "wheel-odometry"): (7.6, 10.2),
    ("loc-circle", "vo-vc"): (None, 15.02), ("loc-circle", "vo"): (None, 40.43), ("loc-circle", "wheel-odometry"): (None, 107.84),
}
METHODS = {  # name -> (localiser method, outlier filter on, fused sources)
    "vo-vc": ("vo-vc", True, None), "vo": ("vo", True, None), "wheel-odometry": ("wheel-odometry", True, None),
    "vo-vc-nofilter": ("vo-vc", False, None), "vo-nofilter": ("vo", False, None),
    # the fused filter on each combination of sources (the encoders are always its prediction)
    "fused": ("fused", True, ("vo", "vc", "gyro", "radar")),
    "fused-no-radar": ("fused", True, ("vo", "vc", "gyro")),
    "fused-no-gyro": ("fused", True, ("vo", "vc", "radar")),
    "fused-cameras": ("fused", True, ("vo", "vc")),
    "fused-no-compass": ("fused", True, ("vo", "gyro", "radar")),
    "fused-no-camera": ("fused", True, ("gyro", "radar")),
    "fused-encoders": ("fused", True, ()),
}
GRAVEL_SLIP_CH3 = 0.06  # "slip is around 6 %" on the Chapter 3 site


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Extra command-line options of ``experiment localization`` (see cli.py): a bounded run."""
    p.add_argument("--trajectories", nargs="+", default=None, choices=TRAJECTORIES, metavar="T",
                   help=f"trajectories (default: {' '.join(TRAJECTORIES)})")
    p.add_argument("--methods", nargs="+", default=None, choices=tuple(METHODS), metavar="M",
                   help=f"localisers side by side (default: all: {' '.join(METHODS)})")
    p.add_argument("--calibration", choices=("default", "perfect"), default="default",
                   help="the rig's default camera calibration error, or perfectly calibrated cameras (the book's conditions)")
    p.add_argument("--no-sweep", action="store_true", help="skip the speed sweep")


def _calibrated(cfg: StackConfig, calibration: str) -> StackConfig:
    if calibration == "default":
        return cfg
    from fitorobot_nav.core.sim.camera_rig import CalibrationErrorParams

    cams = dataclasses.replace(cfg.plant.cameras, calibration_error=CalibrationErrorParams.none())
    return dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, cameras=cams))


def _localisers(cfg: StackConfig, methods: tuple[str, ...] | None = None) -> dict[str, LocaliserNodeParams]:
    out = {}
    for name, (method, filt, sources) in METHODS.items():
        if methods is not None and name not in methods:
            continue
        vo = cfg.localiser.vo
        vo = dataclasses.replace(vo, ground=dataclasses.replace(vo.ground, outlier_filter=filt),
                                 pan=dataclasses.replace(vo.pan, outlier_filter=filt))
        fused = cfg.localiser.fused if sources is None else dataclasses.replace(cfg.localiser.fused, sources=sources)
        out[name] = dataclasses.replace(cfg.localiser, method=method, vo=vo, fused=fused, odom_topic=f"/loc/{name}/odom",
                                        slip_topic=f"/loc/{name}/slip", diagnostics_topic=f"/loc/{name}/diagnostics")
    return out


def _with_shadows(cfg: StackConfig, on: bool) -> StackConfig:
    cams = cfg.plant.cameras
    ge = dataclasses.replace(cams.ground_effects, body_shadow=on, world_shadows=on)
    cams = dataclasses.replace(cams, enabled="on", ground_effects=ge)
    return dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, cameras=cams))


def evaluate(result: Any, name: str) -> dict[str, Any]:
    t = result.table
    true = np.column_stack([t["x_true"], t["y_true"], t["th_true"]])
    est = t[f"pose@/loc/{name}/odom"]
    ok = np.all(np.isfinite(est), axis=1)
    legs = result.trajectory.segment_index[np.minimum((t["t"] / result.trajectory.dt).astype(int),
                                                      len(result.trajectory.segment_index) - 1)]
    # a part = a straight with the turn before it (the book's Parts 1..n)
    straight = np.array([s.angle_deg == 0.0 for s in result.trajectory.segments])
    part = np.cumsum(straight[legs] & np.r_[True, np.diff(legs) != 0]) if straight.any() else legs
    le = leg_relative_error(true[ok], est[ok], part[ok])
    head = np.degrees(np.abs(wrap_angle(true[ok, 2] - est[ok, 2])))
    fin = float(np.hypot(*(true[ok][-1, :2] - est[ok][-1, :2])))
    loc = result.localisers[name]  # {} for a localiser without vision
    topic = f"/loc/{name}/odom"  # the covariance's consistency against the ground-truth oracle
    consistency = nees_stats(t[f"nees_position@{topic}"], t[f"nees_heading@{topic}"], ok)
    return {"distance_m": path_length(true), "relative_error_pct": le["relative_error_pct"],
            "final_error_pct": 100.0 * fin / path_length(true), "mean_abs_heading_error_deg": float(np.mean(head)),
            "part_errors_m": le["part_errors_m"],
            "lost_frames": loc.get("lost_frames"), "outliers": loc.get("outliers"),
            "frames": loc.get("frames"), **consistency}


def sweep_run(cfg: StackConfig, seed: int, name: str, v: float) -> dict[str, Any]:
    """One run of the speed sweep: a straight line at v on terrain ``name``, VO+VC."""
    terrain = load_terrain(name)
    scenario = Scenario(name=f"straight-{v}", segments=(Segment(v, v, length_m=max(10.0, 25.0 * v)),), accel=0.5)
    r = run(RunOptions(scenario="circle", controller="fl", terrain="gravel", localization="ground-truth", seed=seed),
            cfg=cfg, terrain_override=terrain, scenario_override=scenario,
            extra_localisers={k: p for k, p in _localisers(cfg).items() if k == "vo-vc"})
    ev = evaluate(r, "vo-vc")
    return {"terrain": name, "speed_mps": v, "frames": ev["frames"], "lost_frames": ev["lost_frames"],
            "lost_fraction": ev["lost_frames"] / max(1, ev["frames"]),
            "relative_error_pct": ev["final_error_pct"]}


def speed_sweep(cfg: StackConfig, seed: int, speeds: tuple[float, ...], terrains: tuple[str, ...]) -> list[dict[str, Any]]:
    return [sweep_run(cfg, seed, name, v) for name in terrains for v in speeds]


def trajectory_run(tr: str, sh: bool, seed: int, profile: str | None = None, calibration: str = "default",
                   methods: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Every localiser (or ``methods``) side by side on trajectory ``tr`` (with or without shadows)."""
    base = _calibrated(load_config(None, profile), calibration)
    terrain = dataclasses.replace(load_terrain("gravel"), median_slip=GRAVEL_SLIP_CH3)
    cfg = _with_shadows(base, sh)
    r = run(RunOptions(scenario=tr, controller="fl", terrain="gravel", localization="ground-truth", seed=seed),
            cfg=cfg, terrain_override=terrain, extra_localisers=_localisers(cfg, methods))
    paths = {"ground truth": np.column_stack([r.table["x_true"], r.table["y_true"]])}
    heads = {"ground truth": np.degrees(np.unwrap(r.table["th_true"]))}
    runs = []
    for name in (m for m in METHODS if methods is None or m in methods):
        ev = evaluate(r, name)
        runs.append({"trajectory": tr, "shadows": sh, "method": name, **ev})
        if name in ("vo-vc", "vo", "wheel-odometry", "fused", "fused-no-radar"):
            est = r.table[f"pose@/loc/{name}/odom"]
            paths[name] = est[:, :2]
            heads[name] = np.degrees(np.unwrap(est[:, 2]))
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r.table["x_true"]), np.diff(r.table["y_true"])))])
    return {"runs": runs, "paths": paths, "heads": heads, "dist": dist}


def one_task(task: tuple[Any, ...]) -> dict[str, Any]:
    """A worker's task (top-level, picklable): ("trajectory", name, shadows, seed, profile, calibration,
    methods) or ("sweep", terrain, v, seed, profile)."""
    if task[0] == "trajectory":
        return trajectory_run(*task[1:])
    return sweep_run(_with_shadows(load_config(None, task[4]), False), task[3], task[1], task[2])


def main(out_dir: Path, seed: int = 0, quiet: bool = False,
         trajectories: Sequence[str] | None = TRAJECTORIES, speeds: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
         sweep_terrains: tuple[str, ...] = ("gravel", "sand", "pavement"), jobs: int | None = None,
         profile: str | None = None, methods: list[str] | None = None, calibration: str = "default",
         no_sweep: bool = False) -> int:
    from fitorobot_nav.app.experiments.parallel import run_tasks
    from fitorobot_nav.reporting.plots import bar_chart, plot_paths, plot_series

    trajectories = tuple(trajectories or TRAJECTORIES)
    chosen = None if methods is None else tuple(methods)
    traj_tasks: list[tuple[Any, ...]] = [("trajectory", tr, sh, seed, profile, calibration, chosen)
                                         for tr in trajectories for sh in (False, True)]
    sweep_tasks: list[tuple[Any, ...]] = [] if no_sweep else [("sweep", te, v, seed, profile)
                                                              for te in sweep_terrains for v in speeds]
    every = run_tasks(one_task, traj_tasks + sweep_tasks, jobs=jobs, desc="localization", quiet=quiet)
    base = _calibrated(load_config(None, profile), calibration)  # what the runs used (profile included), for the report
    runs: list[dict[str, Any]] = []
    for (_, tr, sh, *_), res in zip(traj_tasks, every[:len(traj_tasks)]):
        runs += res["runs"]
        tag = f"{tr}{'_shadows' if sh else ''}"
        title = f"{tr}{' with shadows' if sh else ''}"
        plot_paths(res["paths"], f"{title} (cf. Figs 3.8a, 3.10a)", out_dir / f"paths_{tag}.png")
        plot_series(res["dist"], res["heads"], "travelled distance [m]", "heading [deg]",
                    f"{title}: orientation (cf. Figs 3.8b, 3.10b, 3.13a)", out_dir / f"headings_{tag}.png")
    sweep = every[len(traj_tasks):]
    out_dir.mkdir(parents=True, exist_ok=True)
    cams = base.plant.cameras
    (out_dir / "results.json").write_text(json.dumps({"runs": runs, "speed_sweep": sweep, "seed": seed,
                                                      "profile": base.profile,
                                                      "calibration_error": dataclasses.asdict(cams.calibration_error),
                                                      "suspension": dataclasses.asdict(cams.suspension),
                                                      "terrain_median_slip": GRAVEL_SLIP_CH3}, indent=2) + "\n")
    lines = _report(runs, sweep, base, seed)
    (out_dir / "results.md").write_text("\n".join(lines) + "\n")
    for tr in trajectories:
        sel = [r_ for r_ in runs if r_["trajectory"] == tr and r_["method"] in ("vo-vc", "vo", "wheel-odometry")]
        bar_chart([f"{r_['method']}{' (shadows)' if r_['shadows'] else ''}" for r_ in sel],
                  {"relative error %": [r_["relative_error_pct"] for r_ in sel],
                   "heading error deg": [r_["mean_abs_heading_error_deg"] for r_ in sel]},
                  "", f"Localisation errors, {tr}", out_dir / f"errors_{tr}.png")
    print("\n".join(lines))
    return 0


def _nees_cells(r_: dict[str, Any]) -> str:
    """The NEES columns of a row: inside 95 % (per sample, two-sided), ANEES (* outside its
    interval), one-sided 95 % share; position / heading."""
    if r_.get("nees_position_inside_95_pct") is None:
        return "- | - | -"
    star = {k: "" if r_.get(f"nees_{k}_anees_inside") else "*" for k in ("position", "heading")}
    return (f"{r_['nees_position_inside_95_pct']:.0f} / {r_['nees_heading_inside_95_pct']:.0f} | "
            f"{r_['nees_position_mean']:.2f}{star['position']} / {r_['nees_heading_mean']:.2f}{star['heading']} | "
            f"{r_['nees_position_one_sided_95_pct']:.0f} / {r_['nees_heading_one_sided_95_pct']:.0f}")


def _report(runs: list[dict[str, Any]], sweep: list[dict[str, Any]], base: StackConfig, seed: int) -> list[str]:
    """The experiment's results.md lines: the trajectories' table and the speed sweep's."""
    cams = base.plant.cameras
    ce = cams.calibration_error
    lines = ["# Localisation (Chapter 3) in simulation", "",
             f"Profile: {base.profile or 'default (the stack)'}. Cameras: true minus calibrated Z "
             f"{1000 * ce.ground_height_m:+.0f} mm, ground focal {100 * ce.ground_focal_rel:+.1f} %, l "
             f"{1000 * ce.ground_offset_m:+.0f} mm, pan focal {100 * ce.pan_focal_rel:+.1f} %; chassis motion "
             f"{'on' if cams.suspension.enabled else 'off'} (roughness {1000 * cams.suspension.roughness_std_m:.0f} mm). "
             f"Gravel with {100 * GRAVEL_SLIP_CH3:.0f} % median slip, 0.45 m/s, Ts = 0.2 s, seed {seed}. "
             "Relative error: the book's per-part method (displacement error of each part, summed, over the distance).", "",
             "NEES (against the ground-truth oracle; - : the localiser gives no covariance), position / heading: "
             "'inside 95 %' the share of samples inside the per-sample two-sided 95 % chi-square bounds; 'ANEES' "
             "the average NEES (expected 2 / 1), * when outside Bar-Shalom's two-sided 95 % interval for the run's "
             "sample count (a strict test: it takes the samples as independent); 'one-sided' the share of samples "
             "with NEES <= chi2.ppf(0.95) (95 % expected). fused-*: the fused filter "
             "(docs/localisation.md) on the sources named: fused = vo, vc, gyro, radar; -no-X without X; "
             "-cameras = vo, vc; -no-camera = gyro, radar; -encoders = none (the slip model).", "",
             "| trajectory | shadows | method | distance m | relative error % | final error % | mean abs heading error deg | NEES inside 95 % (pos / head) | ANEES (pos / head) | one-sided 95 % (pos / head) | lost / outlier frames | book rel. % / heading deg |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r_ in runs:
        book = BOOK.get((r_["trajectory"], r_["method"]))
        bs = "" if book is None else f"{'' if book[0] is None else book[0]} / {book[1]}"
        lf = "" if r_["lost_frames"] is None else f"{r_['lost_frames']} / {r_['outliers']}"
        lines.append(f"| {r_['trajectory']} | {r_['shadows']} | {r_['method']} | {r_['distance_m']:.1f} | "
                     f"{r_['relative_error_pct']:.2f} | {r_['final_error_pct']:.2f} | {r_['mean_abs_heading_error_deg']:.2f} | "
                     f"{_nees_cells(r_)} | {lf} | {bs} |")
    lines += ["", "## Speed sweep (straight line, no shadows, VO+VC, terrain slip as configured)", "",
              "| terrain | speed m/s | frames | lost frames | lost fraction | final error % |", "|---|---|---|---|---|---|"]
    for s in sweep:
        lines.append(f"| {s['terrain']} | {s['speed_mps']:.2f} | {s['frames']} | {s['lost_frames']} | {s['lost_fraction']:.2f} | {s['relative_error_pct']:.2f} |")
    return lines
