"""Visual odometry's speed range by accuracy (issue 11), core-level: the camera rig renders
the frames of a drive whose motion follows the plant's slip process, and the vision
localiser (VO+VC with the encoder prediction) processes them, as in the stack but
without the nodes.

Per terrain, speed and motion (straight, or a curve of radius ``CURVE_RADIUS_M``), from
the renderer's TRUE per-frame shift of the ground template (an **oracle**, used only to
score, never by the localiser):

* ``bad_fraction``: share of frames whose measured shift is more than ``BAD_PX`` off;
* ``bad_recall``: share of those bad frames that the localiser rejected or flagged
  (lost, outlier, or an integrity check);
* ``false_reject_fraction``: share of the good frames that it rejected;
* ``bad_unflagged_fraction``: share of ALL frames that are bad and were not flagged (what
  reaches the pose; unlike the recall it does not depend on how many frames are bad);
* ``relative_path_error_pct``: final position error of the localiser over the distance;
* ``frame_ms_median``: VO time per frame pair (both cameras).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

TERRAINS = ("sand", "gravel", "grass", "pavement")
SPEEDS = (0.45, 0.75, 1.0, 1.25, 1.5, 2.0)
MOTIONS = ("straight", "curve")
CURVE_RADIUS_M = 4.0
BAD_PX = 3.0
FRAMES = 120
PHYSICS_DT = 0.01


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Extra command-line options of ``experiment vo-speed`` (see cli.py)."""
    from fitorobot_nav.app.launch import TERRAINS as KNOWN

    p.add_argument("--terrain", nargs="+", default=None, metavar="T", choices=KNOWN,
                   help=f"terrains (default: {' '.join(TERRAINS)})")
    p.add_argument("--speeds", nargs="+", type=float, default=None, metavar="V",
                   help=f"speeds [m/s] (default: {' '.join(str(v) for v in SPEEDS)})")
    p.add_argument("--frames", type=int, default=FRAMES, help=f"frame pairs per cell (default {FRAMES})")
    p.add_argument("--calibration", choices=("default", "perfect"), default="perfect",
                   help="perfect (default: the matching accuracy alone) or the rig's default calibration error (a 1.5 %% scale bias)")


def true_shift(camera: Any, pose0: np.ndarray, pose1: np.ndarray, tmpl_s: int, tmpl_v: int,
               side: int | tuple[int, int], att0: Any = None, att1: Any = None) -> tuple[float, float]:
    """ORACLE: the (Delta s, Delta v) of (3.7) of the template at top-left (tmpl_s, tmpl_v)
    (``side``: its side, or its (width, height)) between the renderer's frames at pose0 and
    pose1 (chassis attitudes att0, att1): the world point seen at the template's centre in the
    first frame, projected into the second, with the renderer's own (true) geometry."""
    from fitorobot_nav.core.sim.cameras import ground_homography

    g = camera.geometry
    w, h = (side, side) if isinstance(side, int) else side
    uc, vc = tmpl_s + (w - 1) / 2.0, tmpl_v + (h - 1) / 2.0
    wx, wy = camera.world_point(pose0, uc, vc, att0)
    c, s = math.cos(pose1[2]), math.sin(pose1[2])
    dx, dy = wx - pose1[0], wy - pose1[1]
    xr, yr = c * dx + s * dy, -s * dx + c * dy
    if att1 is not None:
        hu, hv, hw = np.linalg.solve(ground_homography(g, att1), np.array([xr, yr, 1.0]))
        u1, v1 = hu / hw, hv / hw
    else:
        u1 = g.cx_px - (xr - g.offset_m) / g.metres_per_px_u
        v1 = g.cy_px + yr / g.metres_per_px_v
    return uc - u1, vc - v1


def _move(pose: np.ndarray, angle: np.ndarray, dist: float, slip: Any, rig: Any, theory: np.ndarray, omega: float,
          h: float, steps: int, robot: Any) -> tuple[np.ndarray, np.ndarray, float, Any]:
    """One frame period of the plant's motion: slipping tracks, exact arcs (the cameras ride on it)."""
    from fitorobot_nav.core.sim.state import PlantState

    i = None
    for _ in range(steps):
        i = slip.step(h, omega)
        v_r, v_l = theory * (1.0 - i)
        v, w = 0.5 * (v_r + v_l), (v_r - v_l) / robot.b
        th = pose[2]
        if abs(w) > 1e-9:
            pose = pose + [v / w * (math.sin(th + w * h) - math.sin(th)),
                           -v / w * (math.cos(th + w * h) - math.cos(th)), w * h]
        else:
            pose = pose + [v * h * math.cos(th), v * h * math.sin(th), 0.0]
        angle = angle + theory / robot.rho * h
        dist += abs(v) * h
        rig.advance(PlantState(t=0.0, pose=pose, track_speed=theory, sprocket_angle=angle,
                               slip=np.asarray(i, dtype=float)), h)
    return pose, angle, dist, i


