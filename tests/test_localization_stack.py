"""Vision localisation in the closed loop: every controller on VO+VC, slip estimates,
and behaviour above the blur limit (lost frames, never NaN, the robot keeps going)."""

import dataclasses
import math

import numpy as np
import pytest

from fitorobot_nav.app.launch import RunOptions, load_config, run
from fitorobot_nav.core.control.registry import controller_names
from fitorobot_nav.core.planning import Scenario, Segment

FOLLOWERS = ("rpp", "mppi")  # Nav2's path followers (issue 24): judged against the path, not the reference


@pytest.mark.parametrize("controller", controller_names(variants=False))
def test_every_controller_runs_on_vo_vc(controller):
    if controller in FOLLOWERS:  # 25 s of the circle: the localisation part is what this test is about
        r = run(RunOptions(scenario="circle", controller=controller, terrain="gravel", localization="vo-vc", seed=2,
                           duration=25.0))
        s = r.summary
        assert s["vision"]["frames"] > 100 and s["vision"]["lost_frames"] == 0
        assert s["localization"]["mean_position_error_m"] < 0.2
        # measured mean |cross-track| 0.030 m (rpp), 0.061 m (mppi) on the fused default, seed 0
        assert s["path"]["mean_abs_cross_track_m"] < 0.2 and s["path"]["progress_m"] > 8.0
        assert np.all(np.isfinite(r.table["x_est"]))
        return
    r = run(RunOptions(scenario="circle", controller=controller, terrain="gravel", localization="vo-vc", seed=2))
    s = r.summary
    assert s["vision"]["frames"] > 150 and s["vision"]["lost_frames"] == 0
    # measured 0.101 m (fl) with the chassis-riding, mis-calibrated cameras on the dynamic plant
    assert s["localization"]["mean_position_error_m"] < 0.2
    # on the dynamic plant (lateral skid, the skid-steer's wider effective gauge) measured
    # mean |e_y| 0.166 m (oc), 0.076 m (fl), under 0.05 m (lmi)
    ey_limit = {"oc": 0.35, "fl": 0.16}.get(controller, 0.1)
    assert s["tracking"]["mean_abs_ey_m"] < ey_limit and s["tracking"]["mean_abs_ex_m"] < 0.15
    assert s["plant"]["model"] == "terramechanics" and s["slip"]["source"] == "vision"
    assert np.all(np.isfinite(r.table["x_est"]))


@pytest.mark.parametrize("terrain", ["gravel", "sand"])
def test_estimated_slip_is_within_1_5_points(terrain):
    s = run(RunOptions(scenario="u-shape", controller="fl", terrain=terrain, localization="vo-vc", seed=5)).summary["slip"]
    true = 0.5 * (s["true_mean_right_pct"] + s["true_mean_left_pct"])
    assert abs(s["estimated_mean_pct"] - true) <= 1.5


def test_above_the_blur_limit_frames_are_lost_but_the_robot_keeps_going():
    cfg = load_config()
    scenario = Scenario("fast", (Segment(1.6, 1.6, length_m=30.0),), accel=0.8)
    r = run(RunOptions(controller="fl", terrain="sand", localization="vo-vc", seed=1), cfg=cfg, scenario_override=scenario)
    v = r.summary["vision"]
    assert v["lost_frames"] >= 5  # reported, not hidden
    # every frame not used is counted by reason (issue 11): the lost ones and the integrity rejections
    assert v["rejected_by_reason"]["lost"] >= v["lost_frames"] and v["flagged_frames"] >= v["lost_frames"]
    assert np.all(np.isfinite(r.table["x_est"])) and np.all(np.isfinite(r.table["v_r_cmd"]))
    assert r.summary["distance_m"] > 25.0  # the controller kept driving on the encoder fallback
    assert r.summary["faults"]["rejected_messages"] == 0


def test_vo_heading_from_the_ground_camera_is_worse_than_the_compass():
    res = {m: run(RunOptions(scenario="u-shape", controller="fl", terrain="gravel", localization=m, seed=0,
                             duration=60.0)).summary["localization"] for m in ("vo", "vo-vc")}
    assert res["vo-vc"]["mean_abs_heading_error_deg"] < res["vo"]["mean_abs_heading_error_deg"]


def _known_slip_drive(rig_params):
    from fitorobot_nav.core.estimation.vision_localizer import VisionLocalizer
    from fitorobot_nav.core.models import RobotParams
    from fitorobot_nav.core.sim.camera_rig import CameraRig, make_scene
    from fitorobot_nav.core.sim.plant import PlantState
    from fitorobot_nav.core.vision import SlipParams, VOParams

    robot, vo = RobotParams(), VOParams(method="vo-vc")
    rig = CameraRig(rig_params, vo.ground_camera, vo.pan_camera, make_scene("gravel", rig_params), robot.b)
    loc = VisionLocalizer(vo, SlipParams(), robot)
    rng = np.random.default_rng(0)
    v, i, dt = 0.5, 0.1, 0.2
    for k in range(60):
        x = v * dt * k
        loc.on_encoders(np.full(2, x / (1 - i) / robot.rho))  # theoretical distance = real / (1 - i)
        st = PlantState(t=k * dt, pose=np.array([x, 0.0, 0.0]), track_speed=np.full(2, v / (1 - i)),
                        sprocket_angle=np.zeros(2), slip=np.full(2, i))
        for _ in range(20):
            rig.advance(st, 0.01)
        loc.on_frame(k * dt, *rig.measure(st, rng))
    pose = loc.on_encoders(np.full(2, v * dt * 59 / (1 - i) / robot.rho))
    return loc.slip, pose, (v, i, dt)


