"""Match integrity checks and motion-driven template placement (issue 11): each check
against a case built to trip it, and its control case that must pass."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from fitorobot_nav.core.sim.cameras import CameraEffects, GroundCamera, PanCamera
from fitorobot_nav.core.sim.textures import TextureParams, make_ground_texture, make_panorama
from fitorobot_nav.core.vision import (
    GroundCameraGeometry,
    PanCameraGeometry,
    VisualOdometry,
    VOParams,
)
from fitorobot_nav.core.vision.matching import Rect, match, template_rect, window_rect
from fitorobot_nav.core.vision.odometry import _match_back

GEO = GroundCameraGeometry()
PGEO = PanCameraGeometry()
ZF = GEO.height_m / GEO.fx  # metres per ground pixel


@pytest.fixture(scope="module")
def gravel():
    return make_ground_texture(TextureParams(terrain="gravel"))


@pytest.fixture(scope="module")
def pano():
    return make_panorama()


def _cams(gravel, pano):
    return GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())


def test_second_peak_catches_a_repetitive_texture():
    """Stripes with a 20 px period: the template matches every period almost equally."""
    rng = np.random.default_rng(0)
    u = np.arange(320)
    stripes = (128 + 80 * np.sin(2 * np.pi * u / 20.0))[None, :].repeat(240, 0)
    periodic = np.clip(stripes + rng.normal(0, 2, (240, 320)), 0, 255).astype(np.uint8)
    random_ = np.clip(128 + 40 * rng.standard_normal((240, 320)), 0, 255).astype(np.uint8)
    tmpl = template_rect(320, 240, 3.0)
    win = window_rect(320, 240, 1.2, tmpl, (0.0, 0.0), 24)
    rep = match(periodic, np.roll(periodic, 4, axis=1), tmpl, win, peak_stats=True)
    ok = match(random_, np.roll(random_, 4, axis=1), tmpl, win, peak_stats=True)
    assert rep.second_score > 0.95 * rep.score  # measured ~0.99: the next stripe
    assert ok.second_score < 0.5 * ok.score  # measured ~0.1 / 0.99 for white noise
    vo = VisualOdometry(VOParams(method="vo"))
    vo.update(periodic, None, 0.2)
    r = vo.update(np.roll(periodic, 4, axis=1), None, 0.2, predicted_forward_m=4 * ZF)
    assert r.ground_reject == "ambiguous" and r.reject_counts["ambiguous"] == 1
    assert r.forward_m == pytest.approx(4 * ZF)  # fell back to the prediction
    vo = VisualOdometry(VOParams(method="vo"))
    vo.update(random_, None, 0.2)
    r = vo.update(np.roll(random_, 4, axis=1), None, 0.2, predicted_forward_m=4 * ZF)
    assert r.ground_reject == "" and r.ds_px == pytest.approx(-4.0, abs=0.05)


@pytest.mark.parametrize("d", [0.35, 0.45])  # 143 and 184 px: beyond the centred template's 120 px
def test_motion_placement_measures_shifts_beyond_half_the_image(gravel, pano, d):
    cam, pc = _cams(gravel, pano)
    a = (cam.render(np.zeros(3)), pc.render(np.zeros(3)))
    b = (cam.render(np.array([d, 0.0, 0.0])), pc.render(np.zeros(3)))
    res = {}
    for placement in ("motion", "centred"):
        prm = VOParams(ground=dataclasses.replace(VOParams().ground, placement=placement))
        vo = VisualOdometry(prm)
        vo.update(*a, 0.2)
        res[placement] = vo.update(*b, 0.2, predicted_forward_m=d * 0.97, predicted_dtheta=0.0)
    m = res["motion"]
    assert m.ground_reject == "" and m.forward_m == pytest.approx(d, abs=0.001)  # measured ~0.1 mm
    assert m.ds_px == pytest.approx(-d / ZF, abs=0.3)
    assert m.ground_template[0] < template_rect(320, 240, 3.0).s  # moved to the trailing edge
    c = res["centred"]  # clipped at the image edge: not measured (it falls back) or measured wrong
    assert c.ground_reject != "" or abs(c.forward_m - d) > 0.01


def test_encoder_gate_rejects_an_injected_wrong_match(gravel, pano):
    """Frame 3 is taken 6 cm beside the path ahead (a wrong match the score cannot see: the
    image is perfect), while the encoders and the compass say straight on at 0.4 m/s."""
    cam, pc = _cams(gravel, pano)
    vo = VisualOdometry()
    x = 0.0
    out = []
    for k in range(6):
        q = np.array([x + (0.1 if k == 3 else 0.0), 0.0, 0.0])
        pred = {} if k == 0 else {"predicted_forward_m": 0.08, "predicted_dtheta": 0.0,
                                  "predicted_sigma_forward_m": 0.002}
        out.append(vo.update(cam.render(q), pc.render(np.zeros(3)), 0.2, **pred))
        x += 0.08
    assert [r.ground_reject for r in out[1:]] == ["", "", "encoder", "encoder", ""]  # 3 jumps, 4 jumps back
    assert out[3].ground_score > 0.95  # measured 0.984: the score alone would have accepted it
    assert out[3].forward_m == pytest.approx(0.08)  # the prediction replaced it
    assert out[-1].reject_counts["encoder"] == 2
    assert out[-1].x == pytest.approx(5 * 0.08, abs=0.003)
    # the variance grows as for a lost frame
    assert out[3].covariance[0, 0] - out[2].covariance[0, 0] > 50 * (out[2].covariance[0, 0] - out[1].covariance[0, 0])
    # control: with the gate off the wrong match goes through
    vo = VisualOdometry(VOParams(ground=dataclasses.replace(VOParams().ground, encoder_gate=False,
                                                             outlier_filter=False)))
    x = 0.0
    for k in range(4):
        q = np.array([x + (0.1 if k == 3 else 0.0), 0.0, 0.0])
        r = vo.update(cam.render(q), pc.render(np.zeros(3)), 0.2, predicted_forward_m=0.08, predicted_dtheta=0.0)
        x += 0.08
    assert r.ground_reject == "" and r.forward_m == pytest.approx(0.18, abs=0.002)


def test_encoder_gate_grows_with_the_prediction_uncertainty(gravel, pano):
    """A 4 % slip error (3.3 px at 0.2 m) is rejected with a tight slip std, accepted with a loose one."""
    cam, pc = _cams(gravel, pano)
    a = (cam.render(np.zeros(3)), pc.render(np.zeros(3)))
    b = (cam.render(np.array([0.2, 0.0, 0.0])), pc.render(np.zeros(3)))
    out = {}
    for sig in (0.0005, 0.004):
        vo = VisualOdometry()
        vo.update(*a, 0.2)
        out[sig] = vo.update(*b, 0.2, predicted_forward_m=0.192, predicted_dtheta=0.0, predicted_sigma_forward_m=sig)
    assert out[0.0005].ground_reject == "encoder" and out[0.0005].forward_m == pytest.approx(0.192)
    assert out[0.004].ground_reject == "" and out[0.004].forward_m == pytest.approx(0.2, abs=0.001)


def test_lateral_disagreement_with_the_compass_replaces_only_the_lateral(gravel, pano):
    """The ground image slides 2.5 cm sideways (10 px) while the compass sees no turn: the
    lateral component is replaced by the compass's prediction, the forward one is kept."""
    cam, pc = _cams(gravel, pano)
    vo = VisualOdometry()
    vo.update(cam.render(np.zeros(3)), pc.render(np.zeros(3)), 0.2)
    r = vo.update(cam.render(np.array([0.1, 0.025, 0.0])), pc.render(np.zeros(3)), 0.2,
                  predicted_forward_m=0.1, predicted_dtheta=0.0)
    assert r.ground_reject == "lateral" and r.dv_px == pytest.approx(0.025 / ZF, abs=0.3)
    assert r.forward_m == pytest.approx(0.1, abs=0.001) and r.lateral_m == pytest.approx(0.0, abs=1e-4)
    assert abs(r.y) < 1e-4 and r.reject_counts["lateral"] == 1


