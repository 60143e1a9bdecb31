"""Signed per-track slip estimated online: a small Kalman filter (beyond the book).

Why per-track and signed: a skid-steered robot turns less than its tracks say. In a turn the
outer track slips forward and the inner one skids backward (negative slip); the book's (2.5)
describes that turn exactly when both slips are signed and estimated per track (its future
work asks for "the actual velocity of each track"). We estimate the slips themselves rather
than the tracks' ICRs (Martinez et al. 2005, Pentzer et al. 2014): both carry the same
information for a given pair of track speeds, the slips are what every consumer of /slip
(EKM, FL, LMI, MPC) takes, and with slips the measurements are *linear* in the state, so the
filter is a plain Kalman filter (exact, no linearisation) except for the camera's scale.

State x = [i_r, i_l, eps, beta]: the two slips (2.1), the ground camera's scale error eps
(VO reads (1 + eps) times the true forward speed: height and focal error together) and the
gyro's yaw-rate bias beta. Each is a random walk. With the interval-mean encoder track
speeds V_j = rho omega_j, the body's true forward speed and yaw rate are (2.4)-(2.6):
    v(x) = (V_r (1 - i_r) + V_l (1 - i_l)) / 2,   w(x) = (V_r (1 - i_r) - V_l (1 - i_l)) / b,
and the measurements (any subset per update, each gated by its Mahalanobis distance):
    vo_speed    (1 + eps) v(x)     VO forward displacement over a frame / dt
    radar_speed v(x)               Doppler radar, window mean (valid above 0.4 m/s)
    yaw_rate    w(x)               visual compass (or the ground camera's (3.10)) over a frame
    gyro_rate   w(x) + beta        the gyro, window mean
    zero_rate   beta               gyro while both tracks stand still (w = 0 exactly)
Observability: vo_speed + yaw_rate (or radar_speed + gyro_rate) give both slips each update
(two equations, two unknowns); a forward speed alone gives only their V-weighted mean, a
yaw rate alone only their difference. eps needs the camera *and* the radar (two forward
speeds); without a radar it stays at its prior and its uncertainty is carried into the
slips' variance. beta is seen when the robot stands still, and against the camera's yaw.
With no valid measurement the estimate holds its value and its variance grows (``held``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.estimation.kalman import (
    Consider,
    Gate,
    GatedKalman,
    Measurement,
    StateLayout,
    considered,
    walk_covariance,
)
from fitorobot_nav.params import check_choices

FloatArray = NDArray[np.float64]

MEASUREMENT_KINDS: tuple[str, ...] = ("vo_speed", "radar_speed", "yaw_rate", "gyro_rate", "zero_rate")
SLIP_LAYOUT = StateLayout(("i_r", "i_l", "eps", "beta"))
I_R, I_L, EPS, BETA = SLIP_LAYOUT.indices("i_r", "i_l", "eps", "beta")
_ORDER = {"zero_rate": 0, "yaw_rate": 1, "gyro_rate": 2, "radar_speed": 3, "vo_speed": 4}
# eps / beta are updated only in an update whose measurements make them observable (a radar
# speed beside the VO speed; a camera yaw rate beside the gyro, or standing still); otherwise they
# are Schmidt "consider" states: no measurement moves them (their gain is zeroed, also through
# their correlations with the slips) while their uncertainty is carried. Without that, each slip
# change is split between the slip and the unobservable state by their variances, and the split
# ratchets (a turn's rise goes to the slip, the slow fall after it partly to eps): measured, eps
# drifted 1.5 % -> 12.5 % over the sand U-shape without radar.
_CONSIDER = (Consider((EPS,), any_of=frozenset({"radar_speed"})),
             Consider((BETA,), any_of=frozenset({"yaw_rate", "zero_rate"})))


@dataclass(frozen=True)
class TrackRates:
    """One scalar measurement of the slip filter, linear in the state but for eps x slip
    (2.4)-(2.6): with the interval-mean encoder track speeds V_j, v(x) = (V_r (1 - i_r) + V_l
    (1 - i_l)) / 2 and w(x) = (V_r (1 - i_r) - V_l (1 - i_l)) / b; ``kind`` picks the row."""

    kind: str
    v_r: float
    v_l: float
    b: float
    variance: float = 1.0
    angular: bool = False

    def row(self, x: FloatArray) -> tuple[FloatArray, float]:
        v_r, v_l, b = self.v_r, self.v_l, self.b
        v = 0.5 * (v_r * (1.0 - x[I_R]) + v_l * (1.0 - x[I_L]))
        w = (v_r * (1.0 - x[I_R]) - v_l * (1.0 - x[I_L])) / b
        h = np.zeros(SLIP_LAYOUT.n)
        if self.kind == "vo_speed":  # (1 + eps) v(x)
            g = 1.0 + x[EPS]
            h[I_R], h[I_L], h[EPS] = -0.5 * g * v_r, -0.5 * g * v_l, v
            return h, g * v
        if self.kind == "radar_speed":  # v(x)
            h[I_R], h[I_L] = -0.5 * v_r, -0.5 * v_l
            return h, v
        if self.kind == "yaw_rate":  # w(x)
            h[I_R], h[I_L] = -v_r / b, v_l / b
            return h, w
        if self.kind == "gyro_rate":  # w(x) + beta
            h[I_R], h[I_L], h[BETA] = -v_r / b, v_l / b, 1.0
            return h, w + x[BETA]
        h[BETA] = 1.0  # zero_rate: the gyro while standing still reads its bias
        return h, float(x[BETA])

    def h(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        row, pred = self.row(x)
        return np.array([pred]), row[None, :], np.array([[self.variance]])


@dataclass(frozen=True)
class SlipFilterParams:
    initial_slip: float = field(default=0.0, metadata={"range": (-0.9, 0.9), "doc": "slip of both tracks before the first measurement"})
    initial_slip_std: float = field(default=0.1, metadata={"range": (1e-6, 1.0), "doc": "std of the initial slip"})
    slip_walk: float = field(default=0.0025, metadata={"range": (0.0, 1.0), "doc": "random walk of the tracks' common slip (i_r + i_l) / 2 [1/sqrt(s)]: how fast the traction changes; with the measurements' noise it sets the filter's time constant"})
    slip_difference_walk: float = field(default=0.03, metadata={"range": (0.0, 1.0), "doc": "random walk of the slip difference i_r - i_l [1/sqrt(s)]: it follows the turn (outer track forward, inner backward), so it may change fast when the curvature does"})
    turn_change_std: float = field(default=0.5, metadata={"range": (0.0, 10.0), "doc": "extra slip process noise when the motion changes: std of each slip per unit change of the track-speed ratio (V_r - V_l) / (|V_r| + |V_l|) since the last update (a turn starting or ending moves both slips at once)"})
    model_tau_s: float = field(default=10.0, metadata={"range": (0.0, 1e6), "doc": "with a learnt slip model (localiser.slip_model, samples > 0), in updates with no forward speed (no camera, radar below 0.4 m/s) the slips relax towards the model's slips for the current track speeds with this time constant [s] (a Gauss-Markov process about the model), so that the unobserved common slip follows the model instead of drifting with the gyro's unlearnt bias; 0: a random walk always"})
    model_std: float = field(default=0.03, metadata={"range": (0.0, 1.0), "doc": "stationary std of the slips about the slip model"})
    scale_std: float = field(default=0.03, metadata={"range": (0.0, 0.5), "doc": "prior std of the ground camera's scale error eps (height and focal calibration)"})
    scale_prior: float = field(default=0.0, metadata={"range": (-0.5, 0.5), "doc": "prior mean of the camera's scale error eps (e.g. from `fitorobot-nav calibrate`)"})
    scale_walk: float = field(default=1e-4, metadata={"range": (0.0, 0.1), "doc": "random walk of the scale error [1/sqrt(s)] (sinkage changes the camera height)"})
    gyro_bias_std: float = field(default=0.0035, metadata={"range": (0.0, 1.0), "doc": "prior std of the gyro bias [rad/s] (0.2 deg/s, a MEMS turn-on bias)"})
    gyro_bias_walk: float = field(default=1e-5, metadata={"range": (0.0, 0.1), "doc": "random walk of the gyro bias [rad/s/sqrt(s)] (the gyro's rate random walk)"})
    slip_limit: float = field(default=0.99, metadata={"range": (0.1, 0.99), "doc": "the slip state is kept in [-slip_limit, slip_limit] (a guard: the model (2.4) needs i < 1; a bogged robot spins its tracks at 97-100 % slip, where a guard at 0.9 kept the estimate moving at a tenth of the track speed and its gate rejecting the camera)"})
    gate_chi2: float = field(default=16.0, metadata={"range": (1.0, 1e6), "doc": "Mahalanobis gate of each scalar measurement (chi-square, 1 dof; 16 = 4 sigma)"})
    gate_recover: int = field(default=3, metadata={"range": (1, 1000), "doc": "after this many consecutive rejections of one kind the filter takes it as a change, not an outlier: the slips' covariance is reset to the initial one and the measurement is used (no lock-out)"})
    max_valid_std: float = field(default=0.1, metadata={"range": (1e-4, 1.0), "doc": "the estimate is published invalid while either slip's std exceeds this"})
    min_track_speed_mps: float = field(default=0.1, metadata={"range": (0.0, 10.0), "doc": "below this mean |V_r|, |V_l| the slips are not updated (held): a few mm/s of speed error are several percent of slip there, and (2.1) is undefined at rest"})
    standstill_speed_mps: float = field(default=0.005, metadata={"range": (0.0, 0.5), "doc": "below this |V_r| and |V_l| the robot stands still: a zero-rate update of the gyro bias"})

    def __post_init__(self) -> None:
        check_choices(self)


@dataclass(frozen=True)
class SlipMeasurement:
    """One scalar measurement over the update interval: its kind, mean value and variance."""

    kind: str
    value: float
    variance: float

    def __post_init__(self) -> None:
        if self.kind not in MEASUREMENT_KINDS:
            raise ValueError(f"measurement kind {self.kind!r} not in {MEASUREMENT_KINDS}")
        if not (math.isfinite(self.value) and math.isfinite(self.variance) and self.variance > 0.0):
            raise ValueError(f"measurement {self.kind}: value {self.value} / variance {self.variance} must be finite, variance > 0")


@dataclass(frozen=True)
class SlipFilterEstimate:
    i_r: float
    i_l: float
    var_r: float
    var_l: float
    cov_rl: float
    scale_error: float
    scale_std: float
    gyro_bias: float
    gyro_bias_std: float
    held: bool  # no measurement was used in this update
    valid: bool  # both slips' std below max_valid_std
    used: int  # measurements used in this update
    rejected: tuple[str, ...]  # kinds rejected by the gate in this update


def radar_usable(mean: float, v_r: float, v_l: float, min_speed: float) -> bool:
    """The radar's window mean is a forward speed only above the book's 0.4 m/s, and only when the
    tracks' mean speed is too (a still robot's radar reads clutter)."""
    return abs(mean) >= min_speed and 0.5 * abs(v_r + v_l) >= min_speed


def slip_estimate(x: FloatArray, P: FloatArray, states: tuple[int, int, int, int], max_valid_std: float,
                  used: int, rejected: tuple[str, ...]) -> SlipFilterEstimate:
    """The slips, the camera scale and the gyro bias with their variances, from a filter whose
    states (i_r, i_l, eps, beta) are at ``states``; invalid while a slip's std exceeds the bound."""
    ir, il, eps, beta = states
    std_max = math.sqrt(max(P[ir, ir], P[il, il]))
    return SlipFilterEstimate(
        i_r=float(x[ir]), i_l=float(x[il]), var_r=float(P[ir, ir]), var_l=float(P[il, il]),
        cov_rl=float(P[ir, il]), scale_error=float(x[eps]), scale_std=math.sqrt(float(P[eps, eps])),
        gyro_bias=float(x[beta]), gyro_bias_std=math.sqrt(float(P[beta, beta])),
        held=used == 0, valid=std_max <= max_valid_std, used=used, rejected=rejected)


