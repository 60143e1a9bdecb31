"""``experiment calibrate``: learn the skid-steer slip model and the camera's scale on a
calibration drive, for runs that must do without a camera (wheel odometry) or without a radar.

The drive is the ``calibration`` scenario (a figure of eight at 0.6 m/s) with the default
sensors: VO+VC, the Doppler radar and the gyro feed the signed slip filter
(core/estimation/slip_filter.py), exactly as in a run; no simulation truth is read. What the filter
learnt is written as a configuration overlay, ``calibration.yaml``:
- ``localiser.slip_model`` {i0, chi}: the tracks' common slip and the effective gauge ratio
  (ICRs at +-chi b / 2), least squares over the filter's valid updates
  (:class:`SlipModelFit`); ``--localization wheel-odometry`` with
  ``wheel_odometry_slip: model`` dead-reckons with it;
- ``localiser.slip_filter.scale_prior`` / ``scale_std``: the ground camera's scale error as
  the radar saw it, so that a run without a usable radar (below 0.4 m/s) starts from it.
Use it with ``fitorobot-nav run --config DIR/calibration.yaml``. The slip model depends on the
soil (calibrate per terrain); the scale on the camera's mounting (and the sinkage).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import yaml


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Extra command-line options of ``experiment calibrate`` (see cli.py)."""
    from fitorobot_nav.app.launch import SCENARIOS, TERRAINS

    p.add_argument("--terrain", default="gravel", choices=TERRAINS, help="terrain of the calibration drive (default gravel)")
    p.add_argument("--scenario", default="calibration", choices=SCENARIOS, help="the drive (default: calibration, a figure of eight)")


def calibrate(terrain: str, scenario: str = "calibration", seed: int = 0, config: str | None = None,
              profile: str | None = None) -> dict[str, Any]:
    from fitorobot_nav.app.launch import RunOptions, load_config, run
    from fitorobot_nav.params import ConfigError

    cfg = load_config(config, profile)
    nodes: dict[str, Any] = {}
    opts = RunOptions(scenario=scenario, terrain=terrain, localization="vo-vc", seed=seed, config=config,
                      profile=profile)
    res = run(opts, cfg, nodes_out=nodes)
    tracker = getattr(nodes.get("localiser"), "tracker", None)
    if tracker is None:
        raise ConfigError("experiment calibrate: the localiser runs no slip filter "
                          "(localiser.slip_sources.estimator must be 'filter' and the slip source vision)")
    model = tracker.fit.model()
    if model is None:
        raise ConfigError(f"experiment calibrate: the drive {scenario!r} did not turn enough to fit the slip model")
    est = tracker.last
    return {
        "terrain": terrain, "scenario": scenario, "seed": seed,
        "slip_model": {"i0": model.i0, "chi": model.chi, "samples": model.samples},
        "scale_error": est.scale_error, "scale_std": est.scale_std,
        "gyro_bias_rps": est.gyro_bias, "filter_updates": tracker.updates,
        "rejected": dict(tracker.filter.rejected_counts), "distance_m": res.summary["distance_m"],
    }


def main(out_dir: Path, seed: int = 0, quiet: bool = False, terrain: str = "gravel", scenario: str = "calibration",
         config: str | None = None, profile: str | None = None) -> int:
    r = calibrate(terrain, scenario, seed, config, profile)
    overlay = {"localiser": {"ros__parameters": {
        "slip_model": r["slip_model"],
        # the camera's scale as the radar saw it; its std is at least 0.2 % (sinkage differs by soil)
        "slip_filter": {"scale_prior": round(r["scale_error"], 6), "scale_std": round(max(r["scale_std"], 0.002), 6)},
    }}}
    out_dir.mkdir(parents=True, exist_ok=True)
    head = (f"# fitorobot-nav experiment calibrate: {r['scenario']} on {r['terrain']}, seed {seed}, "
            f"{r['distance_m']:.1f} m, {r['filter_updates']} filter updates.\n"
            "# Learnt by the signed slip filter from VO+VC, radar and gyro (no simulation truth).\n")
    (out_dir / "calibration.yaml").write_text(head + yaml.safe_dump(overlay, sort_keys=False))
    (out_dir / "results.json").write_text(json.dumps(r, indent=2) + "\n")
    m = r["slip_model"]
    print(f"calibration on {r['terrain']} ({r['scenario']}, {r['distance_m']:.1f} m): i0 {100 * m['i0']:.2f} %, "
          f"chi {m['chi']:.3f} ({m['samples']} updates), camera scale error {100 * r['scale_error']:+.2f} % "
          f"+- {100 * r['scale_std']:.2f} %, gyro bias {math.degrees(r['gyro_bias_rps']):+.3f} deg/s")
    return 0
