"""Cameras that ride on the chassis (heave, pitch, roll) and are mis-calibrated."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fitorobot_nav.core.sim.camera_rig import (
    CalibrationErrorParams,
    CameraRig,
    CameraRigParams,
    Scene,
)
from fitorobot_nav.core.sim.cameras import CameraAttitude, CameraEffects, GroundCamera, PanCamera
from fitorobot_nav.core.sim.plant import PlantState
from fitorobot_nav.core.sim.suspension import GroundProfile, Suspension, SuspensionParams
from fitorobot_nav.core.sim.textures import TextureParams, make_ground_texture, make_panorama
from fitorobot_nav.core.vision import (
    GroundCameraGeometry,
    PanCameraGeometry,
    VisualOdometry,
    VOParams,
)

GEO = GroundCameraGeometry()


@pytest.fixture(scope="module")
def gravel():
    return make_ground_texture(TextureParams(terrain="gravel", size_px=1024))


@pytest.fixture(scope="module")
def pano():
    return make_panorama()


def _bilinear(tile: np.ndarray, c: float, r: float) -> float:
    n, m = tile.shape
    c0, r0 = math.floor(c), math.floor(r)
    a, b = c - c0, r - r0
    t = tile.astype(float)
    v = lambda rr, cc: t[rr % n, cc % m]  # noqa: E731
    return ((1 - a) * (1 - b) * v(r0, c0) + a * (1 - b) * v(r0, c0 + 1)
            + (1 - a) * b * v(r0 + 1, c0) + a * b * v(r0 + 1, c0 + 1))


def _ray_cast(g: GroundCameraGeometry, pose, heave, pitch, roll, u, v):
    """Independent pinhole ray casting: world (x, y) where pixel (u, v)'s ray meets z = 0."""
    # chassis: yaw theta, then pitch (nose up = negative rotation about body y), then roll about body x
    body = Rotation.from_euler("ZYX", [pose[2], -pitch, roll])
    cam_in_body = np.array([[-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])  # x back, y left, z down
    centre = np.array([pose[0], pose[1], heave]) + body.apply([g.offset_m, 0.0, g.height_m])
    ray = body.apply(cam_in_body @ np.array([(u - g.cx_px) / g.fx, (v - g.cy_px) / g.fy, 1.0]))
    t = -centre[2] / ray[2]
    p = centre + t * ray
    return p[0], p[1]


def test_level_attitude_is_the_affine_image(gravel):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    pose = np.array([1.3, -0.7, 0.9])
    a, b = cam.render(pose).astype(int), cam.render(pose, attitude=CameraAttitude()).astype(int)
    assert np.abs(a - b).max() <= 1


@pytest.mark.parametrize("heave,pitch,roll", [(0.02, 0.0, 0.0), (0.0, 0.06, 0.0), (0.0, 0.0, -0.05),
                                              (-0.015, -0.04, 0.03)])
def test_perspective_image_matches_independent_ray_casting(gravel, heave, pitch, roll):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    pose = np.array([0.7, 0.4, -0.6])
    att = CameraAttitude(heave, pitch, roll)
    img = cam.render(pose, attitude=att)
    res = gravel.resolution_m
    for u, v in [(0, 0), (319, 0), (0, 239), (319, 239), (160, 120), (37, 201), (250, 60)]:
        x, y = _ray_cast(GEO, pose, heave, pitch, roll, u, v)
        assert cam.world_point(pose, u, v, att) == pytest.approx((x, y), abs=1e-9)
        assert abs(float(img[v, u]) - _bilinear(gravel.tile, x / res, y / res)) <= 1.5, (u, v)


def test_pitch_moves_the_principal_ray_forward(gravel):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    phi = 0.08  # nose up: the downward axis tilts forward; closed form x = l / cos(phi)
    x, y = cam.world_point(np.zeros(3), GEO.cx_px, GEO.cy_px, CameraAttitude(pitch_rad=phi))
    assert (x, y) == pytest.approx((GEO.offset_m / math.cos(phi), 0.0), abs=1e-12)
    # and perspective: the far (front, small u) edge of the image covers more ground per pixel
    near = cam.world_point(np.zeros(3), 318, 120, CameraAttitude(pitch_rad=phi))[0] - \
        cam.world_point(np.zeros(3), 319, 120, CameraAttitude(pitch_rad=phi))[0]
    far = cam.world_point(np.zeros(3), 0, 120, CameraAttitude(pitch_rad=phi))[0] - \
        cam.world_point(np.zeros(3), 1, 120, CameraAttitude(pitch_rad=phi))[0]
    assert far > 1.05 * near


def _scale_error(ref: np.ndarray, img: np.ndarray, k: float) -> float:
    """Mean |img - ref zoomed by k about the principal point| over the image centre."""
    cx, cy = GEO.cx_px, GEO.cy_px
    m = np.array([[k, 0.0, cx * (1 - k)], [0.0, k, cy * (1 - k)]])  # dst -> src: c + k (dst - c)
    zoomed = cv2.warpAffine(ref, m, (ref.shape[1], ref.shape[0]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    return float(np.abs(zoomed[40:200, 60:260].astype(float) - img[40:200, 60:260]).mean())


@pytest.mark.parametrize("heave", [0.03, -0.02])
def test_heave_scales_the_ground_image_by_the_pinhole_model(gravel, heave):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    pose = np.array([2.0, 1.0, 0.3])
    ref = cam.render(pose)
    img = cam.render(pose, attitude=CameraAttitude(heave_m=heave))
    # pinhole: a ground offset X is seen f X / Z' px from the centre, so img(c + d) = ref(c + d Z'/Z)
    want = (GEO.height_m + heave) / GEO.height_m
    ks = np.linspace(want - 0.02, want + 0.02, 41)
    errs = [_scale_error(ref, img, k) for k in ks]
    assert ks[int(np.argmin(errs))] == pytest.approx(want, abs=0.0011)  # the best zoom is Z'/Z
    # measured ~2 grey levels at the best zoom (the image interpolated twice), 12-14 unzoomed
    assert min(errs) < 4.0 < 10.0 < _scale_error(ref, img, 1.0)


def _straight_vo(tex, pano, true_geo, calib_geo, n=12, v=0.45, dt=0.2):
    cam = GroundCamera(true_geo, tex, CameraEffects.none())
    pc = PanCamera(PanCameraGeometry(), pano, CameraEffects.none())
    vo = VisualOdometry(VOParams(ground_camera=calib_geo))
    th = 0.35
    for k in range(n):
        q = np.array([0.2 + k * v * dt * math.cos(th), 0.1 + k * v * dt * math.sin(th), th])
        pred = v * dt if k else None
        r = vo.update(cam.render(q), pc.render(q), dt, predicted_forward_m=pred)
    assert r.lost_count == 0
    return math.hypot(r.x, r.y) / ((n - 1) * v * dt)


@pytest.mark.parametrize("err", [CalibrationErrorParams.none(), CalibrationErrorParams(-0.02, 0.0, 0.0, 0.0),
                                 CalibrationErrorParams(0.03, 0.0, 0.0, 0.0), CalibrationErrorParams(0.0, 0.01, 0.0, 0.0),
                                 CalibrationErrorParams()])
def test_miscalibration_biases_the_vo_distance_by_the_expected_ratio(gravel, pano, err):
    true_geo = err.true_ground(GEO)
    ratio = _straight_vo(gravel, pano, true_geo, GEO)
    # image shift fx_true d / Z_true px, read back with Z_calib / fx_calib (3.8)
    want = (true_geo.fx / GEO.fx) * (GEO.height_m / true_geo.height_m)
    assert ratio == pytest.approx(want, abs=0.0015)  # measured within 0.0006 (sub-pixel matching)


def test_default_calibration_error_is_documented():
    e = CalibrationErrorParams()
    t = e.true_ground(GEO)
    assert (t.fx / GEO.fx) * (GEO.height_m / t.height_m) - 1 == pytest.approx(0.015, abs=0.0005)  # +1.5 % distance
    assert e.true_pan(PanCameraGeometry()).fx == pytest.approx(300.0 * 1.005)


# --------------------------------------------------------------------------- suspension


def _flat(**kw):
    return SuspensionParams(roughness_std_m=0.0, **kw)


def test_pitch_step_response_is_the_spring_damper():
    p = _flat(natural_hz=2.0, damping_ratio=0.3, pitch_per_accel=0.02)
    s = Suspension(p, 0.5)
    dt, a = 0.01, 0.8  # constant forward acceleration from rest
    pitches = []
    for k in range(400):
        s.step(np.array([0.0, 0.0, 0.0]), a * k * dt, 0.0, dt)
        pitches.append(s.attitude.pitch_rad)
    pitches = np.array(pitches)
    ss = p.pitch_per_accel * a  # 0.016 rad nose up
    assert pitches[-1] == pytest.approx(ss, rel=1e-3)
    zeta, wn = 0.3, 2 * math.pi * 2.0
    overshoot = math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta))  # 37 %
    assert pitches.max() / ss - 1 == pytest.approx(overshoot, abs=0.01)
    t_peak = math.pi / (wn * math.sqrt(1 - zeta * zeta))  # the input starts with step 1, sample i is i dt later
    assert int(np.argmax(pitches)) * dt == pytest.approx(t_peak, abs=dt)


def test_exact_discretisation_does_not_depend_on_the_step():
    out = []
    for dt in (0.02, 0.001):
        s = Suspension(_flat(roll_per_accel=0.03), 0.5)
        t = 0.0
        while t < 0.7 - 1e-9:
            s.step(np.zeros(3), 0.5, 0.4, dt)  # lateral acceleration v omega = 0.2 m/s^2 from rest
            t += dt
        out.append(s.attitude.roll_rad)
    assert out[0] == pytest.approx(out[1], rel=1e-6)
    assert out[0] > 0  # a left turn rolls the chassis outwards: left side up


@pytest.mark.parametrize("zeta", [0.01, 0.3, 1.0, 1.0 + 1e-9, 2.5, 5.0])
@pytest.mark.parametrize("dt", [1e-4, 0.01, 0.2])
def test_closed_form_discretisation_is_scipys_matrix_exponential(zeta, dt):
    from scipy.linalg import expm

    from fitorobot_nav.core.sim.suspension import _zoh

    w = 2 * math.pi * 3.0
    big = np.zeros((3, 3))  # [[A, b], [0, 0]] dt: the held-input exponential, computed independently
    big[:2, :2] = np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]]) * dt
    big[1, 2] = w * w * dt
    e = expm(big)
    ad, bd = _zoh(w, zeta, dt)
    # measured: <= 3e-14 over these cases (critical damping included)
    assert np.abs(ad - e[:2, :2]).max() < 1e-10 and np.abs(bd - e[:2, 2]).max() < 1e-10


