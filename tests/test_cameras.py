"""Camera simulator: exact pose -> image geometry, determinism, effects, speed."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from fitorobot_nav.core.sim.cameras import CameraEffects, GroundCamera, PanCamera
from fitorobot_nav.core.sim.textures import (
    TERRAINS,
    TextureParams,
    make_ground_texture,
    make_panorama,
)
from fitorobot_nav.core.vision.geometry import GroundCameraGeometry, PanCameraGeometry

GEO = GroundCameraGeometry()
PGEO = PanCameraGeometry()


@pytest.fixture(scope="module")
def gravel():
    return make_ground_texture(TextureParams(terrain="gravel"))


@pytest.fixture(scope="module")
def pano():
    return make_panorama()


def _bilinear(tile: np.ndarray, c: float, r: float) -> float:
    n = tile.shape[0]
    c0, r0 = math.floor(c), math.floor(r)
    a, b = c - c0, r - r0
    t = tile.astype(float)
    v = lambda rr, cc: t[rr % n, cc % n]  # noqa: E731
    return ((1 - a) * (1 - b) * v(r0, c0) + a * (1 - b) * v(r0, c0 + 1)
            + (1 - a) * b * v(r0 + 1, c0) + a * b * v(r0 + 1, c0 + 1))


def test_pixel_sees_documented_world_point(gravel):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    pose = np.array([1.3, -0.7, 0.9])
    img = cam.render(pose)
    for u, v in [(0, 0), (159, 119), (300, 17), (45, 230)]:
        x, y = cam.world_point(pose, u, v)
        want = _bilinear(gravel.tile, x / gravel.resolution_m, y / gravel.resolution_m)
        assert abs(float(img[v, u]) - want) <= 1.5  # warpAffine's 1/32-px fixed point + rounding
    # the image centre is l ahead of the robot centre, along the heading
    x, y = cam.world_point(pose, GEO.cx_px, GEO.cy_px)
    assert (x, y) == pytest.approx((1.3 + 0.6 * math.cos(0.9), -0.7 + 0.6 * math.sin(0.9)))


def test_forward_motion_shifts_columns_by_fx_d_over_z(gravel):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    k = 20  # px
    d = k * GEO.height_m / GEO.fx  # 0.049 m
    th = 0.4
    a = cam.render(np.array([0.2, 0.1, th]))
    b = cam.render(np.array([0.2 + d * math.cos(th), 0.1 + d * math.sin(th), th]))
    # forward motion moves the ground content towards larger u by fx d / Z
    err_shifted = np.abs(b[:, k:].astype(float) - a[:, :-k]).mean()
    err_plain = np.abs(b.astype(float) - a).mean()
    assert err_shifted < 1.0 < 10.0 < err_plain


def test_left_motion_shifts_rows_up(gravel):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    k = 12
    d = k * GEO.height_m / GEO.fy
    a = cam.render(np.array([0.0, 0.0, 0.0]))
    b = cam.render(np.array([0.0, d, 0.0]))  # robot moved left
    assert np.abs(b[:-k, :].astype(float) - a[k:, :]).mean() < 1.0


def test_texture_is_periodic_and_deterministic(gravel):
    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    p = gravel.period_m
    a = cam.render(np.array([0.3, 0.2, 1.0]))
    b = cam.render(np.array([0.3 + p, 0.2 - 2 * p, 1.0]))
    assert np.abs(a.astype(int) - b).max() <= 1
    again = make_ground_texture(TextureParams(terrain="gravel"))
    assert np.array_equal(again.tile, gravel.tile)
    other = make_ground_texture(TextureParams(terrain="gravel", seed=1, size_px=512))
    assert not np.array_equal(other.tile, gravel.tile[:512, :512])


def test_terrain_contrast():
    stds = {t: make_ground_texture(TextureParams(terrain=t, size_px=512)).std for t in TERRAINS}
    # nearly featureless: a few grey levels (chosen so VO still matches at low speed), by far the least
    assert stds["sand"] < 8.0 and stds["sand"] < 0.5 * min(stds["gravel"], stds["grass"], stds["pavement"])
    assert stds["gravel"] > 30.0
    assert stds["grass"] > 10.0 and stds["pavement"] > 10.0


def test_same_pose_and_seed_give_same_image(gravel, pano):
    eff = CameraEffects(illumination=True, world_shadows=True, body_shadow=True, gain_flicker_std=0.05)
    cam = GroundCamera(GEO, gravel, eff)
    pose = np.array([2.0, 1.0, -0.3])
    a = cam.render(pose, 0.4, 0.1, 1.7, np.random.default_rng(5))
    b = cam.render(pose, 0.4, 0.1, 1.7, np.random.default_rng(5))
    c = cam.render(pose, 0.4, 0.1, 1.7, np.random.default_rng(6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    pc = PanCamera(PGEO, pano, eff)
    assert np.array_equal(pc.render(pose, 0, 0.3, 1.0, np.random.default_rng(1)),
                          pc.render(pose, 0, 0.3, 1.0, np.random.default_rng(1)))


def _column_shift(a: np.ndarray, b: np.ndarray, half: int = 6) -> float:
    """Sub-pixel shift of b's content w.r.t. a's, from a narrow central strip."""
    c = a.shape[1] // 2
    strip = a[40:200, c - half:c + half]
    r = cv2.matchTemplate(b[40:200], strip, cv2.TM_CCOEFF_NORMED)[0]
    k = int(np.argmax(r))
    off = 0.5 * (r[k - 1] - r[k + 1]) / (r[k - 1] - 2 * r[k] + r[k + 1])
    return k + off - (c - half)


@pytest.mark.parametrize("d", [0.05, 0.1, -0.15])
def test_pan_rotation_shifts_by_fx_tan_d_and_ccw_goes_right(pano, d):
    cam = PanCamera(PGEO, pano, CameraEffects.none())
    a = cam.render(np.array([0.0, 0.0, 1.0]))
    b = cam.render(np.array([5.0, -3.0, 1.0 + d]))  # translation: no parallax (Remark 6)
    shift = _column_shift(a, b)
    # content at the centre column moves by fx tan(d); positive (right) for a CCW turn
    assert shift == pytest.approx(PGEO.fx * math.tan(d), abs=0.25)


def test_pan_wraps_around_360_degrees(pano):
    cam = PanCamera(PGEO, pano, CameraEffects.none())
    a = cam.render(np.array([0.0, 0.0, 0.2]))
    b = cam.render(np.array([0.0, 0.0, 0.2 + 2 * math.pi]))
    assert np.abs(a.astype(int) - b).max() <= 1


def test_noise_std_and_illumination_gain(gravel):
    pose = np.array([0.5, 0.5, 0.0])
    clean = GroundCamera(GEO, gravel, CameraEffects.none()).render(pose).astype(float)
    noisy = GroundCamera(GEO, gravel, CameraEffects(motion_blur=False, noise_std=4.0)).render(
        pose, rng=np.random.default_rng(0)).astype(float)
    assert np.std(noisy - clean) == pytest.approx(4.0, rel=0.05)
    eff = CameraEffects(motion_blur=False, noise=False, illumination=True, gain_amplitude=0.2,
                        offset_amplitude=0.0, illumination_period_s=8.0)
    lit = GroundCamera(GEO, gravel, eff).render(pose, t=2.0).astype(float)  # sin = 1: gain 1.2
    assert lit.mean() / clean.mean() == pytest.approx(1.2, rel=0.02)


def test_body_shadow_moves_with_heading_relative_to_sun(gravel):
    eff = CameraEffects(motion_blur=False, noise=False, body_shadow=True, sun_azimuth_rad=0.0,
                        shadow_length_m=0.4, shadow_strength=0.5)
    cam = GroundCamera(GEO, gravel, eff)
    clean = GroundCamera(GEO, gravel, CameraEffects.none())
    dark = {}
    for th in (0.0, math.pi / 2, math.pi):
        pose = np.array([0.0, 0.0, th])
        ratio = cam.render(pose).astype(float) / np.maximum(clean.render(pose).astype(float), 1)
        dark[th] = float((ratio < 0.75).mean())
    # view: x_r in [0.21, 0.99], y_r in [-0.29, 0.29]; robot outline x in [-0.75, 0.75], y in [-0.35, 0.35]
    # sun ahead: shadow shifted back to x <= 0.35, a strip of (0.35 - 0.21) / 0.78 = 18 % of the view
    assert dark[0.0] == pytest.approx(0.18, abs=0.03)
    assert dark[math.pi] > 0.99  # sun behind: the whole view is shaded
    # sun on the right: shadow shifted left to y >= 0.05 (an edge along the image) and still ending at
    # x = 0.75: (0.29 - 0.05) / 0.59 * (0.75 - 0.21) / 0.78 = 28 %
    assert dark[math.pi / 2] == pytest.approx(0.28, abs=0.03)


def test_world_shadows_move_with_the_ground_and_patches_are_flat(gravel):
    eff = CameraEffects(motion_blur=False, noise=False, world_shadows=True, world_shadow_fraction=0.5)
    cam, clean = GroundCamera(GEO, gravel, eff), GroundCamera(GEO, gravel, CameraEffects.none())
    fracs = []
    for x in np.linspace(0.0, 4.0, 9):
        pose = np.array([x, 0.0, 0.0])
        fracs.append(float((cam.render(pose).astype(float) < 0.8 * clean.render(pose)).mean()))
    assert min(fracs) < 0.5 < max(fracs)  # shadow shapes enter and leave the view
    flat = GroundCamera(GEO, gravel, CameraEffects(motion_blur=False, noise=False, featureless_patches=True,
                                                  patch_fraction=1.0)).render(np.zeros(3))
    assert flat.std() < 0.6


def test_motion_blur_smooths_along_the_motion(gravel):
    pose = np.array([0.0, 0.0, 0.0])
    eff = CameraEffects(noise=False, exposure_s=0.05, vibration_blur_px_per_mps2=0.0)
    img = GroundCamera(GEO, gravel, eff).render(pose, v=1.0).astype(float)
    gu = np.abs(np.diff(img, axis=1)).mean()
    gv = np.abs(np.diff(img, axis=0)).mean()
    assert gu < 0.4 * gv  # blur length 1.0 * 0.05 * 200 / 0.49 = 20 px along the columns

# Render speed is measured by `fitorobot-nav bench` (vision.frame), not asserted here.


def test_warp_inside_the_tile_is_bit_identical_to_the_wrapping_warp(gravel):
    """The ground render's fast path (cameras._border: BORDER_CONSTANT, IPP off, when the whole
    footprint lies inside the tile) gives the very pixels of the periodic BORDER_WRAP warp, for
    the level (affine) and the moving (perspective) camera; both paths are exercised."""
    from fitorobot_nav.core.sim.cameras import CameraAttitude, _border, _ipp

    cam = GroundCamera(GEO, gravel, CameraEffects.none())
    rng = np.random.default_rng(7)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    used = {cv2.BORDER_CONSTANT: 0, cv2.BORDER_WRAP: 0}
    for k in range(120):
        pose = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(-7, 7)])
        margin = int(rng.integers(0, 9))
        w, h = GEO.width + 2 * margin, GEO.height + 2 * margin
        if k % 2:
            att = CameraAttitude(rng.normal(0, 0.005), rng.normal(0, 0.01), rng.normal(0, 0.01))
            m = cam.homography(pose, att, margin)
            warp = cv2.warpPerspective
        else:
            m = np.vstack([cam.affine(pose, margin), [0.0, 0.0, 1.0]])
            warp = cv2.warpAffine
        border = _border(cam._tile.shape, m, w, h)
        used[border] += 1
        mm = m if warp is cv2.warpPerspective else m[:2]
        ref = warp(cam._tile, mm, (w, h), flags=flags, borderMode=cv2.BORDER_WRAP)
        with _ipp(border == cv2.BORDER_WRAP):
            fast = warp(cam._tile, mm, (w, h), flags=flags, borderMode=border)
        assert np.array_equal(fast, ref), (k, border)
    assert min(used.values()) >= 20, used  # measured: about 60 % of the views inside the 2048 px tile
