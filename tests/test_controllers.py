"""Controllers: closed-form checks, convergence from an offset start (every
registered controller), and the book's slip-compensation claims on the simulated plant."""

import math

import numpy as np
import pytest

from fitorobot_nav.app.launch import RunOptions, config_dir, run
from fitorobot_nav.core.control.base import ControllerContext, ReferenceState, SlipEstimate
from fitorobot_nav.core.control.registry import controller_names, make_controller
from fitorobot_nav.core.models import RobotParams, tracking_error, unicycle_step

# the controllers against the model they were designed with (the book's EKM as the plant)
KINEMATIC = str(config_dir() / "plants" / "kinematic.yaml")

P = RobotParams()
CTX = ControllerContext(robot=P, ts=0.35)


def test_oc_gains_are_the_books():
    c = make_controller("oc", CTX)
    ref = ReferenceState(0, 0, 0, 0, 0.6, 0.5)
    out = c.step(np.zeros(3), ref, SlipEstimate())
    k = 2 * 0.6 * math.sqrt(0.2**2 + 0.55**2)  # (4.5), xi = 0.6, beta = 1
    assert out.diagnostics["k1"] == pytest.approx(k) and out.diagnostics["k2"] == pytest.approx(0.55)
    assert (out.v_r, out.v_l) == pytest.approx((0.6, 0.5))  # zero error: the reference tracks


@pytest.mark.parametrize("ir,il", [(0.0, 0.0), (0.12, 0.12), (0.2, 0.05)])
def test_fl_vartheta_is_consistent_with_its_commands(ir, il):
    c = make_controller("fl", CTX)
    ref = ReferenceState(0, 0, 0, 0, 0.6, 0.5)
    e = np.array([0.1, -0.08, 0.05])
    out = c.step(e, ref, SlipEstimate(ir, il))
    vartheta = (out.v_r * ir - out.v_l * il) / P.b  # (2.19) from the commands themselves
    assert out.diagnostics["vartheta"] == pytest.approx(vartheta, abs=1e-12)
    # the real velocities it asks for are those of (4.1) with (2.20)-(2.21)
    v_sl = 0.5 * (out.v_r * (1 - ir) + out.v_l * (1 - il))
    w_sl = (out.v_r * (1 - ir) - out.v_l * (1 - il)) / P.b
    k1, k2 = out.diagnostics["k1"], out.diagnostics["k2"]
    assert v_sl == pytest.approx(0.55 * math.cos(0.05) - vartheta * e[1] + k1 * e[0])
    assert w_sl == pytest.approx(0.2 + k2 * e[1] + k1 * e[2])
    assert k2 == pytest.approx(0.55 + 0.2 * vartheta)  # (4.6)


def _kinematic_loop(name, slip, n=400, ts=0.35, start=(0.0, 0.0, 0.0), est_slip=None):
    """Controller + exact EKM, no actuator lag: the discrete closed loop on a straight line."""
    c = make_controller(name, CTX)
    q = np.asarray(start, float)
    errs = []
    for k in range(n):
        t = k * ts
        ref = ReferenceState(t, 0.5 * t, 0.0, 0.0, 0.5, 0.5)
        e = tracking_error(ref.pose, q)
        out = c.step(e, ref, SlipEstimate(*(est_slip if est_slip is not None else slip)))
        vr, vl = out.v_r * (1 - slip[0]), out.v_l * (1 - slip[1])
        q = unicycle_step(q, 0.5 * (vr + vl), (vr - vl) / P.b, ts)
        errs.append(e)
    return np.asarray(errs)


def test_oc_steady_state_lag_matches_closed_form():
    # OC ignores slip: on a straight line v^sl = (v^rf + k1 e_x)(1 - i) = v^rf gives e_x = v^rf i / ((1-i) k1)
    i = 0.12
    errs = _kinematic_loop("oc", (i, i))
    k1 = 2 * 0.6 * 0.5
    assert errs[-1, 0] == pytest.approx(0.5 * i / ((1 - i) * k1), rel=1e-3)


def test_fl_removes_the_slip_lag():
    errs = _kinematic_loop("fl", (0.12, 0.12))
    assert abs(errs[-1, 0]) < 1e-6 and abs(errs[-1, 1]) < 1e-6


# Thresholds are 2.5x the values measured on the kinematic plant with the radar slip (the
# default slip source without cameras; main of 2026-12-15 01:45; re-measure when the plant,
# the slip sensing or a controller changes), measured value in the comment.
# max |e_y| [m], max |e_th| [deg], max |e_x| [m] after 20 s, from the (0.3, 0.2, 0.15) start, seed 3
LATE_MEASURED = {"oc": (0.0142, 1.42, 0.0533), "fl": (0.0138, 2.30, 0.1052), "lmi": (0.0081, 0.94, 0.0514),
                 "mpc": (0.0088, 0.63, 0.0325)}
LATE_UNMEASURED = (0.02, 1.2, 0.06)  # a new controller: x2.5 gives the original 0.05 m, 3 deg, 0.15 m