class SlipFilter:
    """Kalman filter on [i_r, i_l, eps, beta] (:data:`SLIP_LAYOUT`): a 4-state instance of the
    estimation core (:class:`GatedKalman`, ``kf``); ``update`` once per measurement interval."""

    def __init__(self, params: SlipFilterParams | None = None, b: float = 0.5, model: SlipModel | None = None) -> None:
        self.params = params or SlipFilterParams()
        # the learnt slip model the slips relax to (None, or not learnt: a random walk)
        self.model = model if model is not None and model.samples > 0 and self.params.model_tau_s > 0 else None
        if not b > 0:
            raise ValueError(f"track separation b must be positive, got {b}")
        self.b = float(b)
        p = self.params
        self._q: FloatArray = np.diag([0.0, 0.0, p.scale_walk ** 2, p.gyro_bias_walk ** 2])
        self._q[:2, :2] = walk_covariance(p.slip_walk, p.slip_difference_walk)
        gate = p.gate_chi2
        self._gate = Gate(lambda dof: gate, p.gate_recover, (I_R, I_L), p.initial_slip_std ** 2, reject_key="{}")
        self.rejected_counts: dict[str, int] = {}  # rejections by kind, cumulative (kept by reset)
        self.reset()

    def reset(self) -> None:
        """Back to the prior (the covariance resets after a run of rejections counted anew)."""
        p = self.params
        self.kf = GatedKalman(np.array([p.initial_slip, p.initial_slip, p.scale_prior, 0.0]),
                              np.diag([p.initial_slip_std ** 2, p.initial_slip_std ** 2,
                                       max(p.scale_std, 1e-9) ** 2, max(p.gyro_bias_std, 1e-12) ** 2]),
                              self._gate, counts=self.rejected_counts, scalar_form=True)
        self.held_s = 0.0  # time since the last update that used a measurement
        self._kappa: float | None = None

    @property
    def x(self) -> FloatArray:
        return self.kf.x

    @property
    def P(self) -> FloatArray:
        """The covariance of :attr:`x` (the core's: read it, the filter writes it)."""
        return self.kf.P

    @property
    def resets(self) -> int:
        """Covariance resets after a run of rejections."""
        return self.kf.resets

    def predict(self, dt: float) -> None:
        """The random walks over dt."""
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        self.kf.P = self.kf.P + self._q * dt

    def row(self, kind: str, v_r: float, v_l: float) -> tuple[FloatArray, float]:
        """Measurement row H (the Jacobian, exact but for eps x slip in vo_speed) and the predicted value."""
        return TrackRates(kind, v_r, v_l, self.b).row(self.x)

    def update(self, dt: float, v_r: float, v_l: float, measurements: Sequence[SlipMeasurement]) -> SlipFilterEstimate:
        """Predict over dt, then each measurement in turn (sequential scalar updates).

        v_r, v_l: the encoders' mean theoretical track speeds rho omega_j over the interval [m/s]."""
        if not (math.isfinite(v_r) and math.isfinite(v_l)):
            raise ValueError(f"non-finite track speeds {v_r}, {v_l}")
        self.predict(dt)
        p = self.params
        forward = any(m.kind in ("vo_speed", "radar_speed") for m in measurements)
        if self.model is not None and dt > 0 and not forward and 0.5 * (abs(v_r) + abs(v_l)) >= p.min_track_speed_mps:
            # Gauss-Markov about the model, both slips alike: x <- m + a (x - m), P <- A P A + (1 - a^2) s^2
            # (in the core's (common, difference) coordinates: variances s^2 / 2 and 2 s^2)
            decay = math.exp(-dt / p.model_tau_s)
            s2 = p.model_std ** 2
            self.kf.relax((I_R, I_L), np.array(self.model.slips(v_r, v_l, self.b)), np.array([decay, decay]),
                          np.array([0.5 * s2, 2.0 * s2]))
        kappa = (v_r - v_l) / (abs(v_r) + abs(v_l)) if abs(v_r) + abs(v_l) > 1e-6 else 0.0
        if self._kappa is not None and p.turn_change_std > 0:
            q = (p.turn_change_std * (kappa - self._kappa)) ** 2
            self.P[I_R, I_R] += q
            self.P[I_L, I_L] += q
        self._kappa = kappa
        standing = max(abs(v_r), abs(v_l)) < p.standstill_speed_mps
        # the yaw rates first: they fix the slips' difference, so the forward speeds then
        # correct the common slip (and the camera's scale) with the turn already accounted for
        ordered = [SlipMeasurement("zero_rate", m.value, m.variance) if standing and m.kind == "gyro_rate" else m
                   for m in sorted(measurements, key=lambda m: _ORDER[m.kind])]
        if 0.5 * (abs(v_r) + abs(v_l)) < p.min_track_speed_mps:
            ordered = [m for m in ordered if m.kind == "zero_rate"]
        frozen = considered(_CONSIDER, (m.kind for m in ordered))
        res = self.kf.update_all([Measurement(np.array([m.value]), TrackRates(m.kind, v_r, v_l, self.b, m.variance))
                                  for m in ordered], frozen)
        self.kf.clamp((I_R, I_L), p.slip_limit)
        self.held_s = 0.0 if res.used else self.held_s + dt
        return self.estimate(len(res.used), res.rejected)

    def estimate(self, used: int = 0, rejected: tuple[str, ...] = ()) -> SlipFilterEstimate:
        return slip_estimate(self.x, self.P, (I_R, I_L, EPS, BETA), self.params.max_valid_std, used, rejected)

    def steady_time_constant(self, dt: float, v_r: float, v_l: float, kinds: Sequence[str],
                             variances: Sequence[float]) -> float:
        """The time constant [s] of the slips' error in the steady state of a constant
        measurement set (the slowest mode of (I - K H) on the slip block, from the discrete
        Riccati equation): how long a step change in the slips takes to be 63 % followed."""
        from scipy.linalg import solve_discrete_are  # offline helper: not on the per-step path

        rows = np.array([self.row(k, v_r, v_l)[0][:2] for k in kinds])
        q = self._q[:2, :2] * dt
        r = np.diag(np.asarray(variances, dtype=float))
        # the filter's prior covariance P- solves the DARE with A = I
        pm = solve_discrete_are(np.eye(2), rows.T, q, r)
        k = pm @ rows.T @ np.linalg.inv(rows @ pm @ rows.T + r)
        lam = float(np.max(np.abs(np.linalg.eigvals(np.eye(2) - k @ rows))))
        return math.inf if lam >= 1.0 else -dt / math.log(lam) if lam > 0 else 0.0