def test_vision_localizer_core_recovers_a_known_slip():
    """Core only: frames of a straight drive at 0.5 m/s whose encoders turn 1/(1 - 0.1) faster,
    seen by perfectly calibrated cameras on a level chassis."""
    from fitorobot_nav.core.sim.camera_rig import CalibrationErrorParams, CameraRigParams
    from fitorobot_nav.core.sim.suspension import SuspensionParams

    perfect = CameraRigParams(calibration_error=CalibrationErrorParams.none(), suspension=SuspensionParams(enabled=False))
    slip, pose, (v, i, dt) = _known_slip_drive(perfect)
    assert slip == pytest.approx((i, i), abs=0.005)
    assert pose[0] == pytest.approx(v * dt * 59, rel=2e-3) and abs(pose[1]) < 0.02


def test_default_miscalibration_biases_the_vision_slip():
    """The default cameras (true Z 5 mm lower, focal lengths 0.5 % longer, moving chassis) make the
    VO distance k = (fx_t / fx_c)(Z_c / Z_t) = 1.0154 too long, so (2.1) gives 1 - (1 - i) k."""
    from fitorobot_nav.core.sim.camera_rig import CalibrationErrorParams, CameraRigParams
    from fitorobot_nav.core.vision import GroundCameraGeometry

    g = GroundCameraGeometry()
    t = CalibrationErrorParams().true_ground(g)
    k = (t.fx / g.fx) * (g.height_m / t.height_m)
    slip, pose, (v, i, dt) = _known_slip_drive(CameraRigParams())
    assert slip == pytest.approx((1 - (1 - i) * k,) * 2, abs=0.005)  # 0.086, not 0.1
    assert pose[0] == pytest.approx(v * dt * 59 * k, rel=3e-3)


def _skid_turn(prior: float, learn: bool = True):
    """VO only (no compass): 4 s straight at 0.4 m/s (the slip's std shrinks to its floor), then
    a left turn whose true yaw rate is 0.68 of what the tracks' speed difference says through
    (2.5): a skid-steered robot's turn (docs/plant.md: effective gauge 1.47 b). Perfect, level
    cameras; the encoders see the tracks."""
    from fitorobot_nav.core.estimation.vision_localizer import VisionLocalizer
    from fitorobot_nav.core.models import RobotParams
    from fitorobot_nav.core.sim.camera_rig import CalibrationErrorParams, CameraRig, CameraRigParams, make_scene
    from fitorobot_nav.core.sim.plant import PlantState
    from fitorobot_nav.core.sim.suspension import SuspensionParams
    from fitorobot_nav.core.vision import SlipParams, VOParams

    robot = RobotParams()
    vo = dataclasses.replace(VOParams(method="vo"), prediction_turn_prior=prior, prediction_turn_learn=learn)
    rig_p = CameraRigParams(calibration_error=CalibrationErrorParams.none(), suspension=SuspensionParams(enabled=False))
    rig = CameraRig(rig_p, vo.ground_camera, vo.pan_camera, make_scene("gravel", rig_p), robot.b)
    loc = VisionLocalizer(vo, SlipParams(), robot)
    rng = np.random.default_rng(0)
    v, ratio, dt = 0.4, 0.68, 0.2
    pose, phi = np.zeros(3), np.zeros(2)
    est, turned = None, 0.0
    for k in range(50):
        w = 0.0 if k < 20 else 0.2
        w_enc = w / ratio
        track = np.array([v + 0.5 * robot.b * w_enc, v - 0.5 * robot.b * w_enc])  # right, left
        loc.on_encoders(phi.copy())
        st = PlantState(t=k * dt, pose=pose.copy(), track_speed=track, sprocket_angle=phi.copy(),
                        slip=np.zeros(2), body_velocity=np.array([v, 0.0, w]))
        r = loc.on_frame(k * dt, *rig.measure(st, rng))
        est = r.vo if r is not None else est
        turned = pose[2]  # the true heading at this frame
        c, s_ = math.cos(pose[2] + 0.5 * w * dt), math.sin(pose[2] + 0.5 * w * dt)
        pose = pose + np.array([v * dt * c, v * dt * s_, w * dt])
        phi = phi + track * dt / robot.rho
    return est, turned, loc


def test_the_encoder_gate_learns_the_skid_steer_turn():
    est, heading, loc = _skid_turn(0.3)  # the default prior
    turn, _ = loc._prediction_turn()
    # ORACLE: the true ratio is 0.68; the VO's own (3.10) turn, which the ratio is learnt
    # from, reads 7 % short here: measured 0.635
    assert turn == pytest.approx(0.68, abs=0.1)
    assert est.reject_counts["encoder"] == 0
    # measured -0.079 rad after a 1.16 rad turn: (3.10)'s own shortfall, never an over-turn
    assert -0.16 < est.theta - heading < 0.0
    # control: without the turn's uncertainty (the prior 0, and no ratio learnt before the turn)
    # the gate rejects the camera in the turn and the VO falls back on the encoders, which
    # over-turn by 1 / 0.68: measured 9 rejections, +0.116 rad
    est0, heading0, _ = _skid_turn(0.0)
    assert est0.reject_counts["encoder"] >= 5
    assert est0.theta - heading0 > 0.05
    # the book profile's switch: the encoders' turn as it is, nothing learnt
    _, _, loc_book = _skid_turn(0.3, learn=False)
    assert loc_book._prediction_turn() == (1.0, 0.0)