def test_forward_backward_check(gravel):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    a, b = cam.render(np.zeros(3)), cam.render(np.array([0.05, 0.01, 0.0]))
    tmpl = template_rect(320, 240, 3.0)
    m = match(a, b, tmpl, Rect(0, 0, 320, 240))
    back = _match_back(a, b, tmpl, m)
    assert back is not None and back[0] == pytest.approx(-m.ds, abs=0.2) and back[1] == pytest.approx(-m.dv, abs=0.2)
    wrong = dataclasses.replace(m, ds=m.ds + 10.0)  # an injected wrong peak 10 px off
    wb = _match_back(a, b, tmpl, wrong)
    assert wb is None or math.hypot(wb[0] + wrong.ds, wb[1] + wrong.dv) > 3.0
    prm = dataclasses.replace(VOParams().ground, forward_backward_px=1.5)
    assert VisualOdometry._integrity(prm, wrong, (None, None), (1e9, 1e9), a, b, tmpl) == "forward_backward"
    assert VisualOdometry._integrity(prm, m, (None, None), (1e9, 1e9), a, b, tmpl) == ""


def test_true_shift_oracle_is_the_closed_form(gravel):
    from fitorobot_nav.app.experiments.vo_speed import true_shift

    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    ds, dv = true_shift(cam, np.zeros(3), np.array([0.2, 0.0, 0.0]), 120, 80, 80)
    assert ds == pytest.approx(-0.2 / ZF, abs=1e-9) and dv == pytest.approx(0.0, abs=1e-9)
    # turning on the spot by a: the template centre (l, 0) moves sideways by l sin(a)
    ds, dv = true_shift(cam, np.zeros(3), np.array([0.0, 0.0, 0.05]), 120, 80, 80)
    assert dv == pytest.approx(GEO.offset_m * math.sin(0.05) / ZF, rel=1e-3)