SLIP_ESTIMATORS: tuple[str, ...] = ("filter", "book")


@dataclass(frozen=True)
class SlipSourcesParams:
    """Which measurements reach the slip filter, and their noise where no message carries it."""

    estimator: str = field(default="filter", metadata={"choices": SLIP_ESTIMATORS, "doc": "filter: the signed per-track Kalman filter (core/estimation/slip_filter.py); book: (2.1) low-pass filtered, clipped to [0, max) (Section 2.7.2)"})
    use_gyro: bool = field(default=True, metadata={"doc": "use the gyro's yaw rate (/imu)"})
    use_radar: bool = field(default=True, metadata={"doc": "use the Doppler radar's forward speed (/radar/velocity); with a camera it also makes the camera's scale observable"})
    vo_speed_std_mps: float = field(default=0.004, metadata={"range": (1e-6, 1.0), "doc": "std of the VO forward speed over one frame [m/s], plus vo_speed_rel_std of the speed"})
    vo_speed_rel_std: float = field(default=0.005, metadata={"range": (0.0, 1.0), "doc": "relative std of the VO forward speed over one frame"})
    camera_yaw_rate_std_rps: float = field(default=0.004, metadata={"range": (1e-6, 1.0), "doc": "std of the camera's yaw rate over one frame [rad/s]"})
    window_s: float = field(default=0.2, metadata={"range": (0.01, 10.0), "doc": "without a camera: the filter's update interval; the radar and gyro are averaged over it [s]"})
    radar_min_speed_mps: float = field(default=0.4, metadata={"range": (0.0, 10.0), "doc": "the radar is used only when its window mean and the tracks' mean speed exceed this (the book: unusable below 0.4 m/s)"})
    radar_correlation_s: float = field(default=0.5, metadata={"range": (0.0, 100.0), "doc": "correlation time of the radar's multipath error [s]: consecutive windows share it, so each window's variance is inflated by (1 + r) / (1 - r), r = exp(-window / this)"})

    def __post_init__(self) -> None:
        check_choices(self)


