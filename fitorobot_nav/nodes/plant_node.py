"""Simulated plant node: integrates the slipping robot and publishes its sensors.

Subscribes /track_effort (sensor_msgs/JointState, effort = [right, left] in [-1, 1]).
The plant is ``model``: terramechanics (the default) or kinematic.
Publishes /joint_states (encoder sprocket angles and their differentiated
velocities), /ground_truth/odom (twist: true v_x, v_y in the body frame and omega),
/ground_truth/slip (true slip, for evaluation), /radar/velocity
(geometry_msgs/TwistWithCovarianceStamped: the Doppler radar's forward speed), /imu
(sensor_msgs/Imu: a MEMS gyro's rates, ``gyro.rate_hz``, see core/sim/imu.py) and, only
when ``publish_oracle_slip`` is set, /slip_sensor (the true slip plus noise); with a camera rig, /groundcam/image_raw and
/pancam/image_raw (sensor_msgs/Image, mono8) every frame period.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fitorobot_msgs_py import Image, Imu, JointState, Odometry, SlipEstimate, TwistWithCovarianceStamped, Vector3
from fitorobot_nav.core.frames import BASE_LINK, BASE_LINK_TRUE, RigidTransform, sensor_mounts
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.sim.camera_rig import CameraRig, CameraRigParams, make_scene
from fitorobot_nav.core.sim.imu import Gyro, GyroParams
from fitorobot_nav.core.sim.plant import (
    PLANT_MODELS,
    Encoders,
    PlantParams,
    make_plant,
    measured_slip,
)
from fitorobot_nav.core.sim.radar import DopplerRadar, RadarParams
from fitorobot_nav.core.sim.terrain import TerrainParams
from fitorobot_nav.core.sim.terramechanics import VehicleParams
from fitorobot_nav.core.vision.geometry import GroundCameraGeometry, PanCameraGeometry
from fitorobot_nav.nodes.common import (
    NodeParameters,
    RejectCounter,
    StatusReporter,
    header,
    joint_state_msg,
    node_inputs,
    odometry_msg,
    subscribe_finite,
)
from fitorobot_nav.nodes.tf import OdometryWithTf
from fitorobot_nav.params import ConfigError
from fitorobot_nav.runtime.api import QOS_SENSOR_DATA, NodeHandle


@dataclass(frozen=True)
class PlantNodeParams:
    model: str = field(default="terramechanics", metadata={"choices": PLANT_MODELS, "doc": "plant model: terramechanics (track-soil dynamics, lateral skid) or kinematic (the book's EKM (2.5) with the exogenous slip process)"})
    plant: PlantParams = field(default_factory=PlantParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    sensor_rate_hz: float = field(default=50.0, metadata={"range": (1.0, 1000.0), "doc": "rate of /joint_states, /radar/velocity, /ground_truth/* and /slip_sensor [Hz]"})
    cameras: CameraRigParams = field(default_factory=CameraRigParams)
    radar: RadarParams = field(default_factory=RadarParams)
    gyro: GyroParams = field(default_factory=GyroParams)
    publish_oracle_slip: bool = field(default=False, metadata={"doc": "publish /slip_sensor, the true slip plus noise (an oracle no robot has); a run sets it for --slip-source oracle"})
    belly_clearance_m: float = field(default=0.10, metadata={"range": (0.01, 1.0), "doc": "ground clearance of the belly [m] (assumed: the book gives none): on a terrain map soil where a track would sink deeper, the belly carries the rest of the load and drags (docs/plant.md)"})
    terrain_map: str = field(default="", metadata={"doc": "terrain map: config/terrain_maps/NAME.yaml or a file (docs/plant.md): a default soil and regions of other soils under each track (the dynamic plant: their shear and resistance; the kinematic plant: their slip processes); empty: the run's --terrain everywhere"})


@dataclass(frozen=True)
class PlantInputs:
    """The plant's run-level inputs (beside its own section), filled in by the run plan."""

    robot: RobotParams = field(default_factory=RobotParams)
    terrain: TerrainParams = field(default_factory=TerrainParams)  # the resolved soil and texture
    seed: int = 0  # the run seed: the plant spawns its Generators from it
    cameras_on: bool = False  # render the cameras (the plan resolves cameras.enabled: auto)
    # the camera mounts as calibrated (the rig derives the true ones with its calibration error)
    ground_camera: GroundCameraGeometry = field(default_factory=GroundCameraGeometry)
    pan_camera: PanCameraGeometry = field(default_factory=PanCameraGeometry)
    texture_cache_dir: str = ""
    effort_timeout_s: float | None = None  # the motor drivers' watchdog (the track loops' command timeout)
    terrains_dir: str = ""  # where a terrain map's soils are (config/terrains/)


