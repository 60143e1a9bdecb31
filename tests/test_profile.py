"""--profile book: the monograph's algorithms where the stack goes beyond them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fitorobot_nav.app.launch import load_config, profile_names
from fitorobot_nav.params import ConfigError


def test_book_profile_selects_the_books_algorithms():
    assert "book" in profile_names()
    d, b = load_config(), load_config(profile="book")
    assert b.profile == "book" and d.profile is None
    # (field, default value, book value)
    cases = [
        (lambda c: c.localiser.vo.pan_keyframe_px, 60.0, 0.0),  # frame-to-frame compass
        (lambda c: c.localiser.vo.position_heading, "exact", "book"),  # (3.9) with theta(k)
        (lambda c: c.localiser.vo.ground.center_on_prediction, True, False),  # (3.17) window at the centre
        (lambda c: c.localiser.vo.pan.center_on_prediction, True, False),
        (lambda c: c.localiser.slip.track_slip, "per_track", "mean"),  # mean slip of both tracks
        (lambda c: c.localiser.slip.mean_mode, "ratio_of_means", "mean_of_ratios"),
        (lambda c: c.controller_config("lmi").params.weights, "closed_form", "lp"),  # LP (4.10)
    ]
    for get, want_default, want_book in cases:
        assert (get(d), get(b)) == (want_default, want_book)
    # the profile touches nothing else in the localiser's VO matchers
    assert b.localiser.vo.ground.template_factor == d.localiser.vo.ground.template_factor


def test_config_file_overrides_the_profile_and_unknown_profiles_are_errors(tmp_path, monkeypatch):
    f = tmp_path / "c.yaml"
    f.write_text("localiser:\n  ros__parameters:\n    vo:\n      position_heading: midpoint\n")
    c = load_config(f, profile="book")
    assert c.localiser.vo.position_heading == "midpoint" and c.localiser.vo.pan_keyframe_px == 0.0
    with pytest.raises(ConfigError, match="--profile 'nope'.*book"):
        load_config(profile="nope")
    # the profile is a value handed down, never read from the environment (the old hand-over)
    monkeypatch.setenv("FITOROBOT_NAV_PROFILE", "book")
    assert load_config().localiser.vo.position_heading == "exact" and load_config().profile is None


def test_experiment_profile_is_handed_to_the_experiment(tmp_path, monkeypatch, capsys):
    """``experiment NAME --profile P`` hands P to the experiment's ``main`` as an argument (its
    tasks carry it into the workers); the environment is left alone; an unknown name, or an
    experiment that takes no profile, is refused with exit 2."""
    import inspect
    import os

    from fitorobot_nav.app import cli

    got: dict[str, object] = {}

    def fake(out_dir, seed=0, quiet=False, jobs=None, profile=None):
        got.update(profile=profile, env=os.environ.get("FITOROBOT_NAV_PROFILE"))
        return 0

    monkeypatch.delenv("FITOROBOT_NAV_PROFILE", raising=False)
    monkeypatch.setattr(cli, "_load", lambda target: fake)
    assert cli.main(["experiment", "lmi-corners", "--quiet", "--profile", "book", "--out", str(tmp_path / "a")]) == 0
    assert got == {"profile": "book", "env": None}
    assert cli.main(["experiment", "lmi-corners", "--quiet", "--out", str(tmp_path / "b")]) == 0
    assert got["profile"] is None
    assert cli.main(["experiment", "lmi-corners", "--profile", "nope", "--out", str(tmp_path / "c")]) == 2
    assert "--profile 'nope' is not one of: book" in capsys.readouterr().err
    monkeypatch.setattr(cli, "_load", lambda target: lambda out_dir, seed=0, quiet=False: 0)
    assert cli.main(["experiment", "lmi-corners", "--profile", "book", "--out", str(tmp_path / "d")]) == 2
    assert "experiment lmi-corners has no --profile" in capsys.readouterr().err
    # every registered experiment takes the profile, so `--profile` works on each as before
    for name, target in cli.EXPERIMENTS.items():
        mod, attr = target.split(":")
        assert "profile" in inspect.signature(getattr(__import__(mod, fromlist=[attr]), attr)).parameters, name


def test_experiment_tasks_carry_the_profile_into_spawned_workers(monkeypatch):
    """A worker process loads the profile its task names, whatever the environment says."""
    from fitorobot_nav.app.experiments.controllers import matrix_tasks
    from fitorobot_nav.app.experiments.parallel import run_tasks

    monkeypatch.setenv("FITOROBOT_NAV_PROFILE", "book")  # inherited by the workers: must not matter
    assert {t[-1] for t in matrix_tasks(["fl"], [0], profile="book")} == {"book"}
    assert {t[-1] for t in matrix_tasks(["fl"], [0])} == {None}
    got = run_tasks(_heading_of, [None, "book"], jobs=2, quiet=True)
    assert got == ["exact", "book"]


def _heading_of(profile):
    return load_config(None, profile).localiser.vo.position_heading


def test_lmi_controller_uses_the_selected_weights():
    from fitorobot_nav.app.launch import build_controller, load_trajectory

    for profile, want in ((None, "closed_form"), ("book", "lp")):
        cfg = load_config(profile=profile)
        ctrl = build_controller("lmi", cfg, load_trajectory("circle", cfg.robot))
        assert ctrl.weights_method == want


def _curve_slips(track_slip: str, mean_mode: str):
    """Vision slip on a constant curve: real track speeds v (1 +- k), both tracks slipping i."""
    from fitorobot_nav.core.estimation.vision_localizer import VisionLocalizer
    from fitorobot_nav.core.models import RobotParams
    from fitorobot_nav.core.sim.camera_rig import (
        CalibrationErrorParams,
        CameraRig,
        CameraRigParams,
        make_scene,
    )
    from fitorobot_nav.core.sim.plant import PlantState
    from fitorobot_nav.core.sim.suspension import SuspensionParams
    from fitorobot_nav.core.vision import SlipParams, VOParams

    robot, vo = RobotParams(), VOParams(method="vo-vc")
    rp = CameraRigParams(calibration_error=CalibrationErrorParams.none(), suspension=SuspensionParams(enabled=False))
    rig = CameraRig(rp, vo.ground_camera, vo.pan_camera, make_scene("gravel", rp), robot.b)
    loc = VisionLocalizer(vo, SlipParams(track_slip=track_slip, mean_mode=mean_mode), robot)
    v, k, i, dt = 0.4, 0.2, 0.1, 0.2
    w = 2 * k * v / robot.b  # (v_r - v_l) / b
    rng = np.random.default_rng(0)
    for n in range(50):
        t = n * dt
        th = w * t
        pose = np.array([v / w * math.sin(th), v / w * (1 - math.cos(th)), th])
        theo = np.array([v * (1 + k), v * (1 - k)]) / (1 - i) * t  # encoder track distance
        loc.on_encoders(theo / robot.rho)
        st = PlantState(t=t, pose=pose, track_speed=np.array([v * (1 + k), v * (1 - k)]) / (1 - i),
                        sprocket_angle=np.zeros(2), slip=np.full(2, i))
        loc.on_frame(t, *rig.measure(st, rng))
    return loc.slip, (k, i)


def test_mean_slip_selector_changes_the_slip_the_localiser_uses():
    per_track, (k, i) = _curve_slips("per_track", "ratio_of_means")
    assert per_track == pytest.approx((i, i), abs=0.005)  # each track against its own ground speed
    book, _ = _curve_slips("mean", "mean_of_ratios")
    # (2.1) with the body speed for both tracks, then the mean: 1 - (1 - i) / (1 - k^2) = 0.0625
    want = 1 - (1 - i) / (1 - k * k)
    assert book[0] == book[1] == pytest.approx(want, abs=0.005)


def test_run_summary_names_the_profile():
    from fitorobot_nav.app.launch import RunOptions, run

    s = run(RunOptions(duration=1.0, localization="wheel-odometry", profile="book")).summary
    assert s["profile"] == "book" and s["parameters"]["localiser"]["vo"]["position_heading"] == "book"
    assert run(RunOptions(duration=1.0, localization="wheel-odometry")).summary["profile"] is None
