"""The chassis the cameras ride on: heave, pitch and roll from ground roughness and acceleration.

The book assumes a flat ground and constant sinkage, i.e. a camera height that does not change
(Assumption 3), and names the camera height among the main VO error sources; on Fitorobot's
"limited suspension mechanism" (Section 3.3.1) the chassis follows the ground and squats under
acceleration. This module models that, to first order, as documented in docs/vision.md:

* **Ground**: a seeded, periodic, zero-mean height field h(x, y) (Gaussian-filtered noise of
  standard deviation ``roughness_std_m`` and correlation length ``roughness_length_m``, in world
  coordinates, so the same spot gives the same bump every time the robot passes).
* **Support**: each track rests on its contact line (length ``contact_length_m``, at y = +-b/2);
  the height under each track is sampled at ``contact_points`` points and fitted by a line. The
  ground input to the chassis is then ``heave_g`` = the mean height, ``pitch_g`` = the mean slope
  of the two lines (nose up positive), ``roll_g`` = (left mean - right mean) / b (left side up).
* **Inertia**: longitudinal acceleration ``a_x`` (the rate of the plant's forward speed) squats the
  chassis nose up by ``pitch_per_accel`` rad per m/s^2 at steady state; the lateral acceleration
  ``a_y = v omega`` rolls it outwards by ``roll_per_accel`` rad per m/s^2.
* **Spring-damper**: each of heave, pitch and roll follows its input u through a second-order
  system ``q'' = w^2 (u - q) - 2 zeta w q'`` (natural frequency ``natural_hz``, damping ratio
  ``damping_ratio``), discretised exactly for an input held over each physics step (zero-order
  hold, the matrix exponential), so it is stable for any step.

The result is a :class:`~fitorobot_nav.core.sim.cameras.CameraAttitude`; the camera rig renders
the ground camera from :meth:`Suspension.camera_attitude`: the chassis' pitch and roll, and its
heave minus the ground height at the camera's view point (the camera's height above the ground
it sees changes with the bumps the tracks bridge). Heave changes the image scale, pitch and roll
give perspective.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.sim.cameras import CameraAttitude
from fitorobot_nav.core.sim.textures import _noise


@dataclass(frozen=True)
class SuspensionParams:
    """Chassis motion that moves the cameras (docs/vision.md, "Cameras that move")."""

    enabled: bool = field(default=True, metadata={
        "doc": "the cameras ride on a moving chassis (False: level, at the nominal height, as the book assumes)"})
    seed: int = field(default=0, metadata={"range": (0, 2**32 - 1), "doc": "seed of the ground roughness field"})
    roughness_std_m: float = field(default=0.005, metadata={
        "range": (0.0, 0.2), "doc": "standard deviation of the ground height field [m] (a gravel path: ~5 mm)"})
    roughness_length_m: float = field(default=0.3, metadata={
        "range": (0.02, 10.0), "doc": "correlation length (Gaussian sigma) of the ground height field [m]"})
    contact_length_m: float = field(default=1.0, metadata={
        "range": (0.05, 5.0), "doc": "length of each track's ground contact [m] (the 1.5 m robot outline)"})
    contact_points: int = field(default=5, metadata={"range": (2, 50),
                                                     "doc": "height samples along each track's contact"})
    natural_hz: float = field(default=3.0, metadata={
        "range": (0.1, 50.0), "doc": "natural frequency of heave, pitch and roll [Hz] (a stiff tracked chassis)"})
    damping_ratio: float = field(default=0.3, metadata={"range": (0.01, 5.0),
                                                        "doc": "damping ratio of heave, pitch and roll"})
    pitch_per_accel: float = field(default=0.01, metadata={
        "range": (0.0, 1.0), "doc": "steady nose-up pitch per m/s^2 of forward acceleration [rad s^2/m] (squat)"})
    roll_per_accel: float = field(default=0.01, metadata={
        "range": (0.0, 1.0), "doc": "steady outward roll per m/s^2 of lateral acceleration v omega [rad s^2/m]"})
    field_size_px: int = field(default=256, metadata={"range": (16, 4096),
                                                      "doc": "side of the periodic height-field grid [px]"})
    field_resolution_m: float = field(default=0.05, metadata={"range": (0.001, 1.0),
                                                              "doc": "ground size of one height-field cell [m]"})


_INT_RANGE = 2.0 ** 62  # grid coordinates that heights_at takes in plain floats


class GroundProfile:
    """The seeded periodic ground height field h(x, y) [m], bilinear between grid cells."""

    def __init__(self, params: SuspensionParams) -> None:
        n, res = params.field_size_px, params.field_resolution_m
        rng = np.random.default_rng([params.seed, 271828])
        sigma_px = params.roughness_length_m / res
        if params.roughness_std_m > 0:
            h = params.roughness_std_m * _noise(rng, (n, n), max(sigma_px, 0.5)).astype(np.float64)
        else:
            h = np.zeros((n, n))
        self.grid: NDArray[np.float64] = h - h.mean()
        self.res = res
        self.n = n
        # the grid with its first row and column repeated at the end: the four corners of a
        # cell are then flat[k], flat[k + 1], flat[k + n + 1], flat[k + n + 2], no wrap-around
        self._flat = np.pad(self.grid, ((0, 1), (0, 1)), mode="wrap").ravel()
        self._flat_list: list[float] = self._flat.tolist()  # for heights_at (plain floats)

    def height(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """h at world points (x, y) [m] (periodic), bilinear between grid cells."""
        c, r = np.asarray(x) / self.res, np.asarray(y) / self.res
        c0, r0 = np.floor(c), np.floor(r)
        a, b = c - c0, r - r0
        n1 = self.n + 1
        k = (r0.astype(np.int64) % self.n) * n1 + c0.astype(np.int64) % self.n
        f = self._flat
        v00, v01, v10, v11 = f[k], f[k + 1], f[k + n1], f[k + n1 + 1]
        return np.asarray(v00 + a * (v01 - v00) + b * (v10 - v00) + a * b * (v00 - v01 - v10 + v11), dtype=np.float64)

    def heights_at(self, points: list[tuple[float, float]]) -> list[float]:
        """:meth:`height` at a few points, in plain floats: the same IEEE operations in the same
        order, so the same values bit for bit (the suspension's 10 points every physics step,
        where numpy's per-call overhead was three quarters of the cost)."""
        res, n, f = self.res, self.n, self._flat_list
        n1 = n + 1
        out = []
        for x, y in points:
            c, r = x / res, y / res
            if not (-_INT_RANGE < c < _INT_RANGE and -_INT_RANGE < r < _INT_RANGE):
                # NaN, inf or beyond int64 (math.floor raises or differs): numpy's own values
                xs, ys = zip(*points)
                out_np: list[float] = self.height(np.array(xs, dtype=float), np.array(ys, dtype=float)).tolist()
                return out_np
            c0, r0 = math.floor(c), math.floor(r)
            # + 0.0: numpy's c - floor(c) is +0.0 at c = -0.0, where c - int(floor(c)) is -0.0
            a, b = c - c0 + 0.0, r - r0 + 0.0
            k = (r0 % n) * n1 + c0 % n  # Python's % is numpy's on int64 (the divisor's sign)
            v00, v01, v10, v11 = f[k], f[k + 1], f[k + n1], f[k + n1 + 1]
            out.append(v00 + a * (v01 - v00) + b * (v10 - v00) + a * b * (v00 - v01 - v10 + v11))
        return out


def _zoh(w: float, zeta: float, dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact discretisation of q'' = w^2 (u - q) - 2 zeta w q' (state [q, q']) for u held over dt.

    A = [[0, 1], [-w^2, -2 zeta w]] is 2x2, so its exponential has the closed form of
    Cayley-Hamilton: with s = tr(A) / 2 and N = A - s I, N^2 = delta I, delta = w^2 (zeta^2 - 1),
    and exp(A dt) = e^(s dt) (C I + S N), C = cosh(sqrt(delta) dt), S = sinh(sqrt(delta) dt) /
    sqrt(delta) (cos and sin for delta < 0; 1 and dt at delta = 0). The held input's fixed point
    is [u, 0], so b_d = (I - A_d) [1, 0]^T. (tests/test_suspension.py checks it against scipy's expm.)
    """
    s = -zeta * w
    delta = w * w * (zeta * zeta - 1.0)
    r = math.sqrt(abs(delta))
    if r * dt < 1e-8:
        c, sn = 1.0, dt
    elif delta > 0:
        c, sn = math.cosh(r * dt), math.sinh(r * dt) / r
    else:
        c, sn = math.cos(r * dt), math.sin(r * dt) / r
    n = np.array([[-s, 1.0], [-w * w, s]])
    ad = math.exp(s * dt) * (c * np.eye(2) + sn * n)
    return ad, np.eye(2)[:, 0] - ad[:, 0]


class Suspension:
    """Steps the chassis with the plant: ``step(pose, v, omega, dt)``; ``attitude`` is the result."""

    def __init__(self, params: SuspensionParams, b: float) -> None:
        self.params = params
        self.b = b
        self.profile = GroundProfile(params)
        k = params.contact_points
        xs = np.linspace(-0.5 * params.contact_length_m, 0.5 * params.contact_length_m, k)
        # body-frame sample points: right track then left track
        self._bx = np.concatenate([xs, xs])
        self._by = np.concatenate([np.full(k, -0.5 * b), np.full(k, 0.5 * b)])
        self._bxy = list(zip(self._bx.tolist(), self._by.tolist()))
        # the least-squares fit of the samples is linear in the heights: heave = the mean of
        # all, pitch slope = the mean of the two tracks' line slopes, roll = (left mean - right
        # mean) / b, one (3, 2k) matrix applied at every step
        xc = xs - xs.mean()
        den = float(np.sum(xc * xc))
        ones = np.full(k, 1.0 / k)
        self._fit = np.array([np.concatenate([ones, ones]) / 2.0,
                              np.concatenate([xc, xc]) / (2.0 * den),
                              np.concatenate([-ones, ones]) / b])
        self._state = np.zeros((3, 2))  # heave, pitch, roll: [value, rate]
        self._v_prev: float | None = None
        self._pose: NDArray[np.float64] | None = None
        self._disc: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self.attitude = CameraAttitude()

    def ground_input(self, pose: NDArray[np.float64]) -> tuple[float, float, float]:
        """(heave_g, pitch_g, roll_g) of the ground under the tracks at ``pose``."""
        c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
        x, y = float(pose[0]), float(pose[1])
        # the world points in plain floats (numpy's elementwise x + c bx - s by, in its order)
        h = self.profile.heights_at([(x + c * bx - s * by, y + s * bx + c * by) for bx, by in self._bxy])
        heave, slope, roll = self._fit @ np.array(h)  # the fit's product stays numpy's (BLAS)
        return float(heave), math.atan(float(slope)), math.atan(float(roll))

    def step(self, pose: NDArray[np.float64], v: float, omega: float, dt: float) -> CameraAttitude:
        """Advance by dt at the plant's pose and body velocities; returns the new attitude."""
        p = self.params
        if not p.enabled or not dt > 0:
            return self.attitude
        first = self._v_prev is None
        a_x = 0.0 if self._v_prev is None else (v - self._v_prev) / dt
        self._v_prev = v
        a_y = v * omega
        hg, pg, rg = self.ground_input(pose)
        u = np.array([hg, pg + p.pitch_per_accel * a_x, rg + p.roll_per_accel * a_y])
        self._pose = np.asarray(pose, dtype=float)
        if first:  # start at rest on the ground
            self._state = np.column_stack([u, np.zeros(3)])
        if self._disc is None or self._disc[0] != dt:
            ad, bd = _zoh(2.0 * math.pi * p.natural_hz, p.damping_ratio, dt)
            self._disc = (dt, ad, bd)
        _, ad, bd = self._disc
        self._state = self._state @ ad.T + u[:, None] * bd[None, :]
        self.attitude = CameraAttitude(heave_m=float(self._state[0, 0]), pitch_rad=float(self._state[1, 0]),
                                       roll_rad=float(self._state[2, 0]))
        return self.attitude

    def camera_attitude(self, offset_m: float) -> CameraAttitude:
        """The attitude for rendering a camera ``offset_m`` ahead of the centre: the chassis'
        pitch and roll, and its heave relative to the ground the camera sees (the ground under
        the camera, at h(view point), is the plane the image shows)."""
        if self._pose is None:
            return self.attitude
        c, s = math.cos(float(self._pose[2])), math.sin(float(self._pose[2]))
        view = self.profile.height(np.array([self._pose[0] + offset_m * c]), np.array([self._pose[1] + offset_m * s]))
        a = self.attitude
        return CameraAttitude(heave_m=a.heave_m - float(view[0]), pitch_rad=a.pitch_rad, roll_rad=a.roll_rad)