# Nav2's path followers (issue 24) follow the geometric path, not the reference robot: from
# the same offset start they must reach the goal and hold the path. Measured on this run
# (kinematic plant, ground truth, seed 3): late max |cross-track| RPP 0.0033 m, MPPI 0.019 m.
FOLLOWER_LATE_MEASURED = {"rpp": 0.0033, "mppi": 0.019}


@pytest.mark.parametrize("name", [n for n in controller_names(variants=False) if n in FOLLOWER_LATE_MEASURED])
def test_path_follower_reaches_the_goal_from_offset_start(name):
    r = run(RunOptions(config=KINEMATIC, scenario="circle", controller=name, terrain="gravel", seed=3,
                       initial_error=(0.3, 0.2, 0.15), localization="ground-truth", duration=60.0))
    s, t = r.summary["path"], r.table
    # the goal check stops the robot within 0.25 m (xy_goal_tolerance); the tracks then coast
    # through the actuator lag: measured final error 0.251 m (rpp), 0.257 m (mppi)
    assert s["goal_reached"] and s["final_position_error_m"] <= 0.4
    late = (t["t"] > 20.0) & (t["t"] < s["time_to_goal_s"])
    from fitorobot_nav.core.control.path_follow import path_from_poses
    from fitorobot_nav.core.metrics import project_on_path

    pose = np.column_stack([t["x_true"], t["y_true"], t["th_true"]])
    ct, _, _ = project_on_path(pose, path_from_poses(r.trajectory.pose))
    assert np.max(np.abs(ct[late])) < 2.5 * FOLLOWER_LATE_MEASURED[name]
    assert r.summary["controller_status"].get("goal_reached", 0) > 0  # the follower's own goal check


@pytest.mark.parametrize("name", [n for n in controller_names(variants=False) if n not in FOLLOWER_LATE_MEASURED])
def test_converges_from_offset_start(name):
    r = run(RunOptions(config=KINEMATIC, scenario="circle", controller=name, terrain="gravel", seed=3, initial_error=(0.3, 0.2, 0.15),
                       localization="ground-truth"))
    t = r.table
    first = np.abs([t["e_x"][0], t["e_y"][0], t["e_th"][0]])
    assert first == pytest.approx([0.3, 0.2, 0.15], abs=0.02)
    late = t["t"] > 20.0
    ey, eth, ex = (2.5 * m for m in LATE_MEASURED.get(name, LATE_UNMEASURED))
    assert np.max(np.abs(t["e_y"][late])) < ey
    assert np.max(np.abs(np.degrees(t["e_th"][late]))) < eth
    assert np.max(np.abs(t["e_x"][late])) < ex  # OC keeps its slip lag


def test_fl_meets_the_gravel_circle_targets():
    s = run(RunOptions(config=KINEMATIC, scenario="circle", controller="fl", terrain="gravel", seed=0,
                       localization="ground-truth")).summary["tracking"]
    # kinematic plant, radar slip (main of 2026-12-15 01:50); the issue-2 targets were 0.03 / 0.05 m
    assert s["mean_abs_ey_m"] <= 0.0135  # measured 0.0054 m
    assert s["mean_abs_ex_m"] <= 0.038  # measured 0.0153 m


@pytest.mark.parametrize("scenario", ["circle", "u-shape"])
def test_fl_beats_oc_on_sand(scenario):
    # the U-shape runs at 0.3 m/s, below the radar's 0.4 m/s: the slip is asked of the oracle
    # (labelled so in the summary) to test FL against the model it was designed with
    res = {c: run(RunOptions(config=KINEMATIC, scenario=scenario, controller=c, terrain="sand", seed=1,
                             localization="ground-truth", slip_source="oracle")).summary["tracking"] for c in ("oc", "fl")}
    assert res["fl"]["mean_abs_ex_m"] < res["oc"]["mean_abs_ex_m"]
    assert res["fl"]["mean_abs_eth_deg"] < res["oc"]["mean_abs_eth_deg"]


@pytest.mark.parametrize("scenario,terrain,level", [("circle", "sand", 0.029), ("u-shape", "gravel", 0.050)])
def test_lmi_stays_in_its_ellipsoid_unsaturated_and_beats_oc(scenario, terrain, level):
    res = {c: run(RunOptions(config=KINEMATIC, scenario=scenario, controller=c, terrain=terrain, seed=4, localization="ground-truth")).summary
           for c in ("oc", "lmi")}
    lmi, oc = res["lmi"], res["oc"]
    # e'Pe: well inside the invariant ellipsoid (<= 1); 3x the measured level (given beside the case)
    assert lmi["controller_diagnostics_max"]["lyapunov_level"] <= 3.0 * level
    assert lmi["constraints"]["input_violations"] == 0 and lmi["track_saturated_steps"] == 0
    for k in ("mean_abs_ex_m", "mean_abs_ey_m", "mean_abs_eth_deg"):
        assert lmi["tracking"][k] < oc["tracking"][k], k
