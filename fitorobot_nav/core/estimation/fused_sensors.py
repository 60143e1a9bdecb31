"""The fused localiser's state, parameters and sensors (issue 28): one state layout, one
measurement-model class per sensor (``h(x) -> (h, H, R)``, after OpenVINS' one updater per
sensor) and the registry :data:`FUSED_SENSORS` that says in which order a window consults them
and which source enables each. A new sensor is one model class here (with the function that builds its measurement from
a closing :class:`Window`) and one line in the registry (and, if its samples arrive on their
own topic, its name in :data:`SAMPLED_SOURCES`).

The models (the filter, :mod:`fitorobot_nav.core.estimation.fused`, documents the state):
    gyro      integral of the gyro over the window   theta - theta_c + beta dt
    compass   (3.13) against the keyframe            atan((1 + kappa) tan(theta - theta_k)) + b_k
    straight  the slip model's turn on a straight    theta - theta_c (no compass; gyro)
    radar     window mean forward speed              (1 + m) [R(-theta_c) (p - p_c)]_x / dt
    vo        the ground point (l, 0)'s displacement (1 + eps) * (what the rigid motion
              from the clone to now gives), forward and lateral (3.8)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.estimation.kalman import Consider, Measurement, StateLayout
from fitorobot_nav.core.estimation.slip_filter import radar_usable

FloatArray = NDArray[np.float64]
Sample = tuple[float, float, float]  # (stamp, value, variance)

FUSED_LAYOUT = StateLayout(("x", "y", "theta", "i_r", "i_l", "v_y", "eps", "beta", "kappa", "m_radar",
                            "x_c", "y_c", "theta_c", "theta_k", "b_k"), angles=("theta", "theta_c", "theta_k"))
X, Y, TH, IR, IL, VY, EPS, BETA, KAP, MP, XC, YC, THC, THK, BK = range(FUSED_LAYOUT.n)
N_STATE = FUSED_LAYOUT.n
STATE_NAMES: tuple[str, ...] = FUSED_LAYOUT.names
POSE, CLONE = (X, Y, TH), (XC, YC, THC)
SAMPLED_SOURCES: tuple[str, ...] = ("gyro", "radar")  # sources whose samples are buffered over a window


@dataclass(frozen=True)
class CameraMeasurement:
    """What one frame pair measured (None: not measured, e.g. lost or rejected by the VO's own checks)."""

    forward_m: float | None = None  # the ground point (l, 0)'s displacement (3.8) over the frame
    lateral_m: float | None = None
    sigma_forward_m: float = 0.001  # their stds (from the match quality)
    sigma_lateral_m: float = 0.001
    compass_dtheta: float | None = None  # (3.13) against the keyframe (keyed) or the previous frame
    compass_keyed: bool = False
    compass_sigma_rad: float = 0.002
    compass_key_renewed: bool = False  # the frame's pan image is the next keyframe
    compass_key_sigma_rad: float = 0.0  # std of the error shared by the matches against the new keyframe


@dataclass(frozen=True)
class Window:
    """What a sensor may read when a window closes: its length, the encoders' mean track speeds
    over it, the buffered samples by source, the camera's frame (None: timed window), and the
    filter's parameters and constants."""

    dt: float
    vr: float
    vl: float
    samples: Mapping[str, Sequence[Sample]]
    camera: CameraMeasurement | None
    params: FusedParams
    min_track_speed_mps: float
    b: float
    chi: float  # the slip model's gauge ratio (1 without a model)
    camera_offset_m: float

    def straight(self) -> bool:
        """The tracks run (nearly) equal: the slip model's turn is a measurement."""
        vr, vl = self.vr, self.vl
        return (0.5 * (abs(vr) + abs(vl)) >= self.min_track_speed_mps
                and abs(vr - vl) <= self.params.straight_turn_ratio * (abs(vr) + abs(vl)))

    def compass_seen(self) -> bool:
        cam = self.camera
        return cam is not None and cam.compass_dtheta is not None and "vc" in self.params.sources


# ---------------------------------------------------------------------- measurement models
@dataclass(frozen=True)
class HeadingChange:
    """The heading's change over the window, theta - theta_c, plus the gyro's bias times
    ``bias_dt`` (the gyro's integral: bias_dt = dt; the straight's model turn: 0)."""

    bias_dt: float
    R: FloatArray
    kind: str = "gyro"
    angular: bool = False
    observes: tuple[int, ...] = (TH, THC, BETA)

    def h(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        H = np.zeros((1, N_STATE))
        H[0, TH], H[0, THC], H[0, BETA] = 1.0, -1.0, self.bias_dt
        return np.array([x[TH] - x[THC] + x[BETA] * self.bias_dt]), H, self.R


def gyro_integral(w: Window) -> Measurement | str | None:
    """The gyro's samples in the window: their mean rate times dt, its variance the mean's."""
    gyro = w.samples.get("gyro", ())
    if not gyro or not w.dt > 0:
        return None
    rates = np.array([g[1] for g in gyro])
    var = np.array([g[2] for g in gyro])
    z = np.array([float(rates.mean()) * w.dt])
    return Measurement(z, HeadingChange(w.dt, np.array([[w.dt * w.dt * float(var.mean()) / len(gyro)]])))


def straight_turn(w: Window) -> Measurement | str | None:
    """No compass: with the tracks running (nearly) equal a skid-steered robot turns as the slip
    model says, (V_r - V_l) / (chi b), to the slip asymmetry's few mrad/s (wheel odometry's own
    assumption; the model's gauge error times a small speed difference is small); without this
    the heading is the gyro's integral and its bias, unobservable, integrates into it."""
    p = w.params
    if w.compass_seen() or not (p.straight_yaw_std_rps > 0 and w.dt > 0 and "gyro" in p.sources and w.straight()):
        return None
    z = np.array([(w.vr - w.vl) / (w.chi * w.b) * w.dt])
    return Measurement(z, HeadingChange(0.0, np.array([[(p.straight_yaw_std_rps * w.dt) ** 2]]), kind="straight",
                                        observes=(TH, THC)))


@dataclass(frozen=True)
class CompassAngle:
    """(3.13) against the keyframe's heading (``ref`` = theta_k) or the window's (theta_c):
    atan((1 + kappa) tan(theta - theta_ref)), kappa the pan camera's focal error; against the
    keyframe plus b_k, the error every match against that keyframe shares (the keyframe image's
    own: consecutive matches against one keyframe are not independent, so they cannot average it
    down; a state reset at each renewal)."""

    ref: int
    R: FloatArray
    kind: str = "compass"
    angular: bool = True
    observes: tuple[int, ...] = (TH, THC, THK, KAP, BK)

    def h(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        ref = self.ref
        d = x[TH] - x[ref]
        g = 1.0 + x[KAP]
        tn = math.tan(d)
        val = math.atan(g * tn)
        k = 1.0 / (1.0 + (g * tn) ** 2)
        H = np.zeros((1, N_STATE))
        H[0, TH] = k * g * (1.0 + tn * tn)
        H[0, ref] = -H[0, TH]
        H[0, KAP] = k * tn
        if ref == THK:
            H[0, BK] = 1.0
            val += x[BK]
        return np.array([val]), H, self.R


def compass_angle(w: Window) -> Measurement | str | None:
    cam = w.camera
    if cam is None or cam.compass_dtheta is None or not w.compass_seen():
        return None
    return Measurement(np.array([cam.compass_dtheta]),
                       CompassAngle(THK if cam.compass_keyed else THC, np.array([[cam.compass_sigma_rad ** 2]])))


@dataclass(frozen=True)
class RadarSpeed:
    """The radar's window mean forward speed: (1 + m) [R(-theta_c) (p - p_c)]_x / dt."""

    dt: float
    R: FloatArray
    kind: str = "radar"
    angular: bool = False
    observes: tuple[int, ...] = (X, Y, XC, YC, THC, MP)

    def h(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        dt = self.dt
        c, s = math.cos(x[THC]), math.sin(x[THC])
        ddx, ddy = x[X] - x[XC], x[Y] - x[YC]
        v = (c * ddx + s * ddy) / dt
        g = 1.0 + x[MP]
        H = np.zeros((1, N_STATE))
        H[0, X], H[0, Y], H[0, XC], H[0, YC] = g * c / dt, g * s / dt, -g * c / dt, -g * s / dt
        H[0, THC] = g * (-s * ddx + c * ddy) / dt
        H[0, MP] = v
        return np.array([g * v]), H, self.R


def radar_speed(w: Window) -> Measurement | str | None:
    radar, p = w.samples.get("radar", ()), w.params
    if not radar or not w.dt > 0:
        return None
    mean = float(np.mean([r[1] for r in radar]))
    if not radar_usable(mean, w.vr, w.vl, p.radar_min_speed_mps):
        return "radar_below_min_speed"
    # the message's variance less the multipath (a state) is white: the mean divides it
    white = float(np.mean([r[2] for r in radar])) - (p.radar_multipath_std * mean) ** 2
    var_mean = max(white, (0.002 * mean) ** 2) / len(radar)
    return Measurement(np.array([mean]), RadarSpeed(w.dt, np.array([[var_mean]])))


@dataclass(frozen=True)
class GroundDisplacement:
    """(3.8) of the ground point p0 = (l, 0): in the new frame it is at q = R(-dth) (p0 - t),
    t the translation in the clone's frame; the camera reports (l - q_x, -q_y) times (1 + eps)."""

    offset_m: float  # the ground point l ahead of the axle [m]
    with_lateral: bool
    R: FloatArray
    kind: str = "vo"
    angular: bool = False
    observes: tuple[int, ...] = (X, Y, TH, XC, YC, THC, EPS)

    def h(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        l_ = self.offset_m
        c, s = math.cos(x[THC]), math.sin(x[THC])
        ddx, ddy = x[X] - x[XC], x[Y] - x[YC]
        tx, ty = c * ddx + s * ddy, -s * ddx + c * ddy
        dth = x[TH] - x[THC]
        cd, sd = math.cos(dth), math.sin(dth)
        ax, ay = l_ - tx, -ty
        qx, qy = cd * ax + sd * ay, -sd * ax + cd * ay
        g = 1.0 + x[EPS]
        f = np.array([g * (l_ - qx), -g * qy])
        # Jacobians: q wrt (tx, ty, dth); t wrt (x, y, xc, yc, thc)
        dq_dt = np.array([[-cd, -sd], [sd, -cd]])
        dq_ddth = np.array([-sd * ax + cd * ay, -cd * ax - sd * ay])
        dt_dp = np.array([[c, s], [-s, c]])  # d t / d (x, y); d t / d (xc, yc) = -this
        dt_dthc = np.array([-s * ddx + c * ddy, -c * ddx - s * ddy])
        dfdq = np.array([[-g, 0.0], [0.0, -g]])
        H = np.zeros((2, N_STATE))
        H[:, [X, Y]] = dfdq @ dq_dt @ dt_dp
        H[:, [XC, YC]] = -H[:, [X, Y]]
        H[:, TH] = dfdq @ dq_ddth
        H[:, THC] = dfdq @ (dq_dt @ dt_dthc - dq_ddth)
        H[:, EPS] = f / g
        if self.with_lateral:
            return f, H, self.R
        return f[:1], H[:1], self.R


def ground_displacement(w: Window) -> Measurement | str | None:
    cam = w.camera
    if cam is None or cam.forward_m is None or "vo" not in w.params.sources:
        return None
    lat = cam.lateral_m is not None
    z = np.array([cam.forward_m, cam.lateral_m]) if lat else np.array([cam.forward_m])
    sig = np.array([cam.sigma_forward_m, cam.sigma_lateral_m])[:z.size]
    return Measurement(z, GroundDisplacement(w.camera_offset_m, lat, np.diag(sig * sig)))


@dataclass(frozen=True)
class SensorSpec:
    """A sensor of the fused filter: its source (the name in ``localiser.fused.sources`` that
    enables it; sensors sharing a source are its measurements) and what builds its measurement
    from a closing window (None: nothing this window; a string: nothing, for this counted reason)."""

    kind: str
    source: str
    measure: Callable[[Window], Measurement | str | None]


# In the window's order: the yaw first (gyro, compass or the straight), then the forward speeds
# (radar, VO): the turn fixes the slips' difference before the speeds their mean.
FUSED_SENSORS: tuple[SensorSpec, ...] = (
    SensorSpec("gyro", "gyro", gyro_integral),
    SensorSpec("compass", "vc", compass_angle),
    SensorSpec("straight", "gyro", straight_turn),
    SensorSpec("radar", "radar", radar_speed),
    SensorSpec("vo", "vo", ground_displacement),
)
FUSED_SOURCES: tuple[str, ...] = ("vo", "vc", "gyro", "radar")

# Schmidt consider states of a window: what its evidence (the kinds used, plus ``standing``,
# ``yaw_model`` and ``moving``) cannot observe. The camera's scale needs a second forward speed;
# the gyro's bias a second yaw (the compass, the straight's model turn, standing still, or the slip
# model's relaxed turn); the compass scale both yaw sensors in a turn; the slips, motion ((2.1) is
# ill-conditioned near standstill).
FUSED_CONSIDER: tuple[Consider, ...] = (
    Consider((EPS,), all_of=frozenset({"radar", "vo"})),
    Consider((BETA,), all_of=frozenset({"gyro"}), any_of=frozenset({"compass", "straight", "standing", "yaw_model"})),
    Consider((KAP,), all_of=frozenset({"gyro", "compass"})),
    Consider((IR, IL), all_of=frozenset({"moving"})),
)


@dataclass(frozen=True)
class FusedParams:
    """The fused localiser (``localiser.method: fused``): its sources and its noise models.
    The slips', the camera scale's and the gyro bias's priors and walks are the slip filter's
    (``localiser.slip_filter``): the two share one model of the tracks."""

    sources: tuple[str, ...] = field(default=FUSED_SOURCES, metadata={"doc": "the measurements fused besides the encoders (the prediction): any of vo (the ground camera), vc (the pan camera's visual compass), gyro (/imu), radar (/radar/velocity); [] gives dead reckoning with the slip model"})
    initial_position_std_m: float = field(default=0.0001, metadata={"range": (0.0, 100.0), "doc": "std of the start position: a run starts the estimate at the true start pose, which is the origin of world = odom (docs/topics.md), so the default is only a floor that keeps the covariance invertible; set it when the start pose is uncertain (the former 2 mm, with 1 mrad of heading, was 15 % of the square's position variance and 75 % of its heading variance, none of it in the error: docs/localisation.md)"})
    initial_heading_std_rad: float = field(default=1e-5, metadata={"range": (0.0, 10.0), "doc": "std of the start heading (see initial_position_std_m)"})
    position_walk: float = field(default=0.0005, metadata={"range": (0.0, 1.0), "doc": "position process noise per metre driven [m/sqrt(m)]: what (2.5) with the state's slips leaves out beside the lateral skid (sinkage, track compaction)"})
    heading_walk: float = field(default=0.0003, metadata={"range": (0.0, 1.0), "doc": "heading process noise per metre of track travel [rad/sqrt(m)]"})
    lateral_velocity_std_mps: float = field(default=0.02, metadata={"range": (0.0, 10.0), "doc": "stationary std of the lateral skid velocity v_y [m/s]"})
    lateral_velocity_tau_s: float = field(default=0.5, metadata={"range": (0.001, 1000.0), "doc": "correlation time of v_y [s]"})
    compass_scale_std: float = field(default=0.01, metadata={"range": (0.0, 0.5), "doc": "prior std of the compass's scale error kappa (pan focal calibration)"})
    compass_scale_walk: float = field(default=1e-5, metadata={"range": (0.0, 0.1), "doc": "random walk of kappa [1/sqrt(s)]"})
    vo_sigma_px: float = field(default=0.075, metadata={"range": (1e-3, 100.0), "doc": "std of a ground match along each axis [px] at the reference peak curvature; scaled by sqrt(vo_sigma_curvature_ref / curvature) and by the second-peak ratio (docs/localisation.md: 0.07-0.09 px lateral error measured against the oracle on the square and the circle)"})
    vo_sigma_curvature_ref: float = field(default=0.016, metadata={"range": (0.0, 10.0), "doc": "the peak curvature (2 r0 - r-1 - r+1, min over the axes) at which a match has std vo_sigma_px; a flatter peak locates worse (std ~ 1 / sqrt(curvature)); 0: no curvature term"})
    vo_scale_noise: float = field(default=0.0065, metadata={"range": (0.0, 1.0), "doc": "relative per-frame error of the forward displacement beside the match's: the ground camera's height above the ground it sees changes with the bumps (0.24 px of a 37 px step on the square, 0.31 of 45 on the circle, measured against the oracle)"})
    vo_sigma_second_ratio: float = field(default=4.0, metadata={"range": (0.0, 100.0), "doc": "the std also grows by this times the second-peak ratio above 0.6 (a second peak close to the first: repetitive texture)"})
    vo_sigma_max_px: float = field(default=5.0, metadata={"range": (1e-3, 100.0), "doc": "cap of the match std [px]"})
    vo_adaptive_frames: int = field(default=25, metadata={"range": (0, 100000), "doc": "innovation-driven adaptive R of the VO (covariance matching): each component's variance is scaled by the factor >= 1 its innovations' mean square over about this many frames (an exponential window), less the prediction's part, shows against the match-quality model (shadow edges crossing the template bias the match; docs/localisation.md \"Shadows\"); 0: off"})
    vo_adaptive_max: float = field(default=100.0, metadata={"range": (1.0, 1e6), "doc": "cap of the VO's adaptive variance factor"})
    compass_key_sigma_px: float = field(default=0.15, metadata={"range": (0.0, 100.0), "doc": "std of the error every compass match against one keyframe shares [px] (the state b_k, reset at each renewal: consecutive matches against one keyframe are not independent, and treating them so made the heading over-confident, docs/localisation.md \"Consistency\"); 0: matches taken as independent"})
    compass_sigma_px: float = field(default=0.2, metadata={"range": (1e-3, 100.0), "doc": "std of a compass match against its keyframe [px] (0.47-0.65 mrad at f = 300 px measured against the oracle on the square and the circle)"})
    radar_min_speed_mps: float = field(default=0.4, metadata={"range": (0.0, 10.0), "doc": "the radar is used only when its window mean and the encoders' speed exceed this (the book: unusable below 0.4 m/s)"})
    radar_multipath_std: float = field(default=0.03, metadata={"range": (0.0, 1.0), "doc": "relative std of the radar's multipath error (a state: consecutive windows share it); the rest of the message's variance is taken as white"})
    radar_multipath_tau_s: float = field(default=0.5, metadata={"range": (0.001, 100.0), "doc": "correlation time of the radar's multipath error [s]"})
    gate_probability: float = field(default=0.9999, metadata={"range": (0.5, 1.0 - 1e-12), "doc": "Mahalanobis gate: a measurement is rejected when its squared distance exceeds the chi-square quantile of this probability for its dof (0.9999: 3.9 sigma in 1 dof)"})
    gate_recover: int = field(default=3, metadata={"range": (1, 1000), "doc": "after this many consecutive rejections of one measurement the filter takes it as a change: the slips' covariance is reset to the initial one and the measurement used"})
    straight_turn_ratio: float = field(default=0.02, metadata={"range": (0.0, 1.0), "doc": "a window is straight when the tracks' speed ratio |V_r - V_l| / (|V_r| + |V_l|) is at most this"})
    straight_yaw_std_rps: float = field(default=0.005, metadata={"range": (0.0, 1.0), "doc": "with a gyro and without a compass, a straight window is a measurement of the slip model's turn (V_r - V_l) / (chi b) with this std [rad/s] (the slip asymmetry's yaw on a straight); it makes the gyro's bias observable; 0: off"})
    window_s: float = field(default=0.2, metadata={"range": (0.01, 10.0), "doc": "without a camera: the measurement window (gyro integral, radar mean) [s]"})

    def __post_init__(self) -> None:
        bad = [s for s in self.sources if s not in FUSED_SOURCES]
        if bad or len(set(self.sources)) != len(self.sources):
            raise ValueError(f"sources must be distinct names from {FUSED_SOURCES}, got {list(self.sources)}")
        if "vc" in self.sources and "vo" not in self.sources:
            raise ValueError("sources: vc (the compass) comes with the camera frames: it needs vo")