class PlantNode:
    def __init__(
        self,
        node: NodeHandle,
        params: PlantNodeParams,
        robot: RobotParams,
        terrain: TerrainParams,
        rng: np.random.Generator,
        cameras: CameraRig | None = None,
        camera_rng: np.random.Generator | None = None,
        radar_rng: np.random.Generator | None = None,
        sensor_frames: Mapping[str, RigidTransform] | None = None,
        effort_timeout_s: float | None = None,
        gyro_rng: np.random.Generator | None = None,
    ) -> None:
        self.node, self.params, self.robot = node, params, robot
        # the motor drivers' watchdog: a /track_effort older than this brakes the tracks
        # (effort 0 = zero no-load speed), so a stopped track-loops node cannot leave the robot driving
        self.effort_timeout_s = effort_timeout_s
        self._effort_t: float | None = None
        self.effort_timeouts = 0
        self.plant = make_plant(params.model, robot, terrain, params.plant, params.vehicle, rng)
        self.encoders = Encoders(params.plant.encoder)
        self.rng = rng
        self.effort = np.zeros(2)
        self.rejected = RejectCounter()
        self.status = StatusReporter(node, self.rejected)
        self._every = max(1, round(1.0 / (params.sensor_rate_hz * params.plant.dt)))
        self._k = 0
        self.pub_js = node.create_publisher(JointState, "/joint_states", QOS_SENSOR_DATA)
        self.pub_gt = node.create_publisher(Odometry, "/ground_truth/odom")
        # the truth on the tf tree (world -> base_link_true) and the sensors' mounts (/tf_static)
        self.pub_gt = OdometryWithTf(node, self.pub_gt, {(BASE_LINK, f): tr for f, tr in (sensor_frames or {}).items()},
                                     child=BASE_LINK_TRUE)
        self.pub_gt_slip = node.create_publisher(SlipEstimate, "/ground_truth/slip")
        self.pub_slip_sensor = (node.create_publisher(SlipEstimate, "/slip_sensor", QOS_SENSOR_DATA)
                                if params.publish_oracle_slip else None)
        self.radar = DopplerRadar(params.radar)
        self._radar_rng = radar_rng if radar_rng is not None else np.random.Generator(np.random.PCG64(12345))
        self.pub_radar = node.create_publisher(TwistWithCovarianceStamped, "/radar/velocity", QOS_SENSOR_DATA)
        self.gyro: Gyro | None = None
        if params.gyro.enabled:
            self._gyro_rng = gyro_rng if gyro_rng is not None else np.random.Generator(np.random.PCG64(54321))
            self.gyro = Gyro(params.gyro, self._gyro_rng)
            self._gyro_per_tick = max(1, round(params.gyro.rate_hz * params.plant.dt))
            self._omega_prev = 0.0
            self.pub_imu = node.create_publisher(Imu, "/imu", QOS_SENSOR_DATA)
        subscribe_finite(node, JointState, "/track_effort", self._on_effort, self.rejected)
        node.create_timer(params.plant.dt, self._tick)
        self.cameras = cameras
        if cameras is not None:
            # a separate Generator keeps the plant's noise sequence the same with or without cameras
            self._cam_rng = camera_rng if camera_rng is not None else rng
            self.pub_ground = node.create_publisher(Image, "/groundcam/image_raw", QOS_SENSOR_DATA)
            self.pub_pan = node.create_publisher(Image, "/pancam/image_raw", QOS_SENSOR_DATA)
            self._cam_every = max(1, round(cameras.period / params.plant.dt))

    def _on_effort(self, msg: JointState) -> None:
        if len(msg.effort) == 2:
            self.effort = np.array(msg.effort, dtype=float)
            self._effort_t = self.node.now()
        else:
            self.rejected.add()

    def _watchdog(self) -> None:
        if self.effort_timeout_s is None or self._effort_t is None:
            return
        age = self.node.now() - self._effort_t
        if age > self.effort_timeout_s:
            self.effort = np.zeros(2)
            self._effort_t = None  # braking until the next /track_effort
            self.effort_timeouts += 1
            self.status.set("effort_timeouts", self.effort_timeouts)
            self.node.log("warn", f"no /track_effort for {age:.2f} s (timeout {self.effort_timeout_s:g} s): "
                                  "motor drivers braking")

    def _report_energy(self) -> None:
        """The track energy so far on /node_status (the dynamic plant knows the thrust), every
        0.5 s of simulated time (issue 24's energy figure; the kinematic plant has none)."""
        energy = getattr(self.plant, "track_energy_j", None)
        if energy is not None and self._k % max(1, round(0.5 / self.params.plant.dt)) == 0:
            self.status.set("track_energy_j", float(energy))

    def _tick(self) -> None:
        self._watchdog()
        s = self.plant.step(self.effort)
        self._k += 1
        if self.gyro is not None:
            self._publish_imu(s.real_velocities(self.robot.b)[1])
        if self.cameras is not None:
            self.cameras.advance(s, self.params.plant.dt)  # the chassis the cameras ride on
        if self.cameras is not None and self._k % self._cam_every == 0:
            ground, pan = self.cameras.measure(s, self._cam_rng)
            t = self.node.now()
            self.pub_ground.publish(_image_msg(t, "groundcam", ground))
            self.pub_pan.publish(_image_msg(t, "pancam", pan))
        self._report_energy()
        if self._k % self._every:
            return
        t = self.node.now()
        enc, vel = self.encoders.sample(s.sprocket_angle, t, self.rng)
        self.pub_js.publish(joint_state_msg(t, enc, vel))
        v, w = s.real_velocities(self.robot.b)
        gt = odometry_msg(t, s.pose, v, w, frame_id="world")
        gt.twist.twist.linear.y = s.lateral_velocity  # body-frame skid velocity (0 on the kinematic plant)
        self.pub_gt.publish(gt)
        self.pub_gt_slip.publish(_slip_msg(t, s.slip, valid=True))
        radar = TwistWithCovarianceStamped(header=header(t, "radar"))
        radar.twist.twist.linear.x = self.radar.measure(v, self._every * self.params.plant.dt, self._radar_rng)
        radar.twist.covariance = [0.0] * 36
        radar.twist.covariance[0] = (self.params.radar.noise_std ** 2 + self.params.radar.multipath_std ** 2) * v * v
        for k in (7, 14, 21, 28, 35):
            radar.twist.covariance[k] = -1.0  # not measured (REP 145 style)
        self.pub_radar.publish(radar)
        if self.pub_slip_sensor is not None:
            self.pub_slip_sensor.publish(_slip_msg(t, measured_slip(s.slip, self.params.plant.slip_sensor, self.rng,
                                                                       0.0 if self.params.model == "kinematic" else -0.99), True))


    def _publish_imu(self, omega: float) -> None:
        """The gyro's samples over the last physics step (Gyro.measure_step), each stamped at
        the end of its interval."""
        assert self.gyro is not None
        n, dt = self._gyro_per_tick, self.params.plant.dt
        rates = self.gyro.measure_step_rates(self._omega_prev, omega, n, self._gyro_rng)
        self._omega_prev = omega
        var = self.gyro.sample_std ** 2
        t_end = self.node.now()
        # every field given to the constructor (the same message as filling in the defaults:
        # 100 of them per simulated second)
        for k, (x, y, z) in enumerate(rates):
            self.pub_imu.publish(Imu(
                header=header(t_end - (n - 1 - k) * dt / n, "imu"),
                orientation_covariance=[-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # no orientation
                angular_velocity=Vector3(x, y, z),
                angular_velocity_covariance=[var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var],
                linear_acceleration_covariance=[-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))  # no accelerometer


def _slip_msg(t: float, slip: np.ndarray, valid: bool) -> SlipEstimate:
    return SlipEstimate(
        header=header(t, "base_link"),
        slip_right=float(slip[0]),
        slip_left=float(slip[1]),
        slip_mean=float(0.5 * (slip[0] + slip[1])),
        v_vision=0.0,
        valid=valid,
    )


def _image_msg(t: float, frame: str, img: np.ndarray) -> Image:
    h, w = img.shape
    return Image(header=header(t, frame), height=h, width=w, encoding="mono8", is_bigendian=0, step=w,
                 data=np.ascontiguousarray(img).reshape(-1))


def plant_generators(seed: int) -> tuple[np.random.Generator, ...]:
    """The plant's Generators (dynamics and sensors; cameras; radar; gyro) from the run seed."""
    seeds = np.random.SeedSequence(seed).spawn(4)
    return tuple(np.random.Generator(np.random.PCG64(s)) for s in seeds)


def make_node(node: NodeHandle, parameters: NodeParameters = None) -> PlantNode:
    """Factory: the node's own section and its :class:`PlantInputs`. The camera scene is
    built here from the terrain's texture and the rig's seeds."""
    params, x = node_inputs(node, PlantNodeParams, PlantInputs, parameters)
    rng, cam_rng, radar_rng, gyro_rng = plant_generators(x.seed)
    cameras = None
    if x.cameras_on:
        try:
            scene = make_scene(x.terrain.texture, params.cameras, x.texture_cache_dir or None)
        except ValueError as exc:
            raise ConfigError(f"parameter 'plant.cameras.ground_texture_image': {exc}") from None
        try:
            cameras = CameraRig(params.cameras, x.ground_camera, x.pan_camera, scene, x.robot.b)
        except ValueError as exc:
            raise ConfigError(f"parameters 'plant.cameras' / 'localiser.vo.ground_camera' / 'localiser.vo.pan_camera': {exc}") from None
    g = x.ground_camera
    pn = PlantNode(node, params, x.robot, x.terrain, rng, cameras, cam_rng, radar_rng,
                   sensor_mounts(g.offset_m, g.height_m), x.effort_timeout_s, gyro_rng)
    if params.terrain_map:
        attach_terrain_map(pn.plant, params, x.robot, x.terrain, x.terrains_dir)
    return pn


def attach_terrain_map(plant: Any, params: PlantNodeParams, robot: RobotParams, terrain: TerrainParams,
                       terrains_dir: str | None) -> None:
    """Give the plant each track's soil from ``params.terrain_map``: the dynamic plant each soil's
    shear and resistance, the kinematic one each soil's slip process (docs/plant.md)."""
    from fitorobot_nav.core.sim.terrain_map import KinematicSoilMix, TrackSoilMix, load_terrain_map, load_terrain_params

    try:
        tm, soils = load_terrain_map(params.terrain_map, str(terrains_dir or ""))
        if params.model == "kinematic":
            slips = load_terrain_params(tm.soil_names, str(terrains_dir or ""))
    except ValueError as exc:
        raise ConfigError(f"parameter 'plant.terrain_map': {exc}") from None
    v = params.vehicle
    if params.model == "kinematic":
        plant.soil_mix = KinematicSoilMix.make(tm, slips, robot.b, v.contact_length_m, plant.rng)
        return
    load = 0.5 * v.mass_kg * 9.81 * math.cos(math.radians(terrain.soil.slope_deg))
    plant.track_soils = TrackSoilMix(tm, soils, terrain.soil, robot.b, v.contact_length_m, v.track_width_m, load,
                                     params.belly_clearance_m)
