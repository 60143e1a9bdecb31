"""Table 2.1 in simulation: dead reckoning with the extended model (EKM, measured
slip) against the classic model (CKM), over an open-loop (driven, not controlled)
20 m run on each terrain.

The robot is 'teleoperated': the PI track loops follow a fixed speed profile
(0 -> 0.9 m/s with gentle turns, as the book's 0-1.2 m/s manual drive) with no
motion controller. Both models integrate the encoder track speeds with the
book's Ts = 0.25 s (Section 2.7.2); the EKM also uses the measured slip.

Slip is measured as the book measured it (``slip_source="radar"``, the default): the
Doppler radar's forward speed (low-pass 0.70 s) against each track's encoder speed
(low-pass 0.78 s) through (2.1), biased per track on curves, unusable below 0.4 m/s
(the EKM then holds the last usable value). The median slip is that of the raw (2.1)
ratio of both tracks over the drive while the tracks move, the start included (where the
radar reads zero, slip reads 100 %, as in the book's Fig. 2.7d). ``slip_source="oracle"``
gives the EKM the true slip plus noise instead (labelled oracle). The plant is the
configured one (default: terramechanics). The error is the Euclidean distance between
the dead-reckoned and the true final positions.

Beyond the book, each drive also dead-reckons a third way from the same sensors: the EKM with
the *signed per-track* slip of the online filter (core/estimation/slip_filter.py) fed by the radar and a
MEMS gyro (core/sim/imu.py), which sees the skid-steer turn that (2.1) with a forward radar
cannot (``ekm_signed_error_m``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.estimation.filters import LowPass, WheelOdometry
from fitorobot_nav.core.estimation.slip import RadarSlipEstimator
from fitorobot_nav.core.estimation.slip_filter import SlipFilterParams, SlipModel, SlipSourcesParams, SlipTracker
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.sim.imu import Gyro, GyroParams
from fitorobot_nav.core.sim.plant import Encoders, PlantParams, make_plant, measured_slip
from fitorobot_nav.core.sim.radar import DopplerRadar, RadarParams
from fitorobot_nav.core.sim.terrain import TerrainParams
from fitorobot_nav.core.sim.terramechanics import VehicleParams
from fitorobot_nav.core.tracks import PIController, PIParams

BOOK = {  # Table 2.1: median slip %, EKM and CKM errors [m]
    "sand": (12.0, 0.73, 2.78),
    "gravel": (4.5, 2.18, 5.46),
    "grass": (8.0, 1.40, 3.64),
    "pavement": (1.15, 1.17, 2.93),
}


@dataclass(frozen=True)
class DriveProfile:
    distance_m: float = 20.0
    cruise_mps: float = 0.9
    accel: float = 0.4
    turn_amplitude: float = 0.08  # track speed difference of the gentle weave [m/s]
    turn_period_s: float = 12.0
    ts_model: float = 0.25  # the book's discretisation period for the models


def setpoints(t: float, travelled: float, p: DriveProfile) -> tuple[float, float]:
    left = p.distance_m - travelled
    v = min(p.cruise_mps, p.accel * t, math.sqrt(max(0.0, 2 * p.accel * left)))
    d = p.turn_amplitude * math.sin(2 * math.pi * t / p.turn_period_s) * min(1.0, v / p.cruise_mps)
    return v + d, v - d


def drive(terrain: TerrainParams, seed: int, robot: RobotParams | None = None,
          profile: DriveProfile | None = None, plant_params: PlantParams | None = None,
          model: str = "terramechanics", vehicle: VehicleParams | None = None,
          radar_params: RadarParams | None = None, slip_source: str = "radar",
          pi_rate_hz: float = 50.0, slip_model: SlipModel | None = None) -> dict[str, Any]:
    robot = robot or RobotParams()
    p = profile or DriveProfile()
    pp = plant_params or PlantParams()
    rng, rng_radar = (np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, j]))) for j in (2, 3))
    plant = make_plant(model, robot, terrain, pp, vehicle, rng)
    radar, est = DopplerRadar(radar_params or RadarParams()), RadarSlipEstimator()
    raw_slips: list[tuple[float, float]] = []
    enc, pi = Encoders(pp.encoder), (PIController(PIParams()), PIController(PIParams()))
    ekm, ckm, slip_lp = WheelOdometry(robot.b), WheelOdometry(robot.b), LowPass(0.78)
    signed = _SignedSlipOdometry(robot, radar_params or RadarParams(), pi_rate_hz, seed, slip_model)
    # the PI loops (and the encoder and radar samples they take) at the track loops' rate on
    # the plant's steps, whatever the physics step
    pi_every = max(1, round(1.0 / (pi_rate_hz * pp.dt)))
    model_every = round(p.ts_model / pp.dt)
    k, effort = 0, np.zeros(2)
    last_enc = enc.read(plant.state.sprocket_angle, rng)
    meas_speed = np.zeros(2)
    enc_at_model = last_enc.copy()
    slips, true_xy, ekm_xy, ckm_xy = [], [], [], []
    t_end = 600.0
    while plant.state.t < t_end:
        s = plant.state
        if k % pi_every == 0:
            e = enc.read(s.sprocket_angle, rng)
            meas_speed = robot.rho * (e - last_enc) / (pi_every * pp.dt)
            last_enc = e
            sp = setpoints(s.t, s.distance, p)
            effort = np.array([pi[j].step(sp[j], meas_speed[j], pi_every * pp.dt)[0] for j in range(2)])
            v_true, w_true = s.real_velocities(robot.b)
            reading = radar.measure(v_true, pi_every * pp.dt, rng_radar)
            signed.pi_step(s.t, e, reading, w_true)
            if slip_source == "oracle":
                i_meas = measured_slip(s.slip, pp.slip_sensor, rng, 0.0 if model == "kinematic" else -0.99)
                slip_f = slip_lp.update(i_meas, pi_every * pp.dt)
            else:
                slip_f = _radar_slip(est, reading, meas_speed, pi_every * pp.dt, raw_slips)
        if k % model_every == 0 and k > 0:
            e = enc.read(s.sprocket_angle, rng)
            v_tr = robot.rho * (e - enc_at_model) / p.ts_model  # mean encoder track speeds over Ts
            enc_at_model = e
            ekm.update(float(v_tr[0]), float(v_tr[1]), p.ts_model, (float(slip_f[0]), float(slip_f[1])))
            ckm.update(float(v_tr[0]), float(v_tr[1]), p.ts_model)
            signed.model_step(v_tr, p.ts_model)
            true_xy.append(s.pose[:2].copy())
            ekm_xy.append(ekm.pose[:2].copy())
            ckm_xy.append(ckm.pose[:2].copy())
            if np.mean(np.abs(s.track_speed)) > 0.05:
                slips.append(s.slip.copy())
            if s.distance >= p.distance_m - 1e-3 and np.all(np.abs(s.track_speed) < 1e-3):
                break
        plant.step(effort)
        k += 1
    return _drive_result(plant.state, ekm, ckm, slips, raw_slips, (true_xy, ekm_xy, ckm_xy), signed.odometry)


class _SignedSlipOdometry:
    """The third dead reckoning of each drive: the EKM with the signed per-track slip of the
    online filter fed by the radar (the same readings as (2.1)) and a MEMS gyro (its own
    Generator, so that the other sequences stay as they were)."""

    def __init__(self, robot: RobotParams, rp: RadarParams, rate_hz: float, seed: int, model: SlipModel | None) -> None:
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 4])))
        self.gyro = Gyro(GyroParams(rate_hz=rate_hz), self.rng)
        self.rp = rp
        self.tracker = SlipTracker(SlipFilterParams(), SlipSourcesParams(), robot.b, robot.rho, timed=True, model=model)
        self.odometry = WheelOdometry(robot.b)

    def pi_step(self, t: float, angles: np.ndarray, radar_reading: float, w_true: float) -> None:
        rp = self.rp
        self.tracker.add_radar(radar_reading, max((rp.noise_std ** 2 + rp.multipath_std ** 2) * radar_reading ** 2, 1e-12))
        self.tracker.add_gyro(float(self.gyro.measure(np.array([0.0, 0.0, w_true]), self.rng)[2]),
                              self.gyro.sample_std ** 2)
        self.tracker.on_encoders(t, angles)

    def model_step(self, v_tr: np.ndarray, ts: float) -> None:
        f = self.tracker.last
        self.odometry.update(float(v_tr[0]), float(v_tr[1]), ts, (f.i_r, f.i_l) if self.tracker.updates else (0.0, 0.0))


def _radar_slip(est: Any, reading: float, meas_speed: np.ndarray, dt: float,
                raw_slips: list[tuple[float, float]]) -> np.ndarray:
    """One PI period of the radar slip source: the radar's forward speed and the encoders
    through (2.1); the raw slips kept (while moving) for the measured median."""
    est.update_radar(reading, dt)
    est.update_encoders(float(meas_speed[0]), float(meas_speed[1]), dt)
    r = est.estimate()
    if np.mean(np.abs(meas_speed)) > 0.05:
        raw_slips.append(r.raw)
    return np.asarray(r.slip)


def _drive_result(state: Any, ekm: WheelOdometry, ckm: WheelOdometry, slips: list[np.ndarray],
                  raw_slips: list[tuple[float, float]], paths: tuple[list[Any], list[Any], list[Any]],
                  ekm_signed: WheelOdometry) -> dict[str, Any]:
    final = state.pose[:2]
    sl = np.asarray(slips)
    measured = np.asarray(raw_slips) if raw_slips else sl
    return {
        "median_slip_pct": float(100 * np.median(measured)),  # as measured (radar + (2.1)), or true (oracle)
        "true_median_slip_pct": float(100 * np.median(sl)),
        "ekm_error_m": float(np.hypot(*(ekm.pose[:2] - final))),
        "ckm_error_m": float(np.hypot(*(ckm.pose[:2] - final))),
        "ekm_signed_error_m": float(np.hypot(*(ekm_signed.pose[:2] - final))),
        "distance_m": float(state.distance),
        "paths": {"true": np.asarray(paths[0]), "ekm": np.asarray(paths[1]), "ckm": np.asarray(paths[2])},
    }


def _markdown(results: dict[str, Any], model: str, label: str) -> list[str]:
    """results.md's table: the book's rows (radar slip (2.1)) and the signed radar+gyro slip beside them."""
    lines = ["# EKM vs CKM dead reckoning over 20 m (Table 2.1 in simulation)", "",
             f"Plant: {model}; slip: {label}. Mean over seeds {results['seeds']}. "
             "Book values from the physical Fitorobot (Table 2.1). The last two columns: the EKM with the signed "
             "per-track slip of the online filter on the same radar and a MEMS gyro (docs/slip.md), beyond the book.", "",
             "| terrain | median slip % measured (sim / book) | true median slip % | EKM error m (sim / book) | "
             "CKM error m (sim / book) | EKM/CKM (sim / book) | EKM, signed slip (radar + gyro filter) m | its EKM/CKM |",
             "|---|---|---|---|---|---|---|---|"]
    for t, r in results["terrains"].items():
        bs, be, bc = BOOK[t]
        lines.append(f"| {t} | {r['median_slip_pct']:.2f} / {bs} | {r['true_median_slip_pct']:.2f} | "
                     f"{r['ekm_error_m']:.3f} / {be} | {r['ckm_error_m']:.3f} / {bc} | {r['ekm_over_ckm']:.2f} / {be / bc:.2f} | "
                     f"{r['ekm_signed_error_m']:.3f} | {r['ekm_signed_over_ckm']:.2f} |")
    return lines


def drive_task(task: tuple[str, int, str | None, str, str | None]) -> dict[str, Any]:
    """One open-loop drive (top-level: runs in a worker process): (terrain, seed, config, slip
    source, profile)."""
    from fitorobot_nav.app.launch import load_config, load_terrain

    terrain, s, config, slip_source, profile = task
    cfg = load_config(config, profile)
    return drive(load_terrain(terrain), s, cfg.robot, plant_params=cfg.plant.plant, model=cfg.plant.model,
                 vehicle=cfg.plant.vehicle, radar_params=cfg.plant.radar, slip_source=slip_source,
                 pi_rate_hz=cfg.track_loops.rate_hz, slip_model=cfg.localiser.slip_model)


def main(out_dir: Path, seed: int = 0, quiet: bool = False, n_seeds: int = 5, jobs: int | None = None,
         slip_source: str = "radar", config: str | None = None, profile: str | None = None) -> int:
    from fitorobot_nav.app.experiments.parallel import run_tasks
    from fitorobot_nav.app.launch import TERRAINS, load_config
    from fitorobot_nav.params import ConfigError
    from fitorobot_nav.reporting.plots import bar_chart, plot_paths

    if slip_source == "auto":
        slip_source = "radar"
    if slip_source not in ("radar", "oracle"):
        raise ConfigError(f"experiment ekm-vs-ckm: --slip-source {slip_source!r} is not one of: radar, oracle "
                          "(the drive has no cameras)")
    cfg = load_config(config, profile)
    model = cfg.plant.model
    label = "ORACLE slip (true slip + noise)" if slip_source == "oracle" else "radar slip (2.1)"
    results: dict[str, Any] = {"terrains": {}, "seeds": list(range(seed, seed + n_seeds)),
                               "plant_model": model, "slip_source": slip_source,
                               "method": "mean over seeds of the final Euclidean error over an open-loop 20 m drive"}
    tasks = [(t, s) for t in TERRAINS for s in results["seeds"]]
    per: dict[str, list[dict[str, Any]]] = {t: [] for t in TERRAINS}
    drives = [(t, s, config, slip_source, profile) for t, s in tasks]
    for (terrain, _), res in zip(tasks, run_tasks(drive_task, drives, jobs=jobs, desc="ekm-vs-ckm", quiet=quiet)):
        per[terrain].append(res)
    for terrain in TERRAINS:
        runs = per[terrain]
        ek = float(np.mean([r["ekm_error_m"] for r in runs]))
        ck = float(np.mean([r["ckm_error_m"] for r in runs]))
        ef = float(np.mean([r["ekm_signed_error_m"] for r in runs]))
        results["terrains"][terrain] = {
            "median_slip_pct": float(np.median([r["median_slip_pct"] for r in runs])),
            "true_median_slip_pct": float(np.median([r["true_median_slip_pct"] for r in runs])),
            "ekm_error_m": ek, "ckm_error_m": ck, "ekm_over_ckm": ek / ck if ck > 0 else float("nan"),
            "ekm_signed_error_m": ef, "ekm_signed_over_ckm": ef / ck if ck > 0 else float("nan"),
            "distance_m": float(np.mean([r["distance_m"] for r in runs])),
            "per_seed": [{k: r[k] for k in ("median_slip_pct", "true_median_slip_pct", "ekm_error_m", "ckm_error_m",
                                            "ekm_signed_error_m")}
                         for r in runs],
        }
        plot_paths(runs[0]["paths"], f"Dead reckoning on {terrain} (cf. Figs 2.7-2.10)", out_dir / f"paths_{terrain}.png")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = _markdown(results, model, label)
    (out_dir / "results.md").write_text("\n".join(lines) + "\n")
    bar_chart(list(TERRAINS), {"EKM": [results["terrains"][t]["ekm_error_m"] for t in TERRAINS],
                               "CKM": [results["terrains"][t]["ckm_error_m"] for t in TERRAINS]},
              "final position error [m]", f"EKM vs CKM over 20 m ({model}, {slip_source})", out_dir / "ekm_vs_ckm.png")
    print("\n".join(lines))
    return 0