@dataclass(frozen=True)
class SlipModel:
    """The skid-steer turn as two numbers per soil, for dead reckoning without a camera:
    the tracks' common slip i0 (v = (1 - i0) (V_r + V_l) / 2) and the effective gauge ratio chi
    (w = (V_r - V_l) / (chi b): the tracks' ICRs at +-chi b / 2, Martinez et al. 2005). Signed
    per-track slips follow from them for any pair of track speeds."""

    i0: float = field(default=0.0, metadata={"range": (-0.9, 0.9), "doc": "common slip of both tracks"})
    chi: float = field(default=1.0, metadata={"range": (0.5, 5.0), "doc": "effective gauge ratio (1: the classic model's turn)"})
    samples: int = field(default=0, metadata={"range": (0, 1 << 40), "doc": "how many filter updates the fit used (0: not learnt)"})

    def velocities(self, v_r: float, v_l: float, b: float) -> tuple[float, float]:
        return 0.5 * (v_r + v_l) * (1.0 - self.i0), (v_r - v_l) / (self.chi * b)

    def slips(self, v_r: float, v_l: float, b: float) -> tuple[float, float]:
        """The signed slips that make (2.5) give this model's (v, w); 0 for a track standing still."""
        v, w = self.velocities(v_r, v_l, b)
        g_r, g_l = v + 0.5 * b * w, v - 0.5 * b * w
        return (1.0 - g_r / v_r if abs(v_r) > 1e-6 else 0.0, 1.0 - g_l / v_l if abs(v_l) > 1e-6 else 0.0)