def _row(terrain_name: str, speed: float, motion: str, errs: list[float], flagged: list[bool], reasons: list[str],
         times: list[float], final: np.ndarray, pose: np.ndarray, dist: float) -> dict[str, Any]:
    """One cell's results; the renderer's true shift scores the frames (an oracle, so labelled)."""
    err = np.asarray(errs)
    flag = np.asarray(flagged)
    bad = err > BAD_PX
    row: dict[str, Any] = {
        "terrain": terrain_name, "speed_mps": speed, "motion": motion, "frames": int(err.size),
        "bad_fraction": float(bad.mean()) if err.size else 0.0,
        "bad_recall": float((bad & flag).sum() / bad.sum()) if bad.any() else None,
        "false_reject_fraction": float((~bad & flag).sum() / max(1, (~bad).sum())),
        # what reaches the pose unflagged: bad and not caught, as a share of ALL frames (a better
        # matcher lowers bad_fraction, so recall is then taken over fewer frames; this is not)
        "bad_unflagged_fraction": float((bad & ~flag).sum() / max(1, err.size)),
        "relative_path_error_pct": 100.0 * float(np.hypot(*(final[:2] - pose[:2]))) / max(dist, 1e-9),
        "frame_ms_median": float(np.median(times)) if times else 0.0,
        "distance_m": dist,
        "rejected": {why: int(sum(1 for x in reasons if x == why)) for why in sorted(set(reasons) - {""})},
        "median_error_px_accepted": float(np.median(err[~flag])) if (~flag).any() else None,
        "oracle": "bad_fraction, bad_recall and false_reject_fraction use the renderer's true shift (oracle)",
    }
    return row


def drive(terrain_name: str, speed: float, motion: str, seed: int, frames: int = FRAMES,
          cfg: Any = None, scene: Any = None, vo: Any = None, calibration: str = "perfect") -> dict[str, Any]:
    """One cell: ``frames`` frame pairs at ``speed`` along a straight line or a curve."""
    from fitorobot_nav.app.launch import load_config, load_terrain
    from fitorobot_nav.core.estimation.vision_localizer import VisionLocalizer
    from fitorobot_nav.core.sim.camera_rig import CameraRig, make_scene
    from fitorobot_nav.core.sim.plant import PlantState
    from fitorobot_nav.core.sim.terrain import SlipProcess
    from fitorobot_nav.core.vision.matching import template_rect

    cfg = cfg if cfg is not None else load_config()
    terrain = load_terrain(terrain_name)
    vo = vo if vo is not None else dataclasses.replace(cfg.localiser.vo, method="vo-vc")
    cams = dataclasses.replace(cfg.plant.cameras, enabled="on")
    if calibration == "perfect":
        from fitorobot_nav.core.sim.camera_rig import CalibrationErrorParams

        cams = dataclasses.replace(cams, calibration_error=CalibrationErrorParams.none())
    scene = scene if scene is not None else make_scene(terrain.texture, cams)
    robot = cfg.robot
    rig = CameraRig(cams, vo.ground_camera, vo.pan_camera, scene, robot.b)
    rng = np.random.default_rng(seed)
    slip = SlipProcess(terrain, np.random.default_rng(seed + 1))
    loc = VisionLocalizer(vo, cfg.localiser.slip, robot)
    omega = speed / CURVE_RADIUS_M if motion == "curve" else 0.0
    real = np.array([speed + 0.5 * robot.b * omega, speed - 0.5 * robot.b * omega])  # wanted track speeds
    theory = real / (1.0 - terrain.median_slip)  # what the track loops drive (sprocket speed)
    pose = np.zeros(3)
    angle = np.zeros(2)
    i = slip.value(omega)
    fdt = cams.frame_period_s
    steps = max(1, int(round(fdt / PHYSICS_DT)))
    h = fdt / steps
    side = template_rect(vo.ground_camera.width, vo.ground_camera.height, vo.ground.template_factor).w
    errs, flagged, reasons, times = [], [], [], []
    prev_pose = None
    prev_att = None
    dist = 0.0
    for k in range(frames + 1):
        if k > 0:
            pose, angle, dist, i = _move(pose, angle, dist, slip, rig, theory, omega, h, steps, robot)
        t = k * fdt
        st = PlantState(t=t, pose=pose.copy(), track_speed=theory.copy(), sprocket_angle=angle.copy(),
                        slip=np.asarray(i, dtype=float).copy())
        g_img, p_img = rig.measure(st, rng)
        loc.on_encoders(angle)
        est = loc.on_frame(t, g_img, p_img)
        if est is not None and prev_pose is not None:
            r = est.vo
            size = r.ground_template_size if r.ground_template_size[0] > 0 else (side, side)
            ts, tv = true_shift(rig.ground, prev_pose, pose, r.ground_template[0], r.ground_template[1], size,
                                prev_att, rig.last_attitude)
            errs.append(math.hypot(r.ds_px - ts, r.dv_px - tv) if r.ground_score > -1 else float("inf"))
            flagged.append(bool(r.ground_reject))
            reasons.append(r.ground_reject)
            times.append(1000.0 * r.compute_time_s)
        prev_pose = pose.copy()
        prev_att = rig.last_attitude
    final = loc.on_encoders(angle)
    return _row(terrain_name, speed, motion, errs, flagged, reasons, times, final, pose, dist)