def test_bilinear_height_is_the_grid_at_nodes_and_periodic():
    g = GroundProfile(SuspensionParams(roughness_std_m=0.008))
    n, res = g.n, g.res
    i, j = np.array([0, 5, n - 1, 17]), np.array([0, 9, n - 1, 3])
    assert np.allclose(g.height(j * res, i * res), g.grid[i, j], atol=1e-15)
    # a point between four nodes: the bilinear mix, also across the periodic seam (column n-1 to 0)
    x, y = (n - 1 + 0.25) * res, (3 + 0.5) * res
    want = (0.75 * 0.5 * g.grid[3, n - 1] + 0.25 * 0.5 * g.grid[3, 0]
            + 0.75 * 0.5 * g.grid[4, n - 1] + 0.25 * 0.5 * g.grid[4, 0])
    assert float(g.height(np.array([x]), np.array([y]))[0]) == pytest.approx(want, abs=1e-15)
    assert np.allclose(g.height(j * res + n * res, i * res - 3 * n * res), g.grid[i, j], atol=1e-12)


def test_heights_at_is_height_bit_for_bit():
    """The plain-float sampling (the suspension's step) gives numpy's values exactly, across the
    periodic seams and at negative coordinates."""
    g = GroundProfile(SuspensionParams(roughness_std_m=0.008))
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-40.0, 40.0, 2000), np.arange(-3, 4) * g.n * g.res, [-0.0, 1e-17, -1e-17]])
    y = np.concatenate([rng.uniform(-40.0, 40.0, 2000), np.arange(-3, 4) * g.res, [0.0, -1e-17, 1e-17]])
    got = np.array(g.heights_at(list(zip(x.tolist(), y.tolist()))))
    assert got.tobytes() == g.height(x, y).tobytes()
    # a point numpy's floor takes and math.floor does not (NaN, inf): numpy's values, all points
    for bad in (math.nan, math.inf, -math.inf, 1e300):
        xb = np.array([0.3, bad, -1.7])
        with np.errstate(invalid="ignore"):
            want = g.height(xb, np.array([0.1, 0.2, 0.3]))
            got = np.array(g.heights_at([(0.3, 0.1), (bad, 0.2), (-1.7, 0.3)]))
        assert got.tobytes() == want.tobytes()


