"""The simulated plant's parameter types, in one room below the plant, the terrain and the
track-soil model (each of which imports them from here): the plant (actuator, encoders,
slip sensor, physics step), the vehicle, the soil and the terrain's slip process. Their
old modules re-export them."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SoilParams:
    """Soil of a terrain (Bekker and Janosi-Hanamoto parameters); see config/terrains/."""

    cohesion_kpa: float = field(default=1.04, metadata={"range": (0.0, 100.0), "doc": "Mohr-Coulomb cohesion c [kPa]"})
    friction_angle_deg: float = field(default=28.0, metadata={"range": (0.0, 60.0), "doc": "internal friction angle phi [deg] (a rigid surface: atan of the friction coefficient)"})
    shear_modulus_m: float = field(default=0.025, metadata={"range": (1e-4, 0.5), "doc": "Janosi-Hanamoto shear deformation modulus K [m]"})
    n: float = field(default=1.1, metadata={"range": (0.1, 3.0), "doc": "Bekker sinkage exponent n"})
    k_c_kn: float = field(default=0.99, metadata={"range": (0.0, 1e5), "doc": "Bekker cohesive modulus k_c [kN/m^(n+1)]"})
    k_phi_kn: float = field(default=1528.43, metadata={"range": (0.0, 1e7), "doc": "Bekker frictional modulus k_phi [kN/m^(n+2)]; 0 k_c and k_phi: a rigid surface, no compaction"})
    rolling_resistance: float = field(default=0.0, metadata={"range": (0.0, 0.5), "doc": "rolling resistance coefficient of the surface (rigid ground) [-]"})
    variation_std: float = field(default=0.1, metadata={"range": (0.0, 0.5), "doc": "relative std of the spatial variation of strength (c, tan phi) and K along the ground"})
    variation_length_m: float = field(default=4.0, metadata={"range": (0.1, 1000.0), "doc": "typical wavelength of the spatial variation [m]"})
    slope_deg: float = field(default=0.0, metadata={"range": (-30.0, 30.0), "doc": "ground slope [deg] (a plane rising along slope_heading_deg)"})
    slope_heading_deg: float = field(default=0.0, metadata={"range": (-360.0, 360.0), "doc": "world direction in which the ground rises [deg]"})


@dataclass(frozen=True)
class VehicleParams:
    """Fitorobot's mass, inertia and tracks (docs/plant.md says where each comes from)."""

    mass_kg: float = field(default=500.0, metadata={"range": (1.0, 1e5), "doc": "vehicle mass [kg] (Section 1.2)"})
    yaw_inertia_kgm2: float = field(default=114.0, metadata={"range": (0.01, 1e6), "doc": "yaw inertia [kg m^2]: a uniform 1.5 m x 0.7 m box, m (l^2 + w^2) / 12"})
    contact_length_m: float = field(default=0.8, metadata={"range": (0.05, 10.0), "doc": "track contact length L [m] (chosen: L / b = 1.6 on the 1.5 m long chassis)"})
    track_width_m: float = field(default=0.2, metadata={"range": (0.01, 2.0), "doc": "track width w [m]: 0.7 m overall width minus b = 0.5 m"})
    elements: int = field(default=20, metadata={"range": (2, 400), "doc": "elements per contact patch"})
    internal_resistance: float = field(default=0.03, metadata={"range": (0.0, 0.5), "doc": "internal resistance coefficient of the running gear f_in [-] (Wong: Bekker's 222 N/t plus speed term)"})
    stall_force_n: float = field(default=10000.0, metadata={"range": (1.0, 1e7), "doc": "motor force per track at full effort and zero speed; speed droop v_max T / F_stall under thrust T"})
    v_cap_mps: float = field(default=0.05, metadata={"range": (1e-4, 1.0), "doc": "contact-time cap: shear displacement uses sqrt(V^2 + v_cap^2) for the track speed V"})
    slip_eps_mps: float = field(default=1e-4, metadata={"range": (1e-7, 0.1), "doc": "slip speed over which the shear stress direction turns smoothly (regularised sign)"})
    resistance_eps_mps: float = field(default=0.02, metadata={"range": (1e-5, 1.0), "doc": "speed over which the motion resistances reach their full value (smooth sign)"})
    belly_eps_mps: float = field(default=0.001, metadata={"range": (1e-5, 1.0), "doc": "speed over which a high-centred belly's drag (terrain maps, plant.belly_clearance_m) reaches its full value: Coulomb friction, nearly static (over resistance_eps_mps the stalled robot crept at 0.017 m/s)"})
    newton_tol: float = field(default=1e-9, metadata={"range": (1e-14, 1e-2), "doc": "Newton convergence: largest velocity update [m/s, rad/s]"})
    newton_max_iter: int = field(default=40, metadata={"range": (1, 1000), "doc": "damped Newton iterations per step at most"})
    linear_step_mps: float = field(default=0.005, metadata={"range": (0.0, 10.0), "doc": "a first Newton update smaller than this [m/s, rad/s] is accepted as it is (the linearly implicit step); 0: always iterate to newton_tol"})