def _fmt(x: Any, f: str = "{:.2f}") -> str:
    return "-" if x is None else f.format(x)


def main(out_dir: Path, seed: int = 0, quiet: bool = False, terrain: list[str] | None = None,
         speeds: list[float] | None = None, frames: int = FRAMES, calibration: str = "perfect",
         profile: str | None = None) -> int:
    from tqdm import tqdm

    from fitorobot_nav.app.launch import load_config, load_terrain
    from fitorobot_nav.core.sim.camera_rig import make_scene
    from fitorobot_nav.params import ConfigError

    if not 1 <= frames <= 100000:
        raise ConfigError(f"--frames {frames} out of range [1, 100000]")
    terrains = tuple(terrain or TERRAINS)
    speeds_ = tuple(speeds or SPEEDS)
    for v in speeds_:
        if not (0.0 < v <= 2.5):
            raise ConfigError(f"--speeds: {v} is outside (0, 2.5] m/s")
    cfg = load_config(None, profile)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    jobs = [(te, v, mo) for te in terrains for v in speeds_ for mo in MOTIONS]
    scenes: dict[str, Any] = {}
    for te, v, mo in tqdm(jobs, desc="vo-speed", disable=quiet or None):
        if te not in scenes:
            scenes[te] = make_scene(load_terrain(te).texture, cfg.plant.cameras)
        rows.append(drive(te, v, mo, seed, frames, cfg, scenes[te], calibration=calibration))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps({"rows": rows, "seed": seed, "frames_per_cell": frames,
                                                      "bad_px": BAD_PX, "curve_radius_m": CURVE_RADIUS_M,
                                                      "calibration": calibration,
                                                      "oracle": rows[0]["oracle"] if rows else ""}, indent=2) + "\n")
    lines = ["# VO speed range by accuracy", "",
             f"Seed {seed}, {frames} frame pairs per cell at Ts = {cfg.plant.cameras.frame_period_s} s, VO+VC with "
             f"the encoder prediction, the stack's camera effects and chassis motion, {calibration} calibration; "
             f"curve radius {CURVE_RADIUS_M} m. "
             f"Bad: more than {BAD_PX:g} px off the renderer's true shift (oracle, scoring only).", "",
             "| terrain | speed m/s | motion | bad fraction | bad recall | false reject fraction | "
             "bad unflagged fraction | relative path error % | ms/frame | rejected by reason |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rej = ", ".join(f"{k} {n}" for k, n in r["rejected"].items()) or "-"
        lines.append(f"| {r['terrain']} | {r['speed_mps']:.2f} | {r['motion']} | {r['bad_fraction']:.3f} | "
                     f"{_fmt(r['bad_recall'])} | {r['false_reject_fraction']:.3f} | {r['bad_unflagged_fraction']:.3f} | "
                     f"{r['relative_path_error_pct']:.2f} | {r['frame_ms_median']:.2f} | {rej} |")
    (out_dir / "results.md").write_text("\n".join(lines) + "\n")
    _plot(rows, out_dir / "vo_speed.png")
    print("\n".join(lines))
    print(f"  ({time.perf_counter() - t0:.0f} s)")
    return 0


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for te in dict.fromkeys(r["terrain"] for r in rows):
        for mo, ls in (("straight", "-"), ("curve", "--")):
            sel = [r for r in rows if r["terrain"] == te and r["motion"] == mo]
            if not sel:
                continue
            v = [r["speed_mps"] for r in sel]
            axes[0].plot(v, [r["relative_path_error_pct"] for r in sel], ls, marker="o", label=f"{te} {mo}")
            axes[1].plot(v, [r["bad_fraction"] for r in sel], ls, marker="o", label=f"{te} {mo}")
            axes[2].plot(v, [np.nan if r["bad_recall"] is None else r["bad_recall"] for r in sel], ls, marker="o",
                         label=f"{te} {mo}")
    for ax, t in zip(axes, ("relative path error %", "bad fraction (oracle)", "bad recall (oracle)")):
        ax.set_xlabel("speed [m/s]")
        ax.set_title(t)
        ax.grid(True, alpha=0.3)
    axes[0].set_yscale("log")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