def test_ground_input_of_a_tilted_plane():
    s = Suspension(SuspensionParams(), 0.5)
    alpha, beta = 0.03, -0.02  # world slopes dh/dx, dh/dy
    s.profile.height = lambda x, y: alpha * x + beta * y  # type: ignore[method-assign]
    # ground_input samples the profile through heights_at (plain floats): the same plane there
    s.profile.heights_at = lambda pts: [alpha * x + beta * y for x, y in pts]  # type: ignore[method-assign]
    th = 0.7
    hg, pg, rg = s.ground_input(np.array([1.0, 2.0, th]))
    assert hg == pytest.approx(alpha * 1.0 + beta * 2.0)
    assert pg == pytest.approx(math.atan(alpha * math.cos(th) + beta * math.sin(th)))  # uphill ahead: nose up
    assert rg == pytest.approx(math.atan(-alpha * math.sin(th) + beta * math.cos(th)))  # higher on the left


def test_roughness_profile_statistics_and_seed():
    p = SuspensionParams(roughness_std_m=0.008, roughness_length_m=0.3)
    g = GroundProfile(p)
    assert g.grid.std() == pytest.approx(0.008, rel=0.01) and abs(g.grid.mean()) < 1e-12
    assert np.array_equal(GroundProfile(p).grid, g.grid)
    assert not np.array_equal(GroundProfile(dataclasses.replace(p, seed=1)).grid, g.grid)
    # correlation length: neighbours 1 sigma apart correlate by exp(-1/4) for a Gaussian filter
    k = round(0.3 / p.field_resolution_m)
    rho = float(np.mean(g.grid * np.roll(g.grid, k, axis=1)) / g.grid.var())
    assert rho == pytest.approx(math.exp(-0.25), abs=0.1)