class SlipModelFit:
    """Least squares of the model on the filter's estimates (running sums: online, O(1))."""

    def __init__(self) -> None:
        self._s = np.zeros(4)  # sum v Vm, sum Vm^2, sum w D, sum D^2
        self.samples = 0

    def add(self, v_r: float, v_l: float, b: float, est: SlipFilterEstimate) -> None:
        if est.held or not est.valid:
            return
        vm, d = 0.5 * (v_r + v_l), (v_r - v_l) / b
        v = 0.5 * (v_r * (1.0 - est.i_r) + v_l * (1.0 - est.i_l))
        w = (v_r * (1.0 - est.i_r) - v_l * (1.0 - est.i_l)) / b
        self._s += (v * vm, vm * vm, w * d, d * d)
        self.samples += 1

    def model(self, min_turn: float = 1.0) -> SlipModel | None:
        """The fit, or None before enough straight and turning motion (sum D^2 >= min_turn)."""
        s = self._s
        if s[1] <= 1e-9 or s[3] < min_turn or s[2] <= 0.0:
            return None
        return SlipModel(i0=float(1.0 - s[0] / s[1]), chi=float(s[3] / s[2]), samples=self.samples)


class SlipTracker:
    """The filter with its measurement windows: gyro and radar are averaged between updates;
    an update comes with each camera frame (``close``) or, without a camera, every
    ``window_s`` of encoder time (``on_encoders``)."""

    def __init__(self, fp: SlipFilterParams, sp: SlipSourcesParams, b: float, rho: float, timed: bool,
                 model: SlipModel | None = None) -> None:
        self.filter = SlipFilter(fp, b, model)
        self.sources, self.b, self.rho, self.timed = sp, b, rho, timed
        self.fit = SlipModelFit()
        self._gyro = np.zeros(3)  # sum, sum of variances, n
        self._radar = np.zeros(3)
        self._enc: tuple[float, FloatArray] | None = None  # window start (timed mode)
        self.last: SlipFilterEstimate = self.filter.estimate()
        self.updates = 0

    def add_gyro(self, rate: float, variance: float) -> None:
        if self.sources.use_gyro:
            self._gyro += (rate, variance, 1.0)

    def add_radar(self, speed: float, variance: float) -> None:
        if self.sources.use_radar:
            self._radar += (speed, variance, 1.0)

    def camera_measurements(self, v_fwd: float | None, yaw_rate: float | None) -> list[SlipMeasurement]:
        sp, out = self.sources, []
        if v_fwd is not None:
            out.append(SlipMeasurement("vo_speed", v_fwd, sp.vo_speed_std_mps ** 2 + (sp.vo_speed_rel_std * v_fwd) ** 2))
        if yaw_rate is not None:
            out.append(SlipMeasurement("yaw_rate", yaw_rate, sp.camera_yaw_rate_std_rps ** 2))
        return out

    def close(self, dt: float, v_r: float, v_l: float, camera: Sequence[SlipMeasurement] = ()) -> SlipFilterEstimate:
        """End the window: the filter update with its measurements."""
        sp, meas = self.sources, list(camera)
        g, r = self._gyro, self._radar
        if g[2] > 0:
            meas.append(SlipMeasurement("gyro_rate", g[0] / g[2], max(g[1] / g[2] ** 2, 1e-12)))
        if r[2] > 0:
            mean = r[0] / r[2]
            if radar_usable(mean, v_r, v_l, sp.radar_min_speed_mps):
                rc = math.exp(-dt / sp.radar_correlation_s) if sp.radar_correlation_s > 0 else 0.0
                meas.append(SlipMeasurement("radar_speed", mean, max(r[1] / r[2], 1e-12) * (1.0 + rc) / (1.0 - rc)))
        self._gyro[:] = 0.0
        self._radar[:] = 0.0
        self.last = self.filter.update(dt, v_r, v_l, meas)
        self.fit.add(v_r, v_l, self.b, self.last)
        self.updates += 1
        return self.last

    def on_encoders(self, t: float, angles: FloatArray) -> SlipFilterEstimate | None:
        """Timed mode: an update when a window of encoder time is complete, else None."""
        if not self.timed:
            return None
        if self._enc is None:
            self._enc = (t, np.array(angles, dtype=float))
            return None
        t0, a0 = self._enc
        dt = t - t0
        if dt < self.sources.window_s - 1e-9:
            return None
        v = self.rho * (np.asarray(angles, dtype=float) - a0) / dt
        self._enc = (t, np.array(angles, dtype=float))
        return self.close(dt, float(v[0]), float(v[1]))
