"""Visual odometry, visual compass and slip estimation on synthetic images."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fitorobot_nav.core.models import RobotParams, ckm_step, track_speeds
from fitorobot_nav.core.sim.cameras import CameraEffects, GroundCamera, PanCamera
from fitorobot_nav.core.sim.textures import TextureParams, make_ground_texture, make_panorama
from fitorobot_nav.core.vision import (
    GroundCameraGeometry,
    MatcherParams,
    PanCameraGeometry,
    SlipEstimator,
    SlipParams,
    VisualOdometry,
    VOParams,
    template_rect,
    time_frame_pair,
    window_rect,
)
from fitorobot_nav.params import ConfigError, from_mapping

GEO = GroundCameraGeometry()
PGEO = PanCameraGeometry()
ZF = GEO.height_m / GEO.fx  # metres per ground pixel


def _unicycle_step(q, v, w, dt):
    """Exact pose after dt at constant (v, omega) (the classic kinematic model (2.3))."""
    rp = RobotParams()
    return ckm_step(q, track_speeds(v, w, rp.b), dt, rp)


@pytest.fixture(scope="module")
def gravel():
    return make_ground_texture(TextureParams(terrain="gravel"))


@pytest.fixture(scope="module")
def sand():
    return make_ground_texture(TextureParams(terrain="sand", size_px=1024))


@pytest.fixture(scope="module")
def pano():
    return make_panorama()


def _pair(cam, pano_cam, q0, v, w, dt, rng=None):
    q1 = _unicycle_step(np.asarray(q0, float), v, w, dt)
    r = rng or np.random.default_rng(0)
    imgs = [(cam.render(q, v, w, 0.0, r), pano_cam.render(q, v, w, 0.0, r)) for q in (q0, q1)]
    return imgs, q1


def test_book_template_and_window_sizes():
    t = template_rect(320, 240, 3.0)  # (3.15)-(3.16): side 240 / 3, centred
    assert (t.w, t.h, t.s, t.v) == (80, 80, 120, 80)
    w = window_rect(320, 240, 1.2, t)  # (3.17): 267 x 200, centred without a prediction
    assert (w.w, w.h) == (267, 200) and abs(w.s + w.w / 2 - 160) <= 1
    wp = window_rect(320, 240, 1.2, t, predicted=(-30.0, None), margin=20)
    assert (wp.w, wp.h) == (120, 200) and wp.s == 120 + 30 - 20  # centred on the predicted match
    assert template_rect(320, 240, 4.0).w == 60


@pytest.mark.parametrize("d", [0.0123, 0.0437, 0.0901, 0.1372])
def test_forward_displacement_subpixel(gravel, pano, d):
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    (a, b), q1 = _pair(cam, pc, [0.4, -0.2, 0.7], d / 0.2, 0.0, 0.2)
    vo = VisualOdometry()
    vo.reset([0.4, -0.2, 0.7])
    vo.update(*a, 0.2)
    r = vo.update(*b, 0.2)
    assert not r.lost and r.ground_score > 0.95
    assert r.ds_px == pytest.approx(-d / ZF, abs=0.15)  # (3.7): negative when moving forward
    assert r.forward_m == pytest.approx(d, abs=0.15 * ZF)  # (3.8): a fraction of a pixel
    assert (r.x, r.y) == pytest.approx((q1[0], q1[1]), abs=1e-3)


def test_without_subpixel_error_is_up_to_half_a_pixel(gravel, pano):
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    d = 40.5 * ZF  # half-pixel displacement
    (a, b), _ = _pair(cam, pc, [0.0, 0.0, 0.0], d / 0.2, 0.0, 0.2)
    errs = {}
    for sub in (True, False):
        prm = VOParams(ground=MatcherParams(subpixel=sub))
        vo = VisualOdometry(prm)
        vo.update(*a, 0.2)
        errs[sub] = abs(vo.update(*b, 0.2).ds_px + 40.5)
    assert errs[True] < 0.15 and errs[False] == pytest.approx(0.5, abs=0.1)


@pytest.mark.parametrize("dth", [0.02, 0.08, -0.12])
def test_visual_compass_heading(gravel, pano, dth):
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    (a, b), _ = _pair(cam, pc, [0.0, 0.0, 0.3], 0.0, dth / 0.2, 0.2)
    vo = VisualOdometry()
    vo.reset([0, 0, 0.3])
    vo.update(*a, 0.2)
    r = vo.update(*b, 0.2)
    # a CCW turn shifts the scene right: Delta u = T - match < 0 (3.12); (3.13) with the sign
    assert math.copysign(1, r.du_px) == -math.copysign(1, dth)
    assert r.dtheta == pytest.approx(dth, abs=0.3 / PGEO.fx)
    assert r.theta == pytest.approx(0.3 + dth, abs=0.3 / PGEO.fx)
    assert abs(r.forward_m) < 0.005  # turning on the spot (Remark 6)


def test_vo_heading_from_ground_camera(gravel, pano):
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    dth = 0.06
    (a, b), _ = _pair(cam, pc, [0.0, 0.0, 0.0], 0.0, dth / 0.2, 0.2)
    vo = VisualOdometry(VOParams(method="vo"))
    vo.update(a[0], None, 0.2)
    r = vo.update(b[0], None, 0.2, predicted_dtheta=0.05)
    # (3.10): Delta v = fy l tan(dth) / Z, positive for a CCW turn
    assert r.dv_px == pytest.approx(GEO.offset_m * math.tan(dth) / ZF, abs=0.3)
    assert r.dtheta == pytest.approx(dth, rel=0.01)


def test_arc_trajectory_tracks_ground_truth(gravel, pano):
    eff = CameraEffects()  # default: blur and noise on
    cam, pc = GroundCamera(GEO, gravel, eff), PanCamera(PGEO, pano, eff)
    rng = np.random.default_rng(3)
    q = np.array([1.0, 2.0, 0.5])
    vo = VisualOdometry(VOParams(position_heading="exact"))
    vo.reset(q)
    dt, dist = 0.2, 0.0
    for k in range(30):
        v, w = 0.45, (0.3 if k < 15 else -0.2)
        # encoder predictions with 5 % slip; without them the threshold filter of Section 3.3.1
        # rejects the first frames after the sudden turn reversal at k = 15
        pred = (0.95 * v * dt, 0.9 * w * dt) if k > 0 else (None, None)
        r = vo.update(cam.render(q, v, w, k * dt, rng), pc.render(q, v, w, k * dt, rng), dt, *pred)
        if k < 29:
            q = _unicycle_step(q, v, w, dt)
            dist += v * dt
    assert r.lost_count == 0 and r.outlier_count == 0
    assert math.hypot(r.x - q[0], r.y - q[1]) < 0.01 * dist  # < 1 % of the distance travelled
    assert abs(r.theta - q[2]) < 0.01


def test_outlier_filter_replaces_injected_false_match(gravel, pano):
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    dt, v = 0.2, 0.4
    results = {}
    for on in (True, False):
        vo = VisualOdometry(VOParams(ground=MatcherParams(outlier_filter=on)))
        q = np.zeros(3)
        out = []
        for k in range(8):
            qr = q + ([0.08, 0, 0] if k == 5 else [0, 0, 0])  # frame 5 seen 8 cm further: a false match
            out.append(vo.update(cam.render(qr), pc.render(qr), dt))
            q = _unicycle_step(q, v, 0.0, dt)
        results[on] = out
    on = results[True]
    assert [r.ground_outlier for r in on] == [False] * 5 + [True] + [True] + [False]  # 5 jumps, 6 jumps back
    assert on[5].forward_m == pytest.approx(0.08, abs=0.002)  # replaced by the recent displacement
    assert on[-1].outlier_count == 2
    assert on[-1].x == pytest.approx(7 * 0.08, abs=0.005)
    off = results[False]
    assert off[5].forward_m == pytest.approx(0.16, abs=0.002) and off[6].forward_m == pytest.approx(0.0, abs=0.002)
    assert not any(r.ground_outlier for r in off)


def test_persistent_change_is_accepted_after_max_outliers(gravel, pano):
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    vo = VisualOdometry()
    q = np.zeros(3)
    flags = []
    for k in range(10):
        v = 0.1 if k < 4 else 0.6  # a sudden speed-up the encoders do not report
        flags.append(vo.update(cam.render(q), pc.render(q), 0.2).ground_outlier)
        q = _unicycle_step(q, v, 0.0, 0.2)
    assert flags[5:8] == [True, True, True] and not any(flags[8:])


def test_encoder_prediction_vouches_for_a_real_change(gravel, pano):
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    vo = VisualOdometry()
    q = np.zeros(3)
    flags = []
    for k in range(8):
        v = 0.1 if k < 4 else 0.6
        pred = (0.1 if k <= 4 else 0.6) * 0.2 * 0.9  # encoders, 10 % slip
        flags.append(vo.update(cam.render(q), pc.render(q), 0.2, predicted_forward_m=pred).ground_outlier)
        q = _unicycle_step(q, v, 0.0, 0.2)
    assert not any(flags)


def test_turn_start_between_the_history_and_the_over_turning_encoders_is_vouched(gravel, pano):
    # A skid-steered turn begins: the compass sees 26 px per frame (0.087 rad), the recent
    # frames 0 px, the encoders (2.5) 44 px (the robot turns 0.59 of what its tracks say, the
    # ratio not learnt yet): farther than the 15 px threshold from both, as on the S-shape of
    # `experiment localization`. "near" rejects three frames (then the run rule accepts) and
    # the heading keeps the encoders' over-turn; "between" uses every frame.
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    dt, v, w_true = 0.2, 0.45, 0.433
    out = {}
    for rule in ("near", "between"):
        mp = dict(outlier_vouch=rule)
        vo = VisualOdometry(VOParams(ground=MatcherParams(**mp), pan=replace(VOParams().pan, **mp)))
        q = np.zeros(3)
        flags = []
        for k in range(9):
            w = 0.0 if k < 4 else w_true
            r = vo.update(cam.render(q), pc.render(q), dt, predicted_forward_m=v * dt,
                          predicted_dtheta=w / 0.59 * dt if k > 4 else 0.0)
            flags.append(r.pan_outlier)
            th_true = q[2]
            q = _unicycle_step(q, v, w, dt)
        out[rule] = (flags, r.theta, th_true)
    flags, th, th_true = out["between"]
    assert not any(flags)
    assert abs(th - th_true) < 0.005  # measured 0.0015 rad
    flags, th, th_true = out["near"]
    assert flags[5:8] == [True, True, True]
    assert abs(th - th_true) > 0.1  # the encoders' over-turn on three frames: 3 x 0.06 rad (measured 0.18)


def test_a_false_match_beyond_the_encoders_prediction_stays_an_outlier(gravel, pano):
    # the span rule widens nothing beyond the encoders: a compass jump past their prediction is still rejected
    cam, pc = GroundCamera(GEO, gravel, CameraEffects.none()), PanCamera(PGEO, pano, CameraEffects.none())
    vo = VisualOdometry()
    q = np.zeros(3)
    flags = []
    for k in range(7):
        qp = q + ([0.0, 0.0, 0.25] if k == 5 else 0.0)  # frame 5's pan image seen 0.25 rad (75 px) turned
        r = vo.update(cam.render(q), pc.render(qp), 0.2, predicted_forward_m=0.08, predicted_dtheta=0.03)
        flags.append(r.pan_outlier)
        q = _unicycle_step(q, 0.4, 0.0, 0.2)
    assert flags[5] and not any(flags[:5])


def test_featureless_frames_are_lost_and_fall_back(gravel, sand, pano):
    pc = PanCamera(PGEO, pano, CameraEffects.none())
    pan = pc.render(np.zeros(3))
    cases = {
        "uniform": (lambda q: np.full((240, 320), 128, np.uint8)),
        # sand's ~5 grey levels of texture under 12 grey levels of noise: NCC ~ 25 / (25 + 144) ~ 0.15
        "sand+noise": (lambda q, c=GroundCamera(GEO, sand, CameraEffects(motion_blur=False, noise_std=12.0)),
                       r=np.random.default_rng(0): c.render(q, rng=r)),
        "patch": (lambda q, c=GroundCamera(GEO, gravel, CameraEffects(motion_blur=False, featureless_patches=True,
                                                                      patch_fraction=1.0)),
                  r=np.random.default_rng(0): c.render(q, rng=r)),
    }
    good = VisualOdometry()
    gcam = GroundCamera(GEO, gravel, CameraEffects.none())
    p0 = good.update(gcam.render(np.zeros(3)), pan, 0.2).covariance[0, 0]
    ref = good.update(gcam.render(np.array([0.08, 0, 0])), pan, 0.2, predicted_forward_m=0.075)
    for name, render in cases.items():
        vo = VisualOdometry()
        vo.update(render(np.zeros(3)), pan, 0.2)
        r = vo.update(render(np.array([0.08, 0, 0])), pan, 0.2, predicted_forward_m=0.075)
        assert r.ground_lost and r.lost and r.lost_count == 1, name
        assert r.forward_m == 0.075 and math.isfinite(r.x), name  # the encoder prediction
        # the variance added by a lost frame is far larger than by a matched one
        assert r.covariance[0, 0] - p0 > 100 * (ref.covariance[0, 0] - p0), name
        # without any prediction: the last estimate (none yet: zero), never NaN
        vo2 = VisualOdometry()
        vo2.update(render(np.zeros(3)), pan, 0.2)
        r2 = vo2.update(render(np.array([0.08, 0, 0])), pan, 0.2)
        assert r2.forward_m == 0.0 and np.all(np.isfinite(r2.covariance)), name


def test_heavy_blur_is_lost_but_moderate_speed_is_not(pano):
    tex = make_ground_texture(TextureParams(terrain="pavement", size_px=1024))
    pc = PanCamera(PGEO, pano, CameraEffects.none())
    eff = CameraEffects(exposure_s=0.3, noise_std=3.0, vibration_blur_px_per_mps2=40.0)
    cam = GroundCamera(GEO, tex, eff)
    lost = {}
    for v in (0.3, 1.5):
        rng = np.random.default_rng(2)
        vo = VisualOdometry(VOParams(ground=MatcherParams(outlier_filter=False)))
        q = np.zeros(3)
        n = 0
        for k in range(8):
            n += vo.update(cam.render(q, v, 0.0, 0.0, rng), pc.render(q), 0.2).ground_lost and k > 0
            q = _unicycle_step(q, v, 0.0, 0.2)
        lost[v] = n
    assert lost[0.3] == 0 and lost[1.5] >= 5


def test_windowed_and_full_image_agree(gravel, pano):
    eff = CameraEffects()
    cam, pc = GroundCamera(GEO, gravel, eff), PanCamera(PGEO, pano, eff)
    (a, b), _ = _pair(cam, pc, [0.0, 0.0, 0.0], 0.45, 0.3, 0.2)
    tm = time_frame_pair(VOParams(), (a[0], b[0]), (a[1], b[1]), 0.2,
                         predicted_forward_m=0.45 * 0.2 * 0.94, predicted_dtheta=0.3 * 0.2 * 0.9, repeats=15)
    assert tm.windowed_forward_m == pytest.approx(tm.full_forward_m, abs=1e-4)
    assert tm.windowed_dtheta == pytest.approx(tm.full_dtheta, abs=1e-5)
    # how much faster the windows are is a benchmark, not a test (shared, noisy machines):
    # `fitorobot-nav bench` reports vo.frame_pair, vo.frame_pair.full_image and their ratio


def test_vo_params_validate_from_mapping():
    p = from_mapping(VOParams, {"method": "vo", "ground": {"template_factor": 2.5}, "ground_camera": {"fx": 250.0}})
    assert p.method == "vo" and p.ground.template_factor == 2.5 and p.ground.window_factor == 1.2
    assert p.pan.template_factor == 4.0 and p.pan.window_factor == 1.7  # the book's pan factors
    with pytest.raises(ConfigError, match="method"):
        from_mapping(VOParams, {"method": "orb"})
    with pytest.raises(ConfigError, match="template_factor"):
        from_mapping(VOParams, {"ground": {"template_factor": 0.5}})


# --------------------------------------------------------------------------- slip


def test_constant_slip_converges():
    rho = 0.15
    est = SlipEstimator(SlipParams(rho=rho))
    omega = 3.0  # rad/s -> 0.45 m/s theoretical
    rng = np.random.default_rng(0)
    for _ in range(100):  # 20 s at 0.2 s
        v = rho * omega * (1 - 0.10) + 0.002 * rng.standard_normal()  # vision speed, noisy
        r = est.update(v, omega, omega, 0.2)
    assert r.valid and r.i_r == pytest.approx(0.10, abs=0.005) and r.i_l == pytest.approx(0.10, abs=0.005)
    assert r.i_mean == pytest.approx(0.10, abs=0.005)


def test_filter_time_constant():
    est = SlipEstimator(SlipParams(tau_s=0.78))
    est.update(0.45, 3.0, 3.0, 0.01)  # zero slip
    t = 0.0
    while t < 0.78 - 1e-9:
        r = est.update(0.45 * 0.8, 3.0, 3.0, 0.01)  # step to 20 % slip in the vision speed
        t += 0.01
    assert r.i_mean == pytest.approx(0.2 * (1 - math.exp(-1)), abs=0.003)  # 63 % after one tau


def test_low_speed_guard_holds_last_value():
    est = SlipEstimator(SlipParams(tau_s=0.0, min_track_speed=0.05))
    r = est.update(0.36, 3.0, 3.0, 0.2)
    assert r.valid and r.i_r == pytest.approx(0.2)
    r = est.update(0.0, 0.1, 0.1, 0.2)  # rho omega = 0.015 m/s < guard
    assert not r.valid and not r.valid_r and r.i_r == pytest.approx(0.2)
    r = est.update(0.0, 0.0, 0.0, 0.2)  # stopped: no division by zero
    assert not r.valid and r.i_mean == pytest.approx(0.2) and math.isfinite(r.i_l_raw)


def test_negative_raw_slip_is_clipped_but_reported():
    est = SlipEstimator(SlipParams(tau_s=0.0))
    r = est.update(0.5, 3.0, 3.0, 0.2)  # vision faster than the tracks: i = 1 - 0.5/0.45 < 0
    assert r.i_r == 0.0 and r.i_r_raw == pytest.approx(1 - 0.5 / 0.45)


def test_mean_slip_on_a_curve():
    rho, b, i = 0.15, 0.5, 0.08
    v_r, v_l = 0.6, 0.3  # real track speeds on a curve
    w_r, w_l = v_r / (rho * (1 - i)), v_l / (rho * (1 - i))
    v, omega = 0.5 * (v_r + v_l), (v_r - v_l) / b
    r = SlipEstimator(SlipParams(tau_s=0.0)).update(v, w_r, w_l, 0.2)
    assert r.i_mean == pytest.approx(i, abs=1e-12)  # ratio of means: exact for equal slips
    k = (v_r - v_l) / (v_r + v_l)
    r2 = SlipEstimator(SlipParams(tau_s=0.0, mean_mode="mean_of_ratios")).update(v, w_r, w_l, 0.2)
    assert r2.i_mean_raw == pytest.approx(1 - (1 - i) / (1 - k * k), abs=1e-12)  # biased (here < 0)
    assert r2.i_mean == 0.0
    r3 = SlipEstimator(SlipParams(tau_s=0.0)).update(v, w_r, w_l, 0.2, omega_vision=omega)
    assert (r3.i_r, r3.i_l) == pytest.approx((i, i), abs=1e-12)  # per-track ground speeds