def test_rig_renders_the_true_moving_camera(gravel, pano):
    scene = Scene(gravel, pano)
    params = CameraRigParams(ground_effects=CameraEffects.none(), pan_effects=CameraEffects.none())
    rig = CameraRig(params, GEO, PanCameraGeometry(), scene, 0.5)
    assert rig.ground.geometry == CalibrationErrorParams().true_ground(GEO)  # the truth, not the calibration
    heaves = []
    for k in range(200):  # 2 s at 0.6 m/s
        st = PlantState(t=0.01 * k, pose=np.array([0.006 * k, 0.0, 0.0]), track_speed=np.array([0.6, 0.6]),
                        sprocket_angle=np.zeros(2), slip=np.zeros(2))
        rig.advance(st, 0.01)
        if k % 20 == 0:
            g, _ = rig.measure(st, np.random.default_rng(0))
            heaves.append(rig.last_attitude.heave_m)
            level = GroundCamera(rig.ground.geometry, gravel, CameraEffects.none()).render(st.pose)
            if abs(rig.last_attitude.heave_m) > 1e-3:
                assert np.abs(g.astype(float) - level).mean() > 1.0  # the attitude is in the image
    # camera height above the ground it sees: mm-scale, varying (5 mm roughness, 1 m tracks)
    assert 0.0005 < np.std(heaves) < 0.01
    off = CameraRig(dataclasses.replace(params, suspension=SuspensionParams(enabled=False),
                                        calibration_error=CalibrationErrorParams.none()),
                    GEO, PanCameraGeometry(), scene, 0.5)
    st = PlantState(t=0.0, pose=np.array([0.3, 0.2, 0.1]), track_speed=np.zeros(2), sprocket_angle=np.zeros(2),
                    slip=np.zeros(2))
    off.advance(st, 0.01)
    assert off.ground.geometry == GEO and off.last_attitude is None
    assert np.array_equal(off.measure(st, np.random.default_rng(0))[0],
                          GroundCamera(GEO, gravel, CameraEffects.none()).render(st.pose))
