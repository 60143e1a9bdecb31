"""The simulated slipping plant standing in for Fitorobot.

Per track j in (right, left):
- actuator: first-order lag of the theoretical track speed rho * omega_j driven
  by the PI loop's effort e_j in [-1, 1]:  tau dv_j/dt = v_max e_j - v_j,
  so the speed saturates at v_max = 2 m/s (Section 1.4);
- terrain slip i_j(t) from :class:`SlipProcess`; real track speed v_j (1 - i_j) (2.4);
- incremental encoder on the sprocket: quantised angle (counts per revolution)
  plus Gaussian angle noise; the plant node differentiates it for the velocity.
The pose follows the extended kinematic model (2.5) integrated exactly for the
piecewise-constant real track speeds of each physics step. Lateral slip is
neglected, as in the book (Section 1.4).

Sensors implement the :class:`Sensor` protocol; the cameras of the vision issue
plug in the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from fitorobot_nav.core.models import RobotParams, body_velocities, unicycle_step
from fitorobot_nav.core.sim.params import ActuatorParams as ActuatorParams  # re-exported: their old home
from fitorobot_nav.core.sim.params import EncoderParams as EncoderParams
from fitorobot_nav.core.sim.params import PlantParams as PlantParams
from fitorobot_nav.core.sim.params import SlipSensorParams as SlipSensorParams
from fitorobot_nav.core.sim.params import TerrainParams, VehicleParams
from fitorobot_nav.core.sim.state import PlantState as PlantState  # re-exported: its old home
from fitorobot_nav.core.sim.terrain import SlipProcess

if TYPE_CHECKING:
    from fitorobot_nav.core.sim.terrain_map import KinematicSoilMix
    from fitorobot_nav.core.sim.terramechanics import TerramechanicsPlant


class Sensor(Protocol):
    """A sensor sampled by the plant node every ``period`` seconds."""

    name: str
    period: float

    def measure(self, state: PlantState, rng: np.random.Generator) -> Any: ...


PLANT_MODELS = ("terramechanics", "kinematic")


class Plant:
    """The kinematic plant (``plant.model: kinematic``): the extended kinematic model (2.5)
    with the exogenous slip process; all randomness comes from the Generator passed in."""

    model_name = "kinematic"

    def __init__(
        self,
        robot: RobotParams,
        terrain: TerrainParams,
        params: PlantParams,
        rng: np.random.Generator,
    ) -> None:
        self.robot = robot
        self.params = params
        self.terrain = terrain
        self.rng = rng
        self.slip_process = SlipProcess(terrain, rng)
        # a terrain map's soils under each track (core.sim.terrain_map.KinematicSoilMix), set by the
        # plant node: each soil's slip process, mixed by its share of each track
        self.soil_mix: KinematicSoilMix | None = None
        self.state = PlantState(
            t=0.0,
            pose=np.asarray(params.initial_pose, dtype=float),
            track_speed=np.zeros(2),
            sprocket_angle=np.zeros(2),
            slip=self.slip_process.value(),
        )

    def step(self, effort: np.ndarray, dt: float | None = None) -> PlantState:
        """Advance by dt with efforts [e_r, e_l] (clipped to [-1, 1])."""
        dt = self.params.dt if dt is None else dt
        s = self.state
        e = np.clip(np.nan_to_num(np.asarray(effort, dtype=float)), -1.0, 1.0)
        a = math.exp(-dt / self.params.actuator.tau_s)
        target = self.robot.v_max * e
        v_new = target + (s.track_speed - target) * a  # exact first-order lag
        v_mean = 0.5 * (s.track_speed + v_new)  # speed held over the step (trapezoid)
        omega_cmd = (v_mean[0] - v_mean[1]) / self.robot.b
        if self.soil_mix is None:
            slip = self.slip_process.step(dt, omega_cmd)
        else:
            slip = self.soil_mix.step(s.t, s.pose, dt, omega_cmd)
        v_sl = v_mean * (1.0 - slip)
        v, omega = body_velocities(float(v_sl[0]), float(v_sl[1]), self.robot.b)
        pose = unicycle_step(s.pose, v, omega, dt)
        self.state = PlantState(
            t=s.t + dt,
            pose=pose,
            track_speed=v_new,
            sprocket_angle=s.sprocket_angle + v_mean / self.robot.rho * dt,
            slip=slip,
            distance=s.distance + abs(v) * dt,
        )
        return self.state


@dataclass
class Encoders:
    """Incremental encoders: quantised, noisy sprocket angles, and the driver's velocity
    (the difference of two readings over their interval)."""

    params: EncoderParams
    _last: np.ndarray | None = None
    _last_t: float = 0.0

    def sample(self, angle: np.ndarray, t: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(angles, angular velocities) at time t; the first sample reports zero velocity."""
        enc = self.read(angle, rng)
        vel = np.zeros(2) if self._last is None else (enc - self._last) / (t - self._last_t)
        self._last, self._last_t = enc, t
        return enc, vel

    def read(self, angle: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        res = 2.0 * math.pi / self.params.counts_per_rev
        noisy = angle + rng.normal(0.0, self.params.angle_noise_rad, 2) if self.params.angle_noise_rad > 0 else angle
        return np.floor(noisy / res) * res


def measured_slip(true_slip: np.ndarray, params: SlipSensorParams, rng: np.random.Generator,
                  lo: float = 0.0) -> np.ndarray:
    """The oracle slip reading: the true slip plus noise, bounded to [lo, 0.99] (the
    kinematic plant's slip is in [0, 1); the dynamic plant's inner track can skid, lo < 0)."""
    noisy = true_slip + rng.normal(0.0, params.noise_std, 2) if params.noise_std > 0 else true_slip
    return np.asarray(np.clip(noisy, lo, 0.99), dtype=float)


def make_plant(model: str, robot: RobotParams, terrain: TerrainParams, params: PlantParams,
               vehicle: VehicleParams | None, rng: np.random.Generator) -> Plant | TerramechanicsPlant:
    """The plant of ``plant.model``: ``terramechanics`` (track-soil dynamics) or ``kinematic``."""
    if model == "kinematic":
        return Plant(robot, terrain, params, rng)
    if model == "terramechanics":
        from fitorobot_nav.core.sim.terramechanics import TerramechanicsPlant

        return TerramechanicsPlant(robot, terrain, params, vehicle or VehicleParams(), rng)
    raise ValueError(f"unknown plant model {model!r} (allowed: {', '.join(PLANT_MODELS)})")
