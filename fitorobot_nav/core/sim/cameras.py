"""Simulated cameras for visual odometry and the visual compass (Chapter 3).

:class:`GroundCamera` renders the ground under the downward camera of Fig. 3.2 from a
:class:`~fitorobot_nav.core.sim.textures.GroundTexture` with one ``cv2.warpAffine`` of the
periodic tile; :class:`PanCamera` renders a window of a 360-degree
:class:`~fitorobot_nav.core.sim.textures.Panorama` with one ``cv2.remap``. The image axes
and signs are those documented in :mod:`fitorobot_nav.core.vision.geometry`.

Effects (:class:`CameraEffects`), each independently on/off, applied in the order of a real
camera: featureless patches and shadows (part of the scene), motion blur during the exposure,
illumination gain/offset, sensor noise, 8-bit quantisation.

* Motion blur: a box blur of length ``speed * exposure_s`` on the image plane (ground:
  ``v exposure fx / Z`` along the columns plus ``l omega exposure fy / Z`` along the rows,
  applied as a separable rectangle; pan: ``omega exposure fx`` along the columns), plus an
  optional vibration blur across the motion whose length grows with the speed
  (Section 3.3.1: blur and vibrations corrupt the images above ~1 m/s).
* Shadows: world-fixed shapes from the texture's shadow field (drifting at
  ``shadow_drift_mps``, e.g. clouds) and the robot's own shadow, fixed in the body frame and
  displaced away from the sun, so it sweeps across the image as the robot turns
  (Section 3.3.2, Experiment 3).
* Illumination: ``gain(t) = 1 + A sin(2 pi t / P)``, ``offset(t) = B sin(2 pi t / P + pi/2)``,
  optional per-frame gain flicker from the passed Generator.
* Noise: additive Gaussian (std in grey levels) drawn from the passed Generator.
* Featureless patches: where the texture's patch field exceeds ``1 - patch_fraction`` the
  ground is replaced by its mean grey (puddles, smooth sand).

Randomness comes only from the ``numpy.random.Generator`` passed to ``render``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from statistics import NormalDist

import cv2
import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.sim.textures import GroundTexture, Panorama
from fitorobot_nav.core.vision.geometry import GroundCameraGeometry, PanCameraGeometry

U8 = NDArray[np.uint8]
F32 = NDArray[np.float32]


@dataclass(frozen=True)
class CameraEffects:
    """Image degradations; every effect has its own on/off switch."""

    motion_blur: bool = field(default=True, metadata={"doc": "blur along the motion during the exposure"})
    exposure_s: float = field(default=0.08, metadata={"range": (0.0, 1.0), "doc": "exposure time [s]"})
    vibration_blur_px_per_mps2: float = field(default=6.0, metadata={
        "range": (0.0, 1000.0),
        "doc": "max. random blur across the motion per (m/s)^2 of speed [px] (vibrations, Section 3.3.1)"})
    noise: bool = field(default=True, metadata={"doc": "additive Gaussian sensor noise"})
    noise_std: float = field(default=2.0, metadata={"range": (0.0, 100.0), "doc": "noise std [grey levels]"})
    illumination: bool = field(default=False, metadata={"doc": "time-varying gain and offset"})
    gain_amplitude: float = field(default=0.2, metadata={"range": (0.0, 0.95), "doc": "A of gain(t)"})
    offset_amplitude: float = field(default=10.0, metadata={"range": (0.0, 128.0),
                                                            "doc": "B of offset(t) [grey levels]"})
    illumination_period_s: float = field(default=8.0, metadata={"range": (0.01, 1e6), "doc": "P [s]"})
    gain_flicker_std: float = field(default=0.0, metadata={"range": (0.0, 0.5),
                                                           "doc": "per-frame random gain std"})
    world_shadows: bool = field(default=False, metadata={"doc": "world-fixed (drifting) shadow shapes"})
    world_shadow_fraction: float = field(default=0.3, metadata={"range": (0.0, 1.0),
                                                                "doc": "fraction of the ground in shadow"})
    shadow_drift_mps: tuple[float, float] = field(default=(0.0, 0.0), metadata={
        "range": (-10.0, 10.0), "doc": "world velocity of the shadow shapes [m/s]"})
    body_shadow: bool = field(default=False, metadata={"doc": "the robot's own shadow (body-fixed)"})
    body_shadow_rect_m: tuple[float, float, float, float] = field(default=(-0.75, 0.75, -0.35, 0.35), metadata={
        "range": (-10.0, 10.0), "doc": "robot outline casting the shadow: x_min, x_max, y_min, y_max [m]"})
    sun_azimuth_rad: float = field(default=0.0, metadata={"range": (-7.0, 7.0),
                                                          "doc": "world bearing of the sun [rad]"})
    shadow_length_m: float = field(default=0.4, metadata={"range": (0.0, 10.0),
                                                          "doc": "shadow displacement away from the sun [m]"})
    shadow_strength: float = field(default=0.5, metadata={"range": (0.0, 1.0),
                                                          "doc": "fraction of light removed in shadow"})
    shadow_softness_m: float = field(default=0.02, metadata={"range": (0.0005, 1.0),
                                                             "doc": "width of the shadow edge [m]"})
    featureless_patches: bool = field(default=False, metadata={"doc": "world-fixed featureless patches"})
    patch_fraction: float = field(default=0.2, metadata={"range": (0.0, 1.0),
                                                         "doc": "fraction of the ground that is featureless"})

    @staticmethod
    def none() -> CameraEffects:
        """Every effect off: the exact geometric image."""
        return CameraEffects(motion_blur=False, noise=False)


@dataclass(frozen=True)
class CameraAttitude:
    """Pose of the chassis (which carries the cameras) relative to its rest pose on the ground
    plane below the robot centre: heave up, pitch nose up, roll left side up."""

    heave_m: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0

    def rotation(self) -> NDArray[np.float64]:
        """Body -> level frame (x forward, y left, z up): R_y(-pitch) R_x(roll)."""
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        cr, sr = math.cos(self.roll_rad), math.sin(self.roll_rad)
        ry = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])  # nose up: x tilts towards +z
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])  # left side up: y tilts towards +z
        return np.asarray(ry @ rx, dtype=np.float64)


# camera axes in the body frame: x backward, y left, z down (a proper rotation)
_R_BODY_CAM = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])


def ground_homography(g: GroundCameraGeometry, attitude: CameraAttitude, margin: int = 0) -> NDArray[np.float64]:
    """3x3 map from image (u, v, 1) to homogeneous ground (X, Y, W) in the level robot frame.

    The camera sits at body point (l, 0, Z) and looks along body -z; the chassis attitude
    moves it to ``p = R (l, 0, Z) + (0, 0, heave)`` and turns its rays ``d = R R_bc K^-1 (u, v, 1)``.
    The ray meets the ground z = 0 at ``p - (p_z / d_z) d``, i.e. ``(d_z p - p_z d) / d_z``:
    linear in (u, v, 1) over the linear d_z, a homography (pitch and roll give perspective,
    heave a change of scale ``Z / (Z + heave)``).
    """
    r = attitude.rotation()
    kinv = np.array([[1.0 / g.fx, 0.0, -(g.cx_px + margin) / g.fx],
                     [0.0, 1.0 / g.fy, -(g.cy_px + margin) / g.fy],
                     [0.0, 0.0, 1.0]])
    m = r @ _R_BODY_CAM @ kinv
    p = r @ np.array([g.offset_m, 0.0, g.height_m]) + np.array([0.0, 0.0, attitude.heave_m])
    return np.array([p[0] * m[2] - p[2] * m[0], p[1] * m[2] - p[2] * m[1], m[2]])


def _normal_lut() -> F32:
    # Inverse normal CDF at 256 quantiles, scaled by 1/sqrt(2): the sum of two such samples
    # (16 random bits) has unit variance and is Gaussian to within 8-bit quantisation.
    # statistics.NormalDist, not scipy.special.ndtri: the same float32 table (checked), and
    # importing scipy.special costs about 1 s of every run's start-up
    inv = NormalDist().inv_cdf
    q = np.array([inv((k + 0.5) / 256.0) for k in range(256)], dtype=np.float64)
    return np.asarray(q / math.sqrt(2.0 * float(np.mean(q * q))), dtype=np.float32).reshape(1, 256)


def _gaussian_noise(rng: np.random.Generator, lut: F32, shape: tuple[int, int]) -> F32:
    """Standard normal noise from the passed Generator (3x faster than standard_normal)."""
    b = np.frombuffer(rng.bytes(2 * shape[0] * shape[1]), dtype=np.uint8).reshape(2 * shape[0], shape[1])
    x = cv2.LUT(b, lut)
    return np.asarray(cv2.add(x[: shape[0]], x[shape[0]:]), dtype=np.float32)


def _odd(length: float) -> int:
    n = max(1, int(round(length)))
    return n if n % 2 == 1 else n + 1


def _blur(img: F32, len_u: float, len_v: float) -> F32:
    """Box blur of about len_u x len_v px (odd sizes, so it is centred: no image shift)."""
    ku, kv = _odd(len_u), _odd(len_v)
    if ku == 1 and kv == 1:
        return img
    return np.asarray(cv2.blur(img, (ku, kv), borderType=cv2.BORDER_REFLECT), dtype=np.float32)


def _antialiased(tile: U8, ratio: float) -> U8:
    """The tile low-pass filtered for a camera pixel ``ratio`` tile pixels wide (periodic).

    Bilinear sampling of a texture much finer than the camera pixel aliases (a photograph at
    1 mm/px seen at 2.45 mm/px); a Gaussian of sigma 0.5 sqrt(ratio^2 - 1) tile px first
    approximates the pixel's integration. Below a ratio of 1.5 (the procedural textures,
    2 mm/px) the tile is used as it is.
    """
    if ratio <= 1.5:
        return tile
    sigma = 0.5 * math.sqrt(ratio * ratio - 1.0)
    pad = int(math.ceil(4 * sigma)) + 1
    padded = np.pad(tile, pad, mode="wrap").astype(np.float32)
    out = cv2.GaussianBlur(padded, (0, 0), sigma)[pad:-pad, pad:-pad]
    res = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    res.setflags(write=False)
    return res


def _border(shape: tuple[int, ...], m: NDArray[np.float64], w: int, h: int) -> int:
    """The border mode for warping a w x h image from the periodic tile by the inverse map ``m``
    (3x3): BORDER_CONSTANT when the whole footprint lies 2 px inside the tile, else BORDER_WRAP.

    The footprint of the output rectangle is the convex hull of its corners' images (w > 0:
    the ground is in front of the camera). Inside the tile OpenCV's bilinear warp never reads a
    border pixel, so both modes give the same image; its own BORDER_CONSTANT path (IPP off, see
    _ipp) is 3x quicker than its BORDER_WRAP path (0.21 against 0.63 ms of CPU for the ground
    camera's 330 x 250 view); IPP's constant-border warp rounds differently (off by 1 grey level
    in some pixels), so it is not used. tests/test_cameras.py checks the identity."""
    c = np.array([[0.0, 0.0, 1.0], [w - 1.0, 0.0, 1.0], [0.0, h - 1.0, 1.0], [w - 1.0, h - 1.0, 1.0]]) @ m.T
    if not np.all(c[:, 2] > 0):
        return int(cv2.BORDER_WRAP)
    xy = c[:, :2] / c[:, 2:]
    inside = xy.min() >= 2.0 and xy[:, 0].max() <= shape[1] - 3.0 and xy[:, 1].max() <= shape[0] - 3.0
    return int(cv2.BORDER_CONSTANT if inside else cv2.BORDER_WRAP)


@contextlib.contextmanager
def _ipp(on: bool) -> Iterator[None]:
    """OpenCV's IPP dispatch on or off for this thread (cv2.ipp.setUseIPP is thread-local), restored after."""
    before = cv2.ipp.useIPP()
    if before == on:
        yield
        return
    cv2.ipp.setUseIPP(on)
    try:
        yield
    finally:
        cv2.ipp.setUseIPP(before)


def _soft_step(x: NDArray[np.float64], soft: float) -> NDArray[np.float64]:
    return np.clip(0.5 + x / soft, 0.0, 1.0)


class _Photometry:
    """Illumination, noise and quantisation shared by both cameras."""

    def __init__(self, effects: CameraEffects) -> None:
        self.effects = effects
        self.lut = _normal_lut()

    def finish(self, img: F32, t: float, rng: np.random.Generator) -> U8:
        e = self.effects
        if e.illumination or e.gain_flicker_std > 0:
            ph = 2 * math.pi * t / e.illumination_period_s
            gain = 1.0 + (e.gain_amplitude * math.sin(ph) if e.illumination else 0.0)
            off = e.offset_amplitude * math.cos(ph) if e.illumination else 0.0
            if e.gain_flicker_std > 0:
                gain *= 1.0 + e.gain_flicker_std * float(rng.standard_normal())
            img = np.asarray(cv2.addWeighted(img, gain, img, 0.0, off), dtype=np.float32)
        if e.noise and e.noise_std > 0:
            img = np.asarray(cv2.scaleAdd(_gaussian_noise(rng, self.lut, img.shape), e.noise_std, img),
                             dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def blur_lengths(self, du: float, dv: float, speed: float, rng: np.random.Generator) -> tuple[float, float]:
        """Blur box lengths (u, v) [px] for image-plane speeds du, dv [px/s] and body speed [m/s]."""
        e = self.effects
        if not e.motion_blur:
            return 0.0, 0.0
        lu, lv = abs(du) * e.exposure_s, abs(dv) * e.exposure_s
        if e.vibration_blur_px_per_mps2 > 0 and speed > 0:
            vib = e.vibration_blur_px_per_mps2 * speed * speed * float(rng.uniform(0.5, 1.0))
            if lu >= lv:
                lv = math.hypot(lv, vib)
            else:
                lu = math.hypot(lu, vib)
        return lu, lv


class GroundCamera:
    """Renders the downward ground camera (pose -> image is an exact affine map).

    A tile pixel (column c, row r) is the world point (c, r) * resolution_m; an image pixel
    (u, v) sees the robot-frame point ``x_r = l - (u - cx) Z / fx``, ``y_r = (v - cy) Z / fy``
    (see :mod:`fitorobot_nav.core.vision.geometry`).
    """

    def __init__(self, geometry: GroundCameraGeometry, texture: GroundTexture,
                 effects: CameraEffects | None = None) -> None:
        self.geometry = geometry
        self.texture = texture
        self.effects = effects if effects is not None else CameraEffects()
        self._photo = _Photometry(self.effects)
        half_diag = 0.5 * math.hypot(geometry.width * geometry.metres_per_px_u,
                                     geometry.height * geometry.metres_per_px_v)
        if 2 * half_diag > texture.period_m:
            raise ValueError(f"ground camera footprint ({2 * half_diag:.2f} m diagonal) larger than the ground "
                             f"texture period ({texture.period_m:.2f} m): the image would repeat")
        self._tile = _antialiased(texture.tile, min(geometry.metres_per_px_u, geometry.metres_per_px_v)
                                  / texture.resolution_m)

    # ------------------------------------------------------------------ geometry
    def affine(self, pose: np.ndarray, margin: int = 0, res: float | None = None,
               origin: tuple[float, float] = (0.0, 0.0), period_px: int | None = None) -> NDArray[np.float64]:
        """2x3 matrix mapping image (u, v) [px] to tile (column, row) [px] for ``pose``.

        ``margin`` extends the image by that many pixels on each side (for blurring).
        ``origin`` shifts the world (used for drifting shadows).
        """
        g = self.geometry
        res = self.texture.resolution_m if res is None else res
        nr, nc = self.texture.tile.shape if period_px is None else (period_px, period_px)
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(th), math.sin(th)
        rot = np.array([[c, -s], [s, c]])
        lin = rot @ np.diag([-g.metres_per_px_u, g.metres_per_px_v])
        cx, cy = g.cx_px + margin, g.cy_px + margin
        off = np.array([x - origin[0], y - origin[1]]) + rot @ np.array(
            [g.offset_m + cx * g.metres_per_px_u, -cy * g.metres_per_px_v])
        m = np.hstack([lin, off[:, None]]) / res
        m[:, 2] = np.mod(m[:, 2], (nc, nr))  # periodic tile: keep the offset small for precision
        return m

    def homography(self, pose: np.ndarray, attitude: CameraAttitude, margin: int = 0, res: float | None = None,
                   origin: tuple[float, float] = (0.0, 0.0), period_px: int | None = None) -> NDArray[np.float64]:
        """3x3 matrix mapping image (u, v, 1) [px] to homogeneous tile (column, row, 1) [px] for
        ``pose`` with the chassis at ``attitude`` (:func:`ground_homography`); arguments as
        :meth:`affine`, which it equals (up to scale) for a level chassis."""
        res = self.texture.resolution_m if res is None else res
        nr, nc = self.texture.tile.shape if period_px is None else (period_px, period_px)
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(th), math.sin(th)
        tx = np.mod((x - origin[0]) / res, nc)  # periodic tile: keep the offset small for precision
        ty = np.mod((y - origin[1]) / res, nr)
        world = np.array([[c / res, -s / res, tx], [s / res, c / res, ty], [0.0, 0.0, 1.0]])
        h = world @ ground_homography(self.geometry, attitude, margin)
        return np.asarray(h / h[2, 2], dtype=np.float64)

    def world_point(self, pose: np.ndarray, u: float, v: float,
                    attitude: CameraAttitude | None = None) -> tuple[float, float]:
        """World (x, y) seen at pixel (u, v) (with the chassis at ``attitude`` if given)."""
        g = self.geometry
        if attitude is not None:
            gx, gy, gw = ground_homography(g, attitude) @ np.array([u, v, 1.0])
            xr, yr = gx / gw, gy / gw
            c, s = math.cos(pose[2]), math.sin(pose[2])
            return float(pose[0] + c * xr - s * yr), float(pose[1] + s * xr + c * yr)
        xr = g.offset_m - (u - g.cx_px) * g.metres_per_px_u
        yr = (v - g.cy_px) * g.metres_per_px_v
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return float(pose[0] + c * xr - s * yr), float(pose[1] + s * xr + c * yr)

    # ------------------------------------------------------------------ render
    def uniform_frame(self, level: float, t: float, rng: np.random.Generator, lit: bool = True) -> U8:
        """A uniform image of grey ``level`` through the sensor: with ``lit``, a featureless
        patch filling the view (illumination, noise, quantisation as :meth:`render`); without,
        a covered lens (no light reaches the sensor: its noise alone)."""
        g, e = self.geometry, self.effects
        img = np.full((g.height, g.width), level, dtype=np.float32)
        if lit:
            return self._photo.finish(img, t, rng)
        if e.noise and e.noise_std > 0:
            img = np.asarray(cv2.scaleAdd(_gaussian_noise(rng, self._photo.lut, img.shape), e.noise_std, img),
                             dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def render(self, pose: np.ndarray, v: float = 0.0, omega: float = 0.0, t: float = 0.0,
               rng: np.random.Generator | None = None, attitude: CameraAttitude | None = None) -> U8:
        """Image (H x W uint8) at ``pose = [x, y, theta]`` moving at (v, omega) at time t.

        ``attitude``: the chassis' heave, pitch and roll (the camera rides on it); the image is
        then the exact perspective view (one ``cv2.warpPerspective``). None: the level camera
        at its nominal height (one ``cv2.warpAffine``). The motion blur, the body shadow and the
        effect fields use the level geometry (a few per cent off under attitude).
        """
        g, e, tex = self.geometry, self.effects, self.texture
        rng = rng if rng is not None else np.random.default_rng(0)
        du = v / g.metres_per_px_u  # image speed along the columns [px/s]
        dv = g.offset_m * omega / g.metres_per_px_v
        lu, lv = self._photo.blur_lengths(du, dv, abs(v) + g.offset_m * abs(omega), rng)
        margin = int(math.ceil(max(lu, lv) / 2.0)) + 1 if (lu > 1 or lv > 1) else 0
        w, h = g.width + 2 * margin, g.height + 2 * margin
        if attitude is None:
            m = self.affine(pose, margin)
            border = _border(self._tile.shape, np.vstack([m, [0.0, 0.0, 1.0]]), w, h)
            with _ipp(border == cv2.BORDER_WRAP):
                img8 = cv2.warpAffine(self._tile, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                      borderMode=border)
        else:
            m = self.homography(pose, attitude, margin)
            border = _border(self._tile.shape, m, w, h)
            with _ipp(border == cv2.BORDER_WRAP):
                img8 = cv2.warpPerspective(self._tile, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                           borderMode=border)
        if not (margin or e.noise or e.illumination or e.gain_flicker_std > 0 or e.world_shadows
                or e.body_shadow or e.featureless_patches):
            return np.asarray(img8, dtype=np.uint8)
        img = img8.astype(np.float32)
        if e.featureless_patches and e.patch_fraction > 0:
            field_ = self._aux(tex.patch_field, pose, margin, (0.0, 0.0), w, h, attitude)
            if e.patch_fraction >= 1.0:
                mask = np.ones_like(field_)
            else:  # soft edge 0.02 wide in field units (uniform marginals: area ~ patch_fraction)
                mask = np.clip((field_ - (1.0 - e.patch_fraction)) / 0.02 + 0.5, 0.0, 1.0)
            img = img + mask * (np.float32(tex.mean) - img)
        light = None
        if e.world_shadows and e.world_shadow_fraction > 0:
            origin = (e.shadow_drift_mps[0] * t, e.shadow_drift_mps[1] * t)
            field_ = self._aux(tex.shadow_field, pose, margin, origin, w, h, attitude)
            # The field has uniform marginals; a band of 0.03 in field units gives soft edges.
            light = np.clip((field_ - (1.0 - e.world_shadow_fraction)) / 0.03 + 0.5, 0.0, 1.0)
        if e.body_shadow:
            body = self._body_shadow(float(pose[2]), margin, w, h)
            light = body if light is None else np.maximum(light, body)
        if light is not None:
            img = img * (1.0 - e.shadow_strength * light)
        img = _blur(img.astype(np.float32), lu, lv)
        if margin:
            img = img[margin:margin + g.height, margin:margin + g.width]
        return self._photo.finish(np.ascontiguousarray(img, dtype=np.float32), t, rng)

    def _aux(self, fld: F32, pose: np.ndarray, margin: int, origin: tuple[float, float], w: int, h: int,
             attitude: CameraAttitude | None = None) -> F32:
        """Sample a smooth effect field at quarter resolution and upsample (4x cheaper)."""
        tex = self.texture
        # quarter-res pixel (a, b) is full-res (4a + 1.5, 4b + 1.5) under cv2.resize's alignment
        quarter = np.array([[4.0, 0.0, 1.5], [0.0, 4.0, 1.5], [0.0, 0.0, 1.0]])
        wq, hq = (w + 3) // 4 + 1, (h + 3) // 4 + 1
        if attitude is None:
            q = self.affine(pose, margin, tex.aux_resolution_m, origin, period_px=fld.shape[0]) @ quarter
            small = cv2.warpAffine(fld, q, (wq, hq), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_WRAP)
        else:
            hq_ = self.homography(pose, attitude, margin, tex.aux_resolution_m, origin, period_px=fld.shape[0])
            small = cv2.warpPerspective(fld, hq_ @ quarter, (wq, hq), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_WRAP)
        big = cv2.resize(small, (4 * wq, 4 * hq), interpolation=cv2.INTER_LINEAR)
        return np.asarray(big[:h, :w], dtype=np.float32)

    def _body_shadow(self, theta: float, margin: int, w: int, h: int) -> F32:
        """Shadow of the robot outline displaced away from the sun, in the robot frame."""
        g, e = self.geometry, self.effects
        rel = e.sun_azimuth_rad - theta
        sx, sy = -e.shadow_length_m * math.cos(rel), -e.shadow_length_m * math.sin(rel)
        x0, x1, y0, y1 = e.body_shadow_rect_m
        u = np.arange(w) - margin
        vv = np.arange(h) - margin
        xr = g.offset_m - (u - g.cx_px) * g.metres_per_px_u - sx
        yr = (vv - g.cy_px) * g.metres_per_px_v - sy
        soft = e.shadow_softness_m
        fu = _soft_step(np.minimum(xr - x0, x1 - xr), soft)
        fv = _soft_step(np.minimum(yr - y0, y1 - yr), soft)
        return np.outer(fv, fu).astype(np.float32)


class PanCamera:
    """Renders the forward camera's view of a distant 360-degree scene (Remark 6).

    Pixel (u, v) sees bearing ``theta + atan((cx - u) / fx)`` and elevation
    ``z/R = (cy - v) / fy * cos(alpha)`` on the scene cylinder; the map depends on the pose
    only through theta (no parallax).
    """

    def __init__(self, geometry: PanCameraGeometry, panorama: Panorama,
                 effects: CameraEffects | None = None) -> None:
        self.geometry = geometry
        self.panorama = panorama
        self.effects = effects if effects is not None else CameraEffects()
        self._photo = _Photometry(self.effects)
        g = geometry
        u = np.arange(g.width, dtype=np.float64)
        v = np.arange(g.height, dtype=np.float64)
        alpha = np.arctan((g.cx_px - u) / g.fx)
        elev = ((g.cy_px - v) / g.fy)[:, None] * np.cos(alpha)[None, :]
        if np.abs(elev).max() > panorama.max_elevation:
            raise ValueError(f"pan camera's vertical field of view ({g.height} px at fy = {g.fy:g} px: elevation "
                             f"up to {float(np.abs(elev).max()):.2f}) exceeds the panorama's "
                             f"({panorama.max_elevation:.2f})")
        self._map_x0 = np.broadcast_to(alpha * panorama.cols_per_rad, (g.height, g.width)).astype(np.float32)
        self._map_y = (panorama.horizon_row - elev * panorama.rows_per_unit).astype(np.float32)

    def render(self, pose: np.ndarray, v: float = 0.0, omega: float = 0.0, t: float = 0.0,
               rng: np.random.Generator | None = None) -> U8:
        """Image (H x W uint8) at heading ``pose[2]`` turning at omega (v only drives vibration)."""
        g, pano = self.geometry, self.panorama
        rng = rng if rng is not None else np.random.default_rng(0)
        n = pano.image.shape[1]
        shift = np.float32(math.fmod(float(pose[2]) * pano.cols_per_rad, n) % n)
        img = cv2.remap(pano.image, self._map_x0 + shift, self._map_y, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_WRAP).astype(np.float32)
        lu, lv = self._photo.blur_lengths(omega * g.fx, 0.0, abs(v), rng)
        img = _blur(img, lu, lv)
        return self._photo.finish(img, t, rng)
