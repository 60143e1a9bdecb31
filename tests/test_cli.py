"""The command-line contract: outputs, keys, and error handling."""

import json

import pytest
from conftest import count_colour

from fitorobot_nav.app.cli import main

SUMMARY_KEYS = {"scenario", "controller", "terrain", "localization", "transport", "seed", "sim_time_s",
                "wall_time_s", "distance_m", "tracking", "slip", "compute", "constraints", "faults"}
TRACKING_KEYS = {"mean_ex_m", "std_ex_m", "mean_ey_m", "std_ey_m", "mean_eth_deg", "std_eth_deg",
                 "mean_abs_ex_m", "mean_abs_ey_m", "mean_abs_eth_deg", "max_abs_ey_m"}


def test_run_writes_the_contract(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--scenario", "u-shape", "--controller", "oc", "--terrain", "sand",
                 "--localization", "wheel-odometry", "--duration", "20", "--seed", "4", "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert set(s["tracking"]) == TRACKING_KEYS
    assert {"mean_position_error_m", "final_position_error_m", "relative_error_pct", "mean_abs_heading_error_deg"} <= set(s["localization"])
    assert set(s["slip"]) == {"source", "true_mean_right_pct", "true_mean_left_pct", "estimated_mean_pct",
                              "mae_right_pp", "mae_left_pp", "sign_ok_right", "sign_ok_left",
                              "messages", "held_messages", "invalid_messages"}
    assert s["slip"]["source"] == "radar"  # the default without cameras; never the oracle unless asked
    assert s["plant"]["model"] == "terramechanics"
    assert {"mean_abs_lateral_velocity_mps", "max_abs_sideslip_deg"} <= set(s["plant"])
    assert {"controller_ms_median", "controller_ms_p99"} <= set(s["compute"])
    assert set(s["constraints"]) == {"state_violations", "input_violations"}
    assert set(s["faults"]) == {"rejected_messages", "command_timeouts", "evaluation_rejected_messages",
                                "frozen_truth_samples"}
    assert (s["scenario"], s["controller"], s["terrain"], s["localization"]["method"], s["seed"]) == ("u-shape", "oc", "sand", "wheel-odometry", 4)
    assert s["sim_time_s"] == 20.0 and 0 < s["distance_m"] < 20 * 0.31
    # wheel odometry ignores the slip: a real localisation error (measured 0.026 m in
    # 20 s on the dynamic plant's sand, whose slip at these speeds is small)
    assert s["localization"]["final_position_error_m"] > 0.01
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert {"t", "x_ref", "x_true", "x_est", "e_x", "slip_r_true", "v_r_cmd", "v_r_meas", "v_y_true"} <= set(header)
    # each figure shows its curves: the robot's path (blue), the errors (C0), the commands (red)
    blue, c0, red = (0.0, 0.0, 1.0), (0.12, 0.47, 0.71), (1.0, 0.0, 0.0)
    for png, colour in (("trajectory.png", blue), ("errors.png", c0), ("track_speeds.png", red)):
        assert count_colour(out / png, colour) > 200, png  # 677 / 6095 / 1587 px on an 8 s default run
    assert "mean |e_x|" in capsys.readouterr().out


def test_bad_option_exits_2(tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("track_loops: {ros__parameters: {timeout_s: 0}}\n")
    assert main(["run", "--config", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "track_loops.timeout_s' = 0 is out of range [0.01, 60.0]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--terrain", "mud"])


def test_experiment_ekm_vs_ckm_on_the_book_model(tmp_path):
    """On the kinematic plant (the EKM is the plant's own model) with radar slip, the EKM
    beats the CKM everywhere; docs/results.md has the dynamic plant's figures."""
    from fitorobot_nav.app.launch import config_dir

    out = tmp_path / "ekm"
    assert main(["experiment", "ekm-vs-ckm", "--out", str(out), "--quiet",
                 "--config", str(config_dir() / "plants" / "kinematic.yaml")]) == 0
    r = json.loads((out / "results.json").read_text())
    assert set(r["terrains"]) == {"sand", "gravel", "grass", "pavement"}
    assert (r["plant_model"], r["slip_source"]) == ("kinematic", "radar")
    # measured EKM/CKM 0.38 (sand), 0.65 (gravel), 0.45 (grass), 0.93 (pavement): the radar's
    # multipath error costs the EKM about 0.7 m, which the small slip of pavement cannot repay
    ratio = {t: v["ekm_error_m"] / v["ckm_error_m"] for t, v in r["terrains"].items()}
    assert ratio["sand"] <= 0.6 and ratio["grass"] <= 0.7 and max(ratio.values()) <= 1.1, ratio
    assert r["terrains"]["sand"]["true_median_slip_pct"] == pytest.approx(12.0, abs=1.0)
    assert (out / "results.md").read_text().count("|") > 20


def test_experiment_ekm_vs_ckm_dynamic_plant_schema(tmp_path):
    from fitorobot_nav.app.experiments import ekm_vs_ckm

    assert ekm_vs_ckm.main(out_dir=tmp_path, n_seeds=1, quiet=True) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert (r["plant_model"], r["slip_source"]) == ("terramechanics", "radar")
    assert all(0.0 < v["median_slip_pct"] < 100.0 and v["ckm_error_m"] > 0 for v in r["terrains"].values())
    assert "radar slip" in (tmp_path / "results.md").read_text()


def test_experiment_controllers_schema(tmp_path):
    from fitorobot_nav.app.experiments import controllers

    out = tmp_path / "ctl"
    assert controllers.main(out_dir=out, n_seeds=1, quiet=True, controllers=["oc", "fl"], with_vision=False) == 0
    r = json.loads((out / "results.json").read_text())
    assert len(r["runs"]) == 2 * 2 * 2
    for row in r["runs"]:
        assert {"scenario", "controller", "terrain", "tracking", "compute"} <= set(row)
        assert set(row["tracking"]) == TRACKING_KEYS


def test_bench_quick(tmp_path):
    assert main(["bench", "--out", str(tmp_path), "--quick"]) == 0
    b = json.loads((tmp_path / "bench.json").read_text())
    for k in ("controller.oc.step", "controller.fl.step", "run.circle.wall"):
        assert set(b["entries"][k]) == {"median_ms", "p99_ms", "n"} and b["entries"][k]["median_ms"] > 0
    assert b["ratios"]["run.realtime_factor"] > 0  # present; how fast is bench's business, not a test's
    # issue 16: the fused filter's step beside the VO's frame pair, the default run with fused and vo-vc
    for k in ("localiser.fused.predict", "localiser.fused.window", "localiser.fused.step", "vo.frame_pair",
              "run.circle.wall.fused", "run.circle.wall.vo-vc"):
        assert b["entries"][k]["median_ms"] > 0
    assert b["entries"]["localiser.fused.predict"]["n"] == 10 * b["entries"]["localiser.fused.window"]["n"]
    rat = b["ratios"]
    assert rat["run.realtime_factor"] == rat["run.realtime_factor.fused"]  # fused is the default
    # --quick: one pair of runs, so the pairs' median ratio is the two factors' ratio
    assert rat["run.realtime_factor.fused_over_vo-vc"] == pytest.approx(
        rat["run.realtime_factor.fused"] / rat["run.realtime_factor.vo-vc"])
    assert rat["localiser.fused.step_over_vo.frame_pair"] == pytest.approx(
        b["entries"]["localiser.fused.step"]["median_ms"] / b["entries"]["vo.frame_pair"]["median_ms"])
    # the synthetic drive's measurements agree with the filter: every timed window fuses all four
    # (a gated one would time a cheaper window)
    assert rat["localiser.fused.windows_with_all_four"] == 1.0
    # the whole command includes its own simulation loop and more (start-up, figures)
    assert b["entries"]["cli.run.default.outside_simulation"]["median_ms"] > 0
    assert b["ratios"]["cli.run.default_over_its_simulation"] > 1.0


def test_bench_only_runs_the_named_providers(tmp_path, capsys):
    from fitorobot_nav.app.bench import PROVIDERS

    assert main(["bench", "--out", str(tmp_path), "--quick", "--only", "linear", "fused"]) == 0
    b = json.loads((tmp_path / "bench.json").read_text())
    assert {k.split(".")[0] for k in b["entries"]} == {"controller", "localiser"}
    assert "localiser.fused.step_over_vo.frame_pair" not in b["ratios"]  # vo did not run
    assert main(["bench", "--out", str(tmp_path / "x"), "--only", "fused", "gpu"]) == 2
    assert "--only: 'gpu' is not a provider; allowed: transport, linear" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in PROVIDERS)  # the help lists every provider


def test_ekm_vs_ckm_drive_does_not_depend_on_the_physics_step():
    """The open-loop drive samples the encoders and the radar, and runs the PI loops, at the
    track loops' rate whatever plant.dt is (it once assumed a 100 Hz plant: at 20 ms its PI and
    sensors ran at 25 Hz and the measured median slip fell from 1.99 % to 0.87 %)."""
    from fitorobot_nav.app.experiments.ekm_vs_ckm import drive
    from fitorobot_nav.app.launch import load_config, load_terrain
    from fitorobot_nav.core.sim.plant import PlantParams

    cfg = load_config()
    r = {dt: drive(load_terrain("sand"), 0, cfg.robot, plant_params=PlantParams(dt=dt), model="terramechanics",
                   vehicle=cfg.plant.vehicle, radar_params=cfg.plant.radar, pi_rate_hz=cfg.track_loops.rate_hz)
         for dt in (0.01, 0.02)}
    # measured: 1.988 / 1.990 % measured median, 3.690 / 3.711 m EKM error (seed 0)
    assert r[0.02]["median_slip_pct"] == pytest.approx(r[0.01]["median_slip_pct"], rel=0.05)
    assert r[0.02]["ekm_error_m"] == pytest.approx(r[0.01]["ekm_error_m"], rel=0.03)