@dataclass(frozen=True)
class TerrainParams:
    name: str = field(default="gravel", metadata={"doc": "terrain name"})
    median_slip: float = field(default=0.045, metadata={"range": (0.0, 0.6), "doc": "median slip m of both tracks"})
    sigma_common: float = field(default=0.01, metadata={"range": (0.0, 0.2), "doc": "std of the common OU component"})
    sigma_track: float = field(default=0.008, metadata={"range": (0.0, 0.2), "doc": "std of each track's own OU component"})
    tau_s: float = field(default=3.0, metadata={"range": (0.01, 1000.0), "doc": "OU correlation time [s]"})
    slip_min: float = field(default=0.0, metadata={"range": (0.0, 0.9), "doc": "lower bound of slip"})
    slip_max: float = field(default=0.3, metadata={"range": (0.0, 0.95), "doc": "upper bound of slip"})
    turn_gain: float = field(default=0.0, metadata={"range": (0.0, 1.0), "doc": "extra outer-track slip per rad/s of turn rate"})
    texture: str = field(default="gravel", metadata={"choices": ("sand", "gravel", "grass", "pavement"), "doc": "ground texture the ground camera sees"})
    soil: SoilParams = field(default_factory=SoilParams, metadata={"doc": "soil of the dynamic plant (plant.model: terramechanics)"})

    def __post_init__(self) -> None:
        if not self.slip_min <= self.median_slip <= self.slip_max:
            raise ValueError(
                f"terrain {self.name}: median_slip {self.median_slip} outside [slip_min, slip_max] = "
                f"[{self.slip_min}, {self.slip_max}]"
            )


@dataclass(frozen=True)
class ActuatorParams:
    tau_s: float = field(default=0.25, metadata={"range": (0.001, 10.0), "doc": "track speed lag time constant [s]"})


@dataclass(frozen=True)
class EncoderParams:
    counts_per_rev: int = field(default=4096, metadata={"range": (16, 1 << 20), "doc": "encoder counts per sprocket revolution"})
    angle_noise_rad: float = field(default=0.0005, metadata={"range": (0.0, 0.1), "doc": "std of the angle reading noise [rad]"})


@dataclass(frozen=True)
class SlipSensorParams:
    """Noisy slip measurement (stand-in for the book's radar / vision slip sensing
    when the localiser runs on ground truth or wheel odometry)."""

    noise_std: float = field(default=0.01, metadata={"range": (0.0, 0.5), "doc": "std of the per-sample slip measurement noise"})


@dataclass(frozen=True)
class PlantParams:
    dt: float = field(default=0.01, metadata={"range": (1e-4, 0.1), "doc": "physics step [s]"})
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    encoder: EncoderParams = field(default_factory=EncoderParams)
    slip_sensor: SlipSensorParams = field(default_factory=SlipSensorParams)
    initial_pose: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata={"doc": "initial [x, y, theta] (m, m, rad); a run sets it from the scenario start and --initial-error"})