def test_vo_speed_cli_writes_one_row_per_cell(tmp_path):
    from fitorobot_nav.app.cli import main

    out = tmp_path / "vs"
    assert main(["experiment", "vo-speed", "--terrain", "gravel", "--speeds", "1.5", "--frames", "12",
                 "--quiet", "--out", str(out)]) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [(r["terrain"], r["speed_mps"], r["motion"]) for r in rows] == [("gravel", 1.5, "straight"),
                                                                          ("gravel", 1.5, "curve")]
    for r in rows:
        assert {"bad_fraction", "bad_recall", "false_reject_fraction", "bad_unflagged_fraction", "relative_path_error_pct",
                "frame_ms_median"} <= set(r)
        assert r["relative_path_error_pct"] < 1.5  # measured 0.1-0.4 % with 120 frames
    assert (out / "vo_speed.png").stat().st_size > 0 and "oracle" in (out / "results.md").read_text()
    with pytest.raises(SystemExit):
        main(["experiment", "vo-speed", "--terrain", "moon"])
    # an option it does not declare: a user error, exit 2 with the message (issue 27, row 21)
    assert main(["experiment", "localization", "--speeds", "1.0"]) == 2


def test_motion_template_size_follows_the_predicted_shift():
    """The template is as large as the predicted shift leaves room for: image - 2 edge -
    margin - |shift| along each axis (320 - 4 - 24 - |Ds|), capped at 160 px, never below
    the book's 80 px; without a prediction, and with the book's centred placement, 80 px."""
    vo = VisualOdometry()
    assert vo._ground_template((None, None)) == Rect(120, 80, 80, 80)
    assert vo._ground_template((-36.0, 0.0)) == Rect(80, 40, 160, 160)  # 0.45 m/s: centred, 160 px
    # 150 px (1.9 m/s): 142 px wide, at the trailing edge so that its match plus the margin fits
    t = vo._ground_template((-150.0, 0.0))
    assert (t.w, t.h) == (142, 160) and t.s + 150 + t.w + 24 <= 320
    assert vo._ground_template((-250.0, 0.0)) == Rect(2, 40, 80, 160)  # 3.1 m/s: the book's side
    assert vo._ground_template((250.0, 0.0)).s == 320 - 80 - 2  # backwards: the other edge
    book = VisualOdometry(VOParams(ground=dataclasses.replace(VOParams().ground, placement="centred")))
    assert book._ground_template((-36.0, 0.0)) == Rect(120, 80, 80, 80)
    # --profile book keeps the book's centred 80 px template without the checks
    from fitorobot_nav.app.launch import load_config

    prof = load_config(profile="book").localiser.vo
    assert VisualOdometry(prof)._ground_template((-36.0, 0.0)) == Rect(120, 80, 80, 80)
    assert not prof.ground.encoder_gate and prof.ground.max_second_peak_ratio == 1.0
    assert not prof.prediction_turn_learn and load_config().localiser.vo.prediction_turn_learn


def test_large_template_is_accurate_under_the_stacks_vibration_blur():
    """ORACLE on rendered frames: grass at 1 m/s with the stack's camera effects (motion blur,
    noise, vibration blur across the motion of 60 px per (m/s)^2, 30-60 px at 1 m/s), level
    camera so the true shift is the closed form -d / (Z / f). The motion-sized template (160 px)
    keeps every frame within 3 px; the book's 80 px template (the control) does not."""
    grass = make_ground_texture(TextureParams(terrain="grass"))
    cam = GroundCamera(GEO, grass, dataclasses.replace(CameraEffects(), vibration_blur_px_per_mps2=60.0))
    rng = np.random.default_rng(0)
    n = 40
    d = 0.2 * (1.0 + 0.03 * rng.standard_normal(n))  # 1 m/s at 5 Hz, with a varying slip
    x = np.concatenate([[0.0], np.cumsum(d)])
    imgs = [cam.render(np.array([xi, 0.0, 0.0]), 1.0, 0.0, 0.2 * k, rng) for k, xi in enumerate(x)]
    pred = d * (1.0 + 0.02 * rng.standard_normal(n))  # the encoders with a 2 % slip error
    err = {}
    for side in (160, 0):
        vo = VisualOdometry(VOParams(method="vo", ground=dataclasses.replace(VOParams().ground,
                                                                              motion_template_px=side)))
        vo.update(imgs[0], None, 0.2)
        e = []
        for k in range(n):
            r = vo.update(imgs[k + 1], None, 0.2, predicted_forward_m=float(pred[k]), predicted_dtheta=0.0,
                          predicted_sigma_forward_m=0.004)
            e.append(math.hypot(r.ds_px + d[k] / ZF, r.dv_px))
            assert r.ground_template_size == ((160, 160) if side else (80, 80))
        err[side] = np.asarray(e)
    assert np.max(err[160]) < 3.0  # no bad frame: measured max 1.75 px (1.1-2.2 px on seeds 0-4)
    assert np.median(err[160]) < 1.0  # measured 0.43 px (0.28-0.46 px on seeds 0-4)
    # control: the 80 px template, 4 of 40 frames over 3 px (10-12.5 % on seeds 0-4), max 6.7 px
    assert np.mean(err[0] > 3.0) >= 0.05
    assert np.median(err[0]) > 1.5 * np.median(err[160])  # measured 2.6x (2.5-3.9x on seeds 0-4)
