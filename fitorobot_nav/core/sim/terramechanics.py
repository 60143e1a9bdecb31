"""A dynamic skid-steer plant: planar rigid body on two tracks with track-soil shear.

Nothing here imposes slip: the longitudinal slip of each track, the lateral skid and
the shift of the instantaneous centres of rotation come out of the force balance.

Body frame: x forward, y to the left, origin at the centre of the contact patches
(the centre of gravity, assumed at the geometric centre). Body velocities
``(v_x, v_y, omega)``; track speeds ``V_j`` (rho * sprocket rate) of the right (j = 0,
y_j = -b/2) and left (j = 1, y_j = +b/2) tracks.

Track-soil interaction (Wong, *Theory of Ground Vehicles*, tracked-vehicle steering;
Wong & Chiang 2001):
- each contact patch (length L, width w) is cut into N elements along its length at
  x_e (centres); every element carries the uniform normal pressure p = W_j / (w L);
- a track element at (x_e, y_j) slides over the ground with the slip velocity
  (v_x - omega y_j - V_j, v_y + omega x_e); integrating it over the element's time in
  contact, from where it entered the patch (the front for V_j >= 0), gives the shear
  displacement in the steady state (Wong & Chiang's eqs):
      j_x = (v_x - omega y_j - V_j) d / V_c,
      j_y = (v_y d + s omega (L^2/4 - x_e^2) / 2) / V_c,
  d = L/2 - s x_e the distance travelled in contact, s = sign(V_j);
  V_c = sqrt(V_j^2 + v_cap^2) caps the contact time near zero track speed (a track
  at rest under a sliding body would otherwise accumulate an unbounded displacement:
  the cap v_cap = 0.05 m/s bounds it by (L / v_cap) times the slip velocity);
- shear stress: Janosi-Hanamoto with Mohr-Coulomb strength,
      |tau| = (c + p tan(phi)) (1 - exp(-|j| / K)),  |j| = sqrt(j_x^2 + j_y^2),
  acting against the element's slip velocity (Wong & Chiang): in a turn the lateral
  slip velocity omega x_e changes sign along the patch, so the lateral stresses of the
  front and rear halves oppose each other and make the turning-resistance moment.
  The direction is averaged exactly over each element (u_y is linear along it), with
  |u_x| regularised over slip_eps = 1e-4 m/s, so the forces stay smooth in the state;
- motion resistance per track: Bekker compaction R_c = w k z0^(n+1) / (n + 1) with
  k = k_c / w + k_phi and the sinkage z0 = (p / k)^(1/n), plus the rolling resistance
  f_roll W_j of a rigid surface, against the track's ground speed; the tracks'
  internal resistance f_in W_j against the track speed (Wong treats it as part of the
  motion resistance the thrust must overcome);
- on a slope the weight's component along the ground acts on the body and the normal
  load is W cos(alpha).

Longitudinal and lateral forces and the yaw moment are sums over both patches;
the body follows m (dv_x/dt - omega v_y) = F_x, m (dv_y/dt + omega v_x) = F_y,
I_z domega/dt = M_z.

Drive: each track's motor has a linear torque-speed line (a DC motor, or a hydrostatic
drive's pressure droop): its no-load speed V0_j follows the PI effort with the
actuator lag tau (exact first-order step, as the kinematic plant), and under the
track's ground thrust T_j the speed drops,  V_j = V0_j - v_max T_j / F_stall.  The load
therefore feeds back into the encoder speed and the PI loop must raise its effort to
hold the set-point under load.

Stiffness: dF/dv near small slip is about W tan(phi) L / (2 K V), a time constant of a
few ms against the 10 ms physics step. Each step is an implicit Euler step of the five
unknowns (v_x, v_y, omega, V_r, V_l), solved by Newton's method warm-started from the
previous step, with the Jacobian by finite differences evaluated in one vectorised batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.sim.params import PlantParams, TerrainParams
from fitorobot_nav.core.sim.params import SoilParams as SoilParams  # re-exported: their old home
from fitorobot_nav.core.sim.params import VehicleParams as VehicleParams

if TYPE_CHECKING:
    from fitorobot_nav.core.models import RobotParams
    from fitorobot_nav.core.sim.state import PlantState

FloatArray = NDArray[np.float64]
G = 9.81


@dataclass(frozen=True)
class SoilField:
    """Seeded, smooth spatial variation: factors (strength, K) = 1 + std * sum of cosines."""

    wavevectors: FloatArray  # (2 fields, M, 2)
    phases: FloatArray  # (2, M)
    std: float

    @staticmethod
    def make(params: SoilParams, rng: np.random.Generator, modes: int = 8) -> SoilField:
        k = 2 * math.pi / params.variation_length_m
        mag = k * rng.uniform(0.5, 1.5, (2, modes))
        ang = rng.uniform(0, 2 * math.pi, (2, modes))
        wv = np.stack([mag * np.cos(ang), mag * np.sin(ang)], axis=-1)
        return SoilField(wv, rng.uniform(0, 2 * math.pi, (2, modes)), params.variation_std)

    def factors(self, xy: FloatArray) -> FloatArray:
        """(2 fields, P points) multiplicative factors at world points xy (P, 2), >= 0.2."""
        if self.std == 0:
            return np.ones((2, len(xy)))
        m = self.phases.shape[1]
        arg = np.einsum("fmk,pk->fpm", self.wavevectors, xy) + self.phases[:, None, :]
        f = 1.0 + self.std * math.sqrt(2.0 / m) * np.cos(arg).sum(-1)
        return np.asarray(np.maximum(f, 0.2), dtype=float)


def compaction_resistance(soil: SoilParams, load_n: float, width: float, length: float) -> float:
    """Bekker compaction resistance of one track [N] for a uniform pressure."""
    k = (1000.0 * soil.k_c_kn / width + 1000.0 * soil.k_phi_kn)
    if k <= 0 or load_n <= 0:
        return 0.0
    p = load_n / (width * length)
    z0 = (p / k) ** (1.0 / soil.n)
    return float(width * k * z0 ** (soil.n + 1.0) / (soil.n + 1.0))


def sinkage(soil: SoilParams, load_n: float, width: float, length: float) -> float:
    k = (1000.0 * soil.k_c_kn / width + 1000.0 * soil.k_phi_kn)
    if k <= 0 or load_n <= 0:
        return 0.0
    return float((load_n / (width * length) / k) ** (1.0 / soil.n))


def wong_thrust(i: float, soil: SoilParams, load_n: float, width: float, length: float) -> float:
    """Closed-form thrust of one track at slip i (straight line, uniform pressure):
    F = (A c + W tan phi) [1 - K / (i L) (1 - exp(-i L / K))]."""
    a = width * length
    fmax = a * 1000.0 * soil.cohesion_kpa + load_n * math.tan(math.radians(soil.friction_angle_deg))
    x = i * length / soil.shear_modulus_m
    return float(fmax * (1.0 - (-math.expm1(-x)) / x)) if x > 0 else 0.0


@dataclass(frozen=True)
class PatchConstants:
    """Per-step constants of the patch integrals (see :meth:`TrackSoilModel.prepare`)."""

    d: FloatArray  # distance each element travelled in contact (2, N)
    dq: FloatArray  # sign * (L^2/4 - x^2) / 2 (2, N)
    coef: FloatArray  # tau_max dA * strength factor (1, 2, 1)
    invK: FloatArray  # 1 / (K * factor) (1, 2, 1)
    slope: tuple[float, float]  # weight component along the ground, body frame [N]


class TrackSoilModel:
    """Forces and moment on the body from both tracks (vectorised over a batch of states)."""

    def __init__(self, vehicle: VehicleParams, soil: SoilParams, b: float) -> None:
        self.vehicle, self.soil, self.b = vehicle, soil, b
        n, L, w = vehicle.elements, vehicle.contact_length_m, vehicle.track_width_m
        h = L / n
        self.x = L / 2 - (np.arange(n) + 0.5) * h  # element centres, front first
        self.y = np.array([-b / 2, b / 2])  # right, left
        self.dA = w * h
        self.h = h
        self.q = 0.5 * (L * L / 4 - self.x ** 2)
        self.L = L
        alpha = math.radians(soil.slope_deg)
        self.weight = vehicle.mass_kg * G
        self.normal_load = self.weight * math.cos(alpha)  # both tracks
        self.load = 0.5 * self.normal_load  # per track
        self.pressure = self.load / (w * L)
        self.tan_phi = math.tan(math.radians(soil.friction_angle_deg))
        self.tau_max = 1000.0 * soil.cohesion_kpa + self.pressure * self.tan_phi
        self.r_ground = compaction_resistance(soil, self.load, w, L) + soil.rolling_resistance * self.load
        self.r_internal = vehicle.internal_resistance * self.load
        self.slope_force = self.weight * math.sin(alpha)
        self.slope_heading = math.radians(soil.slope_heading_deg)
        self._y3 = self.y[None, :, None]
        self._x3 = self.x[None, None, :]
        self._mr_ground, self._mr_internal = -self.r_ground, -self.r_internal
        self._mr_belly: FloatArray | None = None  # a high-centred belly's drag per track (terrain maps)
        self._cache: tuple[tuple[float, ...], PatchConstants] | None = None
        self._work: dict[int, tuple[FloatArray, ...]] = {}  # forces' work arrays, by batch size

    def prepare(self, sign: FloatArray, factors: FloatArray, theta: float) -> PatchConstants:
        """Per-step constants: the direction each track moves (``sign`` (2,), +1 forward),
        the local soil factors (2 fields, 2 tracks: strength, K) and the heading (slope).
        They change only when a track reverses, the soil factors are refreshed or (on a
        slope) the heading moves, so the last ones are reused (compared by value)."""
        key = (*sign.tolist(), *factors.ravel().tolist(), theta if self.slope_force else 0.0)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        d = self.L / 2 - sign[:, None] * self.x[None, :]  # distance travelled in contact (2, N)
        slope = (0.0, 0.0)
        if self.slope_force:
            a = self.slope_heading - theta
            slope = (-self.slope_force * math.cos(a), -self.slope_force * math.sin(a))
        c = PatchConstants(d=d, dq=sign[:, None] * self.q[None, :],
                           coef=((self.tau_max * self.dA) * factors[0])[None, :, None],
                           invK=(1.0 / (self.soil.shear_modulus_m * factors[1]))[None, :, None], slope=slope)
        self._cache = (key, c)
        return c

    def forces(self, z: FloatArray, c: PatchConstants) -> tuple[FloatArray, FloatArray]:
        """Generalised forces for states z (B, 5) = (v_x, v_y, omega, V_r, V_l).

        Returns (F, T): F (B, 3) = (F_x, F_y, M_z) on the body, T (B, 2) the ground's
        longitudinal thrust on each track (the motor's load); ``c`` from :meth:`prepare`.
        """
        # Every value is computed by the same numpy operation, on the same operands and in the
        # same order as the plain expressions in the comments, so the results are bit for bit
        # theirs; the work arrays are reused (out=) and the elementwise kernels see one
        # contiguous broadcast at a time (the step calls this with 6 states, 50-100 times per
        # simulated second: allocation and broadcasting were a third of its cost).
        nb = z.shape[0]
        wk = self._work.get(nb)
        if wk is None:
            wk = self._work[nb] = tuple(np.empty((nb, 2, self.x.size)) for _ in range(5))
        zz = z[:, :, None]
        vx, vy, w, V = zz[:, 0:1], zz[:, 1:2], zz[:, 2:3], zz[:, 3:5]
        inv = 1.0 / np.hypot(V, self.vehicle.v_cap_mps)
        ux = (vx - V) - w * self._y3  # slip velocity of each element (B, 2, N)
        uy = vy + w * self._x3
        r = self._shear_displacement(ux, vy, w, inv, c, wk)
        T, ty = self._element_stresses(r, ux, uy, w, c, wk)
        return self._body_forces(z, T, ty, c), T

    def _shear_displacement(self, ux: FloatArray, vy: FloatArray, w: FloatArray, inv: FloatArray,
                            c: PatchConstants, wk: tuple[FloatArray, ...]) -> FloatArray:
        """|j| of every element (in wk[0]): hypot(ux * inv * d, (vy * d + w * dq) * inv)."""
        big1, big2, big3 = wk[0], wk[1], wk[2]
        np.multiply(ux * inv, c.d, out=big1)
        np.multiply(vy, c.d, out=big2)
        np.multiply(w, c.dq, out=big3)
        np.add(big2, big3, out=big2)
        np.multiply(big2, inv, out=big2)
        return np.hypot(big1, big2, out=big1)

    def _element_stresses(self, r: FloatArray, ux: FloatArray, uy: FloatArray, w: FloatArray,
                          c: PatchConstants, wk: tuple[FloatArray, ...]) -> tuple[FloatArray, FloatArray]:
        """Each track's longitudinal thrust T (B, 2) and the elements' lateral forces ty (B, 2, N)."""
        # |tau| from the shear displacement; its direction against the slip velocity (Wong &
        # Chiang), averaged exactly over each element: u_y varies linearly along it by
        # omega h while u_x is constant, and the lateral direction flips where u_y = 0, so
        # the cell average keeps the forces smooth as the flip moves through the elements
        big2, big3, big4, big5 = wk[1], wk[2], wk[3], wk[4]
        m = np.hypot(ux, self.vehicle.slip_eps_mps)  # |u_x| regularised over slip_eps
        dy = np.hypot(w * self.h, 1e-6)  # |omega| h (>= 1e-6 m/s), (B, 1, 1)
        inv_dy = 1.0 / dy
        half = 0.5 * dy
        a, b = uy - half, uy + half
        # g = coef * expm1(-r * invK) * inv_dy: -|tau| dA, over the cell's u_y range
        np.negative(r, out=big2)
        np.multiply(big2, c.invK, out=big2)
        np.expm1(big2, out=big2)
        np.multiply(c.coef, big2, out=big2)
        g = np.multiply(big2, inv_dy, out=big2)
        # ty = g * (hypot(m, b) - hypot(m, a)): the mean of u_y / |u| over the cell
        np.hypot(m, b, out=big3)
        np.hypot(m, a, out=big4)
        np.subtract(big3, big4, out=big3)
        ty = np.multiply(g, big3, out=big3)
        # T = (g * ux * (arcsinh(b / m) - arcsinh(a / m))).sum(-1): the mean of u_x / |u|
        np.divide(b, m, out=big4)
        np.arcsinh(big4, out=big4)
        np.divide(a, m, out=big5)
        np.arcsinh(big5, out=big5)
        np.subtract(big4, big5, out=big4)
        np.multiply(g, ux, out=big5)
        np.multiply(big5, big4, out=big5)
        return big5.sum(-1), ty

    def _body_forces(self, z: FloatArray, T: FloatArray, ty: FloatArray, c: PatchConstants) -> FloatArray:
        """(F_x, F_y, M_z) (B, 3): the thrusts, the motion resistances and the slope."""
        Ty = ty.sum(-1)
        # motion resistances: ground (compaction, rolling) against the track's ground
        # speed, internal against the track speed; a smooth sign over resistance_eps
        vg = z[:, 0:1] - z[:, 2:3] * self.y
        Vt = z[:, 3:5]
        e = self.vehicle.resistance_eps_mps
        TR = T + self._mr_ground * vg / np.hypot(vg, e) + self._mr_internal * Vt / np.hypot(Vt, e)
        if self._mr_belly is not None:
            # the hull's Coulomb friction: its sign smoothed over belly_eps only (a static friction
            # in effect; over resistance_eps the stalled robot crept at 0.017 m/s, the speed where
            # the regularised drag fell to the thrust)
            TR = TR + self._mr_belly * vg / np.hypot(vg, self.vehicle.belly_eps_mps)
        out = np.empty((z.shape[0], 3))
        sx, sy = c.slope
        out[:, 0] = TR.sum(-1) + sx
        out[:, 1] = Ty.sum(-1) + sy
        out[:, 2] = (ty @ self.x).sum(-1) - TR @ self.y
        return out


@dataclass
class DynamicState:
    z: FloatArray  # (v_x, v_y, omega, V_r, V_l)
    v0: FloatArray  # no-load track speeds (actuator state)
    newton_iterations: int = 0


class TerramechanicsBody:
    """Implicit integration of the body and track speeds for one physics step."""

    def __init__(self, vehicle: VehicleParams, soil: SoilParams, b: float, v_max: float) -> None:
        self.model = TrackSoilModel(vehicle, soil, b)
        self.vehicle, self.v_max = vehicle, v_max
        self.droop = v_max / vehicle.stall_force_n
        self._scale = np.array([1 / vehicle.mass_kg, 1 / vehicle.mass_kg, 1 / vehicle.yaw_inertia_kgm2])
        h = 1e-7
        self._probe = np.vstack([np.zeros(5), h * np.eye(5)])
        self._inv_h = 1.0 / h

    def residual(self, z: FloatArray, base: FloatArray, gain: float, v0_new: FloatArray,
                 c: PatchConstants) -> FloatArray:
        """Implicit residuals (B, 5) of states z (B, 5): body rows z - base - gain * f(z)
        (implicit Euler: base = z_n, gain = dt; BDF2: base = (4 z_n - z_{n-1}) / 3,
        gain = 2 dt / 3), track rows the algebraic motor droop."""
        F, T = self.model.forces(z, c)
        acc = F * self._scale
        acc[:, 0] += z[:, 2] * z[:, 1]
        acc[:, 1] -= z[:, 2] * z[:, 0]
        r = np.empty_like(z)
        r[:, :3] = z[:, :3] - base[:3] - gain * acc
        r[:, 3:] = z[:, 3:] - v0_new + self.droop * T
        return r

    def step(self, z0: FloatArray, v0_new: FloatArray, dt: float, factors: FloatArray, theta: float,
             z_prev: FloatArray | None = None) -> tuple[FloatArray, int]:
        """Solve for the state after dt; returns (z, Newton iterations). With the state
        before z0 (``z_prev``, same dt) the step is BDF2 (second order, L-stable), else
        implicit Euler."""
        sign = np.where(z0[3:] >= 0.0, 1.0, -1.0)
        c = self.model.prepare(sign, factors, theta)
        if z_prev is None:
            base, gain = z0, dt
        else:
            base, gain = (4.0 * z0 - z_prev) / 3.0, 2.0 * dt / 3.0
        veh = self.vehicle
        z = z0.copy()
        R = self.residual(z[None, :] + self._probe, base, gain, v0_new, c)
        r = R[0]
        for it in range(1, veh.newton_max_iter + 1):
            J = (R[1:] - r).T * self._inv_h
            dz = np.linalg.solve(J, -r)
            size = float(np.abs(dz).max())
            if size < veh.linear_step_mps:
                # a small update: the linearly implicit step is accurate (halving the
                # physics step confirms it); no further residual evaluation
                return z + dz, it
            # damped Newton: halve the update until the residual decreases (the shear
            # force saturates within mm/s of slip near zero track speed, where a full
            # Newton step overshoots and cycles)
            n0 = float(np.abs(r).max())
            lam = 1.0
            while True:
                zt = z + lam * dz
                Rt = self.residual(zt[None, :] + self._probe, base, gain, v0_new, c)
                if float(np.abs(Rt[0]).max()) < (1.0 - 0.5 * lam) * n0 + 1e-15 or lam < 1.0 / 256:
                    break
                lam *= 0.5
            z, R, r = zt, Rt, Rt[0]
            if lam * size < veh.newton_tol:
                break
        return z, it


def icr(z: FloatArray, b: float) -> dict[str, float]:
    """Instantaneous centres of rotation of a state (v_x, v_y, omega, V_r, V_l) in the body
    frame: the vehicle's and each track's (where the track's ground velocity vanishes).
    Kinematic (no-slip) values: y_vehicle = v/omega, y_r = -b/2, y_l = +b/2, x = 0."""
    vx, vy, w, vr, vl = (float(v) for v in z)
    if abs(w) < 1e-9:
        return {"x": float("nan"), "y_vehicle": float("inf"), "y_right": float("inf"), "y_left": float("inf")}
    return {"x": -vy / w, "y_vehicle": vx / w, "y_right": (vx - vr) / w, "y_left": (vx - vl) / w}


class TerramechanicsPlant:
    """The dynamic plant behind the same interface as :class:`~fitorobot_nav.core.sim.plant.Plant`."""

    model_name = "terramechanics"

    def __init__(self, robot: RobotParams, terrain: TerrainParams, params: PlantParams,
                 vehicle: VehicleParams, rng: np.random.Generator) -> None:
        from fitorobot_nav.core.sim.state import PlantState

        self.robot, self.terrain, self.params, self.vehicle, self.rng = robot, terrain, params, vehicle, rng
        self.body = TerramechanicsBody(vehicle, terrain.soil, robot.b, robot.v_max)
        self.field = SoilField.make(terrain.soil, rng)
        self._z = np.zeros(5)
        self._v0 = np.zeros(2)
        self.newton_iterations = 0
        self.thrust = np.zeros(2)
        self.track_energy_j = 0.0  # sum of |track thrust x track speed| dt (issue 24's energy)
        self._state_cls = PlantState
        self.field_period_s = 0.1
        self._next_field_t = 0.0
        self._z_prev: FloatArray | None = None
        self._dt_prev = 0.0
        self._factors = np.ones((2, 2))
        # a terrain map's per-track soils (core.sim.terrain_map.TrackSoilMix), set by the plant node
        self.track_soils: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray, FloatArray]] | None = None
        self.track_shares: FloatArray | None = None
        self.state = PlantState(t=0.0, pose=np.asarray(params.initial_pose, dtype=float), track_speed=np.zeros(2),
                                sprocket_angle=np.zeros(2), slip=np.zeros(2), body_velocity=np.zeros(3))

    def soil_factors(self, pose: FloatArray) -> FloatArray:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        y = self.body.model.y
        xy = np.column_stack([pose[0] - s * y, pose[1] + c * y])
        return self.field.factors(xy)

    def step(self, effort: FloatArray, dt: float | None = None) -> PlantState:
        dt = self.params.dt if dt is None else dt
        s = self.state
        # the effort clipped to [-1, 1] (an infinite one to its bound), a NaN 0: np.clip's
        # values, in plain floats (this runs every physics step)
        e = [0.0 if v != v else min(max(v, -1.0), 1.0) for v in np.asarray(effort, dtype=float).tolist()]
        a = math.exp(-dt / self.params.actuator.tau_s)
        # the two-element arithmetic below in plain floats: numpy's elementwise values, in its
        # order (target = v_max e, v0_new = target + (v0 - target) a, ...), without its per-call cost
        v_max = float(self.robot.v_max)
        v0_new_l = [v_max * ej + (v0j - v_max * ej) * a for ej, v0j in zip(e, self._v0.tolist())]
        v0_new = np.array(v0_new_l)
        z0 = self._z
        # the soil under the tracks, refreshed every 0.1 m or so (its wavelength is metres)
        if s.t + 1e-9 >= self._next_field_t:
            self._factors = self.soil_factors(s.pose)
            if self.track_soils is not None:  # a terrain map: each track's own soil mix
                f, r_ground, self.track_shares, belly = self.track_soils(s.pose)
                self._factors = self._factors * f
                self.body.model._mr_ground = -r_ground  # type: ignore[assignment]  # (2,): per track
                self.body.model._mr_belly = -belly if np.any(belly > 0.0) else None
            self._next_field_t += self.field_period_s
        z, it = self.body.step(z0, v0_new, dt, self._factors, float(s.pose[2]),
                               self._z_prev if self._dt_prev == dt else None)
        self._z_prev, self._dt_prev = z0, dt
        self.newton_iterations = it
        zl = z.tolist()
        zm = [0.5 * (p + q) for p, q in zip(z0.tolist(), zl)]  # velocities held over the step (trapezoid)
        vx, vy, w = zm[:3]
        pose = se2_step(s.pose, vx, vy, w, dt)
        self._z, self._v0 = z, v0_new
        # the track thrust from the motor droop V = v0 - droop T (the residual's track rows)
        droop = self.body.droop
        thrust = [(v0_new_l[0] - zl[3]) / droop, (v0_new_l[1] - zl[4]) / droop]
        self.thrust = np.array(thrust)
        # np.sum of two non-negative values: their sum
        self.track_energy_j += (abs(thrust[0] * zl[3]) + abs(thrust[1] * zl[4])) * dt
        hb = 0.5 * self.robot.b
        sl = [0.0, 0.0]
        for j, yj in enumerate((-hb, hb)):
            V = zl[3 + j]
            if abs(V) > 0.05:
                sl[j] = 1.0 - (zl[0] - zl[2] * yj) / V
        slip = np.array(sl)
        k = dt / self.robot.rho
        self.state = self._state_cls(
            t=s.t + dt, pose=pose, track_speed=z[3:].copy(),
            sprocket_angle=np.array([ang + m * k for ang, m in zip(s.sprocket_angle.tolist(), zm[3:])]),
            slip=slip, distance=s.distance + math.hypot(vx, vy) * dt,
            body_velocity=z[:3].copy())
        return self.state


def se2_step(q: FloatArray, vx: float, vy: float, w: float, dt: float) -> FloatArray:
    """Exact pose after dt for constant body velocities (v_x, v_y, omega)."""
    x, y, th = np.asarray(q, dtype=float).tolist()
    a = w * dt
    if abs(a) < 1e-9:
        dx, dy = vx * dt, vy * dt
    else:
        sa, ca = math.sin(a), math.cos(a)
        dx = (vx * sa - vy * (1.0 - ca)) / w
        dy = (vx * (1.0 - ca) + vy * sa) / w
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, th + a])
