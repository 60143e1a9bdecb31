"""One localisation filter (beyond the book, issue 16): encoders, visual odometry, the visual
compass, a gyro and a Doppler radar fused in one extended Kalman filter.

Why an EKF (not a UKF): every model below is smooth and, over one encoder step or one camera
frame, nearly linear (the largest second-order term, the heading's effect on a 2 cm step, is
far below the measurement noise), so the EKF's first-order covariance is accurate; it needs
one 14x14 covariance product per encoder step, where a UKF would propagate 27 sigma points
through the model at 50 Hz. Why one filter (not a pose filter beside the slip filter of
issue 15): the same camera frame informs the slips and the pose; two filters would use it
twice and their covariances would claim independence that is not there.

State (14): the pose [x, y, theta] in world; the signed track slips [i_r, i_l] (2.1), so the
body's forward speed and yaw rate are the EKM's (2.4)-(2.6) functions of the slips and the
encoder input, v = (V_r (1 - i_r) + V_l (1 - i_l)) / 2, w = (V_r (1 - i_r) - V_l (1 - i_l)) / b;
the lateral skid velocity v_y, which (2.5) leaves out (a first-order Gauss-Markov process);
the ground camera's scale error eps (VO reads (1 + eps) times the true displacement: height
and focal error together); the gyro's yaw-rate bias beta; the compass's scale error kappa
(its focal calibration: it reads atan((1 + kappa) tan(dtheta))); the radar's multipath error
m (relative, first-order Gauss-Markov: consecutive windows share it); and three clones (stochastic
cloning): the pose [x_c, y_c, theta_c] at the start of the current measurement window and the
heading theta_k at the compass's keyframe, so that relative measurements (VO displacement over
a frame, the compass against its keyframe, the gyro's integral over a window) are exact
functions of the state.

Prediction: each encoder reading, the EKM (2.5) with the slips in the state, plus v_y.
Measurements at the end of each window (a camera frame, or ``window_s`` of encoder time):
    gyro      integral of the gyro over the window   theta - theta_c + beta dt
    compass   (3.13) against the keyframe            atan((1 + kappa) tan(theta - theta_k))
    radar     window mean forward speed              (1 + m) [R(-theta_c) (p - p_c)]_x / dt
    vo        the ground point (l, 0)'s displacement (1 + eps) * (what the rigid motion
              from the clone to now gives), forward and lateral (3.8)
each gated by its Mahalanobis distance (chi-square, its dof); a rejection is counted by kind.

Observability: without the radar, the camera's scale and the tracks' common slip enter the VO
displacement only as their product (1 + eps)(1 - i): eps is then unobservable and kept as a
Schmidt consider state (its uncertainty carried, no measurement moves it), at its prior, e.g.
the calibration of `fitorobot-nav experiment calibrate`. With the radar beside the camera, eps
is observed (two forward speeds, one scaled). beta is observed against the compass (and at
standstill); kappa against the gyro in turns. The slips are observed by VO + compass (or radar
+ gyro) in every window; with no forward speed at all (camera blanked, radar below 0.4 m/s)
they relax to the learnt slip model (:class:`SlipModel`) as in the slip filter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.metrics import chi2_ppf
from fitorobot_nav.core.slip_filter import SlipFilterEstimate, SlipFilterParams, SlipModel

FloatArray = NDArray[np.float64]

X, Y, TH, IR, IL, VY, EPS, BETA, KAP, MP, XC, YC, THC, THK = range(14)
N_STATE = 14
STATE_NAMES: tuple[str, ...] = ("x", "y", "theta", "i_r", "i_l", "v_y", "eps", "beta", "kappa", "m_radar",
                                "x_c", "y_c", "theta_c", "theta_k")
FUSED_SOURCES: tuple[str, ...] = ("vo", "vc", "gyro", "radar")
POSE, CLONE = (X, Y, TH), (XC, YC, THC)
_F_ROWS = (X, Y, TH, VY, MP)  # the prediction's Jacobian is the identity elsewhere


@dataclass(frozen=True)
class FusedParams:
    """The fused localiser (``localiser.method: fused``): its sources and its noise models.
    The slips', the camera scale's and the gyro bias's priors and walks are the slip filter's
    (``localiser.slip_filter``): the two share one model of the tracks."""

    sources: tuple[str, ...] = field(default=FUSED_SOURCES, metadata={"doc": "the measurements fused besides the encoders (the prediction): any of vo (the ground camera), vc (the pan camera's visual compass), gyro (/imu), radar (/radar/velocity); [] gives dead reckoning with the slip model"})
    initial_position_std_m: float = field(default=0.002, metadata={"range": (0.0, 100.0), "doc": "std of the start position (a run starts the estimate at the true start pose)"})
    initial_heading_std_rad: float = field(default=0.001, metadata={"range": (0.0, 10.0), "doc": "std of the start heading"})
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


@dataclass(frozen=True)
class FusedUpdate:
    """One window's update: what was used and rejected, and the normalised innovations."""

    t: float
    used: tuple[str, ...]
    rejected: tuple[str, ...]
    nis: tuple[tuple[str, float, int], ...]  # (measurement, squared Mahalanobis distance, dof)
    slip: SlipFilterEstimate


class LinearGaussian:
    """The Kalman filter's algebra on (x, P), shared by every model: predict with a Jacobian
    and process noise, update with a measurement's Jacobian and noise (Joseph form, exact for a
    linear-Gaussian model; tests check it against a closed form)."""

    def __init__(self, x: FloatArray, P: FloatArray) -> None:
        self.x = np.array(x, dtype=float)
        self.P = np.array(P, dtype=float)

    def predict(self, x_new: FloatArray, F: FloatArray, Q: FloatArray) -> None:
        self.x = x_new
        self.P = F @ self.P @ F.T + Q

    def predict_rows(self, x_new: FloatArray, rows: Sequence[int], F_rows: FloatArray, Q: FloatArray) -> None:
        """:meth:`predict` for an F that is the identity but for ``rows`` (given as F_rows): the
        same P, in two (rows x n x n) products instead of two n^3 ones (the 50 Hz step)."""
        r = list(rows)
        A = self.P.copy()
        A[r, :] = F_rows @ self.P
        P = A.copy()
        P[:, r] = A @ F_rows.T
        self.x = x_new
        self.P = P + Q

    def innovation(self, z: FloatArray, h: FloatArray, H: FloatArray, R: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """Innovation, its covariance and its squared Mahalanobis distance."""
        nu = np.atleast_1d(z - h)
        S = H @ self.P @ H.T + R
        return nu, S, float(nu @ np.linalg.solve(S, nu))

    def update(self, nu: FloatArray, S: FloatArray, H: FloatArray, R: FloatArray,
               frozen: Sequence[int] = ()) -> None:
        """x += K nu, P = (I - K H) P (I - K H)^T + K R K^T; the rows of K for ``frozen``
        (Schmidt consider states) are zero, so the Joseph form keeps P the true error covariance."""
        K = np.linalg.solve(S, H @ self.P).T
        if frozen:
            K[list(frozen), :] = 0.0
        self.x = self.x + K @ nu
        A = np.eye(self.x.size) - K @ H
        self.P = A @ self.P @ A.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)


class FusedFilter:
    """The 13-state EKF. Feed it encoder readings (:meth:`on_encoders`), gyro and radar samples,
    and close a window at each camera frame (:meth:`close_window`) or every ``window_s``."""

    def __init__(self, params: FusedParams, slip: SlipFilterParams, b: float, rho: float, camera_offset_m: float,
                 initial_pose: Sequence[float] = (0.0, 0.0, 0.0), model: SlipModel | None = None) -> None:
        if not (b > 0 and rho > 0):
            raise ValueError(f"b and rho must be positive, got {b}, {rho}")
        self.params, self.slip_params, self.b, self.rho, self.l = params, slip, float(b), float(rho), float(camera_offset_m)
        self.model = model if model is not None and model.samples > 0 and slip.model_tau_s > 0 else None
        self.sources = frozenset(params.sources)
        x0 = np.zeros(N_STATE)
        x0[list(POSE)] = initial_pose
        x0[list(CLONE)] = initial_pose
        x0[THK] = initial_pose[2]
        x0[IR] = x0[IL] = slip.initial_slip
        x0[EPS] = slip.scale_prior
        sp, sh = params.initial_position_std_m, params.initial_heading_std_rad
        d = np.zeros(N_STATE)
        d[[X, Y, XC, YC]] = sp * sp
        d[[TH, THC, THK]] = sh * sh
        d[[IR, IL]] = slip.initial_slip_std ** 2
        d[VY] = params.lateral_velocity_std_mps ** 2
        d[EPS] = max(slip.scale_std, 1e-9) ** 2
        d[BETA] = max(slip.gyro_bias_std, 1e-12) ** 2
        d[KAP] = max(params.compass_scale_std, 1e-9) ** 2
        d[MP] = max(params.radar_multipath_std, 1e-9) ** 2
        P0 = np.diag(d)
        # the clones start as copies of the pose (fully correlated with it)
        for c, s in zip((*CLONE, THK), (*POSE, TH)):
            P0[c, :] = P0[s, :]
            P0[:, c] = P0[:, s]
        self.kf = LinearGaussian(x0, P0)
        self._F_rows0 = np.eye(N_STATE)[list(_F_ROWS)]
        self._F_rows = self._F_rows0.copy()
        self._Q = np.zeros((N_STATE, N_STATE))
        qc, qd = slip.slip_walk ** 2, 0.25 * slip.slip_difference_walk ** 2
        self._q_slip = np.array([[qc + qd, qc - qd], [qc - qd, qc + qd]])
        self._gate = {k: chi2_ppf(params.gate_probability, k) for k in (1, 2)}
        self.counts: dict[str, int] = {}  # rejections by reason, cumulative
        self._run: dict[str, int] = {}
        self.resets = 0
        self._angles: FloatArray | None = None
        self.t: float | None = None
        self.t_clone: float | None = None
        self._gyro: list[tuple[float, float, float]] = []  # (stamp, rate, variance)
        self._radar: list[tuple[float, float, float]] = []
        self._win_enc = np.zeros(2)  # encoder angle travel over the window [rad]
        self._turn_ratio: float | None = None  # smoothed (V_r - V_l) / (|V_r| + |V_l|)
        self.v = self.w = 0.0  # last encoder step's EKM velocities
        self._vel_jac = np.zeros((3, 3))
        self._enc_var = 0.0
        self.last = self._slip_estimate(False, ())

    # ------------------------------------------------------------------ prediction
    def on_encoders(self, t: float, angles: FloatArray, angle_noise_rad: float = 0.0) -> None:
        """One encoder reading: the EKM (2.5) step from the previous one, with the state's slips."""
        a = np.asarray(angles, dtype=float)
        if self._angles is None or self.t is None:
            self._angles, self.t = a.copy(), float(t)
            if self.t_clone is None:
                self.t_clone = float(t)
            return
        dt = float(t) - self.t
        if not dt > 0:
            return  # a repeated or late reading: nothing to propagate
        dphi = a - self._angles
        self._angles, self.t = a.copy(), float(t)
        self._win_enc += dphi
        self._predict(dphi, dt, angle_noise_rad)

    def _predict(self, dphi: FloatArray, dt: float, angle_noise_rad: float) -> None:
        x, p, b, rho = self.kf.x, self.params, self.b, self.rho
        er, el = rho * dphi[0], rho * dphi[1]
        dr, dl = er * (1.0 - x[IR]), el * (1.0 - x[IL])
        ds, dth = 0.5 * (dr + dl), (dr - dl) / b
        dy = x[VY] * dt
        thm = x[TH] + 0.5 * dth
        c, s = math.cos(thm), math.sin(thm)
        xn = x.copy()
        xn[X] += ds * c - dy * s
        xn[Y] += ds * s + dy * c
        xn[TH] += dth
        a = math.exp(-dt / p.lateral_velocity_tau_s)
        xn[VY] = a * x[VY]
        am = math.exp(-dt / p.radar_multipath_tau_s)
        xn[MP] = am * x[MP]
        # the Jacobian's rows that are not the identity's: x, y, theta, v_y, m_radar (_F_ROWS)
        F = self._F_rows
        F[:] = self._F_rows0
        dx_dth, dy_dth = -ds * s - dy * c, ds * c - dy * s
        F[0, TH], F[1, TH] = dx_dth, dy_dth
        # d(ds)/d(i_r), d(ds)/d(i_l); d(dth)/d(i_r), d(dth)/d(i_l)
        for j, dds, ddth in ((IR, -0.5 * er, -er / b), (IL, -0.5 * el, el / b)):
            F[0, j] = c * dds + 0.5 * dx_dth * ddth
            F[1, j] = s * dds + 0.5 * dy_dth * ddth
            F[2, j] = ddth
        F[0, VY], F[1, VY], F[3, VY] = -dt * s, dt * c, a
        F[4, MP] = am
        Q = self._Q  # every entry it holds is set below, each step
        travel = 0.5 * (abs(er) + abs(el))
        Q[X, X] = Q[Y, Y] = p.position_walk ** 2 * abs(ds)
        # the encoder angles' reading noise enters each step's increments
        qe = 2.0 * (rho * angle_noise_rad) ** 2
        Q[X, X] += 0.5 * qe
        Q[Y, Y] += 0.5 * qe
        Q[TH, TH] = p.heading_walk ** 2 * travel + 2.0 * qe / (b * b)
        Q[IR:IL + 1, IR:IL + 1] = self._q_slip * dt
        # a change of the turn moves both slips at once (outer track forward, inner backward): the
        # slips' noise grows with the change of the track-speed ratio, step by step, so that the
        # window's heading and position increments carry it (smoothed over ~0.1 s: the encoders'
        # reading noise alone must not read as turning)
        if abs(er) + abs(el) > 1e-9:
            k_step = (er - el) / (abs(er) + abs(el))
            k_prev = self._turn_ratio
            self._turn_ratio = k_step if k_prev is None else k_prev + dt / (0.1 + dt) * (k_step - k_prev)
            if k_prev is not None:
                q_turn = (self.slip_params.turn_change_std * (self._turn_ratio - k_prev)) ** 2
                Q[IR, IR] += q_turn
                Q[IL, IL] += q_turn
        Q[VY, VY] = (1.0 - a * a) * p.lateral_velocity_std_mps ** 2
        Q[EPS, EPS] = self.slip_params.scale_walk ** 2 * dt
        Q[BETA, BETA] = self.slip_params.gyro_bias_walk ** 2 * dt
        Q[KAP, KAP] = p.compass_scale_walk ** 2 * dt
        Q[MP, MP] = (1.0 - am * am) * p.radar_multipath_std ** 2
        self.kf.predict_rows(xn, _F_ROWS, F, Q)
        self.v, self.w = ds / dt, dth / dt
        # d(v, v_y, w)/d(i_r, i_l, v_y): the twist's covariance (:meth:`twist`)
        self._vel_jac = np.array([[-0.5 * er / dt, -0.5 * el / dt, 0.0], [0.0, 0.0, 1.0],
                                  [-er / (b * dt), el / (b * dt), 0.0]])
        self._enc_var = qe / (dt * dt)

    # ------------------------------------------------------------------ window measurements
    def add_gyro(self, t: float, rate: float, variance: float) -> None:
        if "gyro" in self.sources:
            self._gyro.append((float(t), float(rate), float(variance)))

    def add_radar(self, t: float, speed: float, variance: float) -> None:
        if "radar" in self.sources:
            self._radar.append((float(t), float(speed), float(variance)))

    def _take(self, buf: list[tuple[float, float, float]], t: float) -> list[tuple[float, float, float]]:
        """The samples stamped in (t_clone, t]; later ones stay for the next window."""
        t0 = -math.inf if self.t_clone is None else self.t_clone
        mine = [s for s in buf if t0 < s[0] <= t + 1e-9]
        buf[:] = [s for s in buf if s[0] > t + 1e-9]
        return mine

    def predicted_relative(self) -> tuple[float, float, float, float]:
        """The motion since the window's start as the filter predicts it: forward displacement
        in the clone's frame and heading change, with their stds (the VO's search window and gate)."""
        x, P = self.kf.x, self.kf.P
        c, s = math.cos(x[THC]), math.sin(x[THC])
        ddx, ddy = x[X] - x[XC], x[Y] - x[YC]
        fwd = c * ddx + s * ddy
        J = np.zeros((2, N_STATE))
        J[0, X], J[0, Y], J[0, XC], J[0, YC] = c, s, -c, -s
        J[0, THC] = -s * ddx + c * ddy
        J[1, TH], J[1, THC] = 1.0, -1.0
        C = J @ P @ J.T
        return float(fwd), float(x[TH] - x[THC]), math.sqrt(max(C[0, 0], 0.0)), math.sqrt(max(C[1, 1], 0.0))

    def close_window(self, t: float, camera: CameraMeasurement | None = None) -> FusedUpdate:
        """End the measurement window at time t (the filter must be predicted to t): the window's
        measurements, then the clones move to the current pose."""
        p, sp = self.params, self.slip_params
        t0 = self.t_clone if self.t_clone is not None else t
        dt = max(t - t0, 0.0)
        gyro, radar = self._take(self._gyro, t), self._take(self._radar, t)
        vr, vl = (self.rho * self._win_enc / dt) if dt > 0 else (0.0, 0.0)
        self._win_enc = np.zeros(2)
        used: list[str] = []
        rejected: list[str] = []
        nis: list[tuple[str, float, int]] = []
        meas = self._window_measurements(dt, vr, vl, gyro, radar, camera)
        kinds = {k for k, *_ in meas}
        relaxed = self._window_process(dt, vr, vl, bool(kinds & {"radar", "vo"}), "compass" in kinds)
        frozen = self._frozen(kinds, vr, vl, relaxed)
        corroborated = self._yaw_corroborated(meas)
        for kind, z, fn in meas:
            h, H, R = fn()
            nu, S, d2 = self.kf.innovation(z, h, H, R)
            if kind == "compass":
                nu = np.atleast_1d(_wrap(nu))
                d2 = float(nu @ np.linalg.solve(S, nu))
            dof = nu.size
            if d2 > self._gate[dof]:
                run = self._run.get(kind, 0) + 1
                self._run[kind] = run
                if kind in corroborated:
                    # the gyro and the compass agree with each other and not with the prediction:
                    # the turn changed faster than the slips' model says (a corner's entry), the
                    # prediction is wrong, not the two sensors
                    self.counts["turn_change_accepted"] = self.counts.get("turn_change_accepted", 0) + 1
                    self._reset_slips()
                    h, H, R = fn()
                    nu, S, d2 = self.kf.innovation(z, h, H, R)
                    if kind == "compass":
                        nu = np.atleast_1d(_wrap(nu))
                elif run < p.gate_recover:
                    rejected.append(kind)
                    self.counts[f"gate_{kind}"] = self.counts.get(f"gate_{kind}", 0) + 1
                    continue
                else:
                    self._reset_slips()  # a persistent disagreement is a change, not an outlier
                    h, H, R = fn()
                    nu, S, d2 = self.kf.innovation(z, h, H, R)
                    if kind == "compass":
                        nu = np.atleast_1d(_wrap(nu))
            self._run[kind] = 0
            nis.append((kind, d2, dof))
            self.kf.update(nu, S, H, R, frozen)
            used.append(kind)
        lim = sp.slip_limit
        self.kf.x[IR] = min(lim, max(-lim, self.kf.x[IR]))
        self.kf.x[IL] = min(lim, max(-lim, self.kf.x[IL]))
        self._clone(CLONE, POSE)
        if camera is not None and camera.compass_key_renewed:
            self._clone((THK,), (TH,))
        self.t_clone = t
        self.last = self._slip_estimate(bool(used), tuple(rejected))
        return FusedUpdate(t=t, used=tuple(used), rejected=tuple(rejected), nis=tuple(nis), slip=self.last)

    def _window_measurements(self, dt: float, vr: float, vl: float, gyro: list[tuple[float, float, float]],
                             radar: list[tuple[float, float, float]], camera: CameraMeasurement | None) -> list:  # type: ignore[type-arg]
        """(kind, z, model -> (h, H, R)) of the window's measurements, yaw first (gyro, compass), then the
        forward speeds (radar, VO): the turn fixes the slips' difference before the speeds their mean."""
        p = self.params
        out: list = []  # type: ignore[type-arg]
        if gyro and dt > 0:
            rates = np.array([g[1] for g in gyro])
            var = np.array([g[2] for g in gyro])
            z = np.array([float(rates.mean()) * dt])
            r_gyro = np.array([[dt * dt * float(var.mean()) / len(gyro)]])
            out.append(("gyro", z, lambda: (*self._h_gyro(dt), r_gyro)))
        if camera is not None and camera.compass_dtheta is not None and "vc" in self.sources:
            ref = THK if camera.compass_keyed else THC
            r_compass = np.array([[camera.compass_sigma_rad ** 2]])
            out.append(("compass", np.array([camera.compass_dtheta]), lambda: (*self._h_compass(ref), r_compass)))
        elif p.straight_yaw_std_rps > 0 and dt > 0 and "gyro" in self.sources and self._straight(vr, vl):
            # no compass: with the tracks running (nearly) equal a skid-steered robot turns as the
            # slip model says, (V_r - V_l) / (chi b), to the slip asymmetry's few mrad/s (wheel
            # odometry's own assumption; the model's gauge error times a small speed difference is
            # small); without this the heading is the gyro's integral and its bias, unobservable,
            # integrates into it
            chi = self.model.chi if self.model is not None else 1.0
            z_straight = np.array([(vr - vl) / (chi * self.b) * dt])
            r_straight = np.array([[(p.straight_yaw_std_rps * dt) ** 2]])
            out.append(("straight", z_straight, lambda: (*self._h_straight(), r_straight)))
        if radar and dt > 0:
            mean = float(np.mean([r[1] for r in radar]))
            if abs(mean) >= p.radar_min_speed_mps and 0.5 * abs(vr + vl) >= p.radar_min_speed_mps:
                # the message's variance less the multipath (a state) is white: the mean divides it
                white = float(np.mean([r[2] for r in radar])) - (p.radar_multipath_std * mean) ** 2
                var_mean = max(white, (0.002 * mean) ** 2) / len(radar)
                r_radar = np.array([[var_mean]])
                out.append(("radar", np.array([mean]), lambda: (*self._h_radar(dt), r_radar)))
            else:
                self.counts["radar_below_min_speed"] = self.counts.get("radar_below_min_speed", 0) + 1
        if camera is not None and camera.forward_m is not None and "vo" in self.sources:
            lat = camera.lateral_m is not None
            z = np.array([camera.forward_m, camera.lateral_m]) if lat else np.array([camera.forward_m])
            sig = np.array([camera.sigma_forward_m, camera.sigma_lateral_m])[:z.size]
            r_vo = np.diag(sig * sig)
            out.append(("vo", z, lambda: (*self._h_vo(lat), r_vo)))
        return out

    def _yaw_corroborated(self, meas: list) -> set[str]:  # type: ignore[type-arg]
        """{"gyro", "compass"} when both are in the window and their innovations (each the error of
        the predicted heading, against the window's and the keyframe's clone) agree within their
        own noise (the gate's quantile), else empty."""
        got = {k: (z, fn) for k, z, fn in meas if k in ("gyro", "compass")}
        if len(got) < 2:
            return set()
        nus, rs = [], []
        for k in ("gyro", "compass"):
            z, fn = got[k]
            h, _, R = fn()
            nu = float(_wrap(z - h)[0]) if k == "compass" else float((z - h)[0])
            nus.append(nu)
            rs.append(float(R[0, 0]))
        # the clones' own uncertainty relative to each other (both are past headings)
        P = self.kf.P
        rel = P[THC, THC] + P[THK, THK] - 2.0 * P[THC, THK]
        agree = (nus[0] - nus[1]) ** 2 <= self._gate[1] * (rs[0] + rs[1] + max(rel, 0.0))
        return {"gyro", "compass"} if agree else set()

    def _window_process(self, dt: float, vr: float, vl: float, forward_seen: bool, yaw_seen: bool) -> bool:
        """Where the window measures neither, the slips relax to the learnt slip model's for the
        track speeds (a Gauss-Markov process about it): their common part without a forward speed
        (camera, radar), their difference without the compass. True if the difference relaxed:
        the model's yaw rate then makes the gyro's bias observable on the straights (without it
        and without a compass the bias would integrate into the heading unseen)."""
        sp, kf = self.slip_params, self.kf
        if self.model is None or not dt > 0 or 0.5 * (abs(vr) + abs(vl)) < sp.min_track_speed_mps:
            return False
        if forward_seen and yaw_seen:
            return False
        decay = math.exp(-dt / sp.model_tau_s)
        a_c, a_d = (1.0 if forward_seen else decay), (1.0 if yaw_seen else decay)
        # in (common, difference) = T (i_r, i_l): relax each part, then back to the slips
        T = np.array([[0.5, 0.5], [1.0, -1.0]])
        Ti = np.linalg.inv(T)
        M = Ti @ np.diag([a_c, a_d]) @ T
        target = np.array(self.model.slips(vr, vl, self.b))
        kf.x[IR:IL + 1] = target + M @ (kf.x[IR:IL + 1] - target)
        D = np.eye(N_STATE)
        D[IR:IL + 1, IR:IL + 1] = M
        kf.P = D @ kf.P @ D.T
        q = np.diag([(1.0 - a_c * a_c) * sp.model_std ** 2, (1.0 - a_d * a_d) * (2.0 * sp.model_std) ** 2])
        kf.P[IR:IL + 1, IR:IL + 1] += Ti @ q @ Ti.T
        return not yaw_seen

    def _frozen(self, kinds: set[str], vr: float, vl: float, yaw_model: bool = False) -> list[int]:
        """Schmidt consider states of this window: what its measurements cannot observe."""
        sp = self.slip_params
        frozen = []
        if not {"radar"} <= kinds or "vo" not in kinds:
            frozen.append(EPS)  # the camera's scale needs a second forward speed
        standing = max(abs(vr), abs(vl)) < sp.standstill_speed_mps
        if "gyro" not in kinds or not ({"compass", "straight"} & kinds or standing or yaw_model):
            frozen.append(BETA)
        if not {"gyro", "compass"} <= kinds:
            frozen.append(KAP)
        if 0.5 * (abs(vr) + abs(vl)) < sp.min_track_speed_mps:
            frozen += [IR, IL]  # (2.1) is ill-conditioned near standstill: the slips are held
        return frozen

    def _reset_slips(self) -> None:
        P, s2 = self.kf.P, self.slip_params.initial_slip_std ** 2
        P[IR:IL + 1, :] = 0.0
        P[:, IR:IL + 1] = 0.0
        P[IR, IR] = P[IL, IL] = s2
        self.resets += 1

    def _clone(self, dst: Sequence[int], src: Sequence[int]) -> None:
        x, P = self.kf.x, self.kf.P
        x[list(dst)] = x[list(src)]
        P[list(dst), :] = P[list(src), :]  # rows, then columns: the block becomes P[src, src]
        P[:, list(dst)] = P[:, list(src)]

    # ------------------------------------------------------------------ measurement models
    def _h_gyro(self, dt: float) -> tuple[FloatArray, FloatArray]:
        x = self.kf.x
        H = np.zeros((1, N_STATE))
        H[0, TH], H[0, THC], H[0, BETA] = 1.0, -1.0, dt
        return np.array([x[TH] - x[THC] + x[BETA] * dt]), H

    def _straight(self, vr: float, vl: float) -> bool:
        p, sp = self.params, self.slip_params
        return (0.5 * (abs(vr) + abs(vl)) >= sp.min_track_speed_mps
                and abs(vr - vl) <= p.straight_turn_ratio * (abs(vr) + abs(vl)))

    def _h_straight(self) -> tuple[FloatArray, FloatArray]:
        x = self.kf.x
        H = np.zeros((1, N_STATE))
        H[0, TH], H[0, THC] = 1.0, -1.0
        return np.array([x[TH] - x[THC]]), H

    def _h_compass(self, ref: int) -> tuple[FloatArray, FloatArray]:
        x = self.kf.x
        d = x[TH] - x[ref]
        g = 1.0 + x[KAP]
        tn = math.tan(d)
        val = math.atan(g * tn)
        k = 1.0 / (1.0 + (g * tn) ** 2)
        H = np.zeros((1, N_STATE))
        H[0, TH] = k * g * (1.0 + tn * tn)
        H[0, ref] = -H[0, TH]
        H[0, KAP] = k * tn
        return np.array([val]), H

    def _h_radar(self, dt: float) -> tuple[FloatArray, FloatArray]:
        x = self.kf.x
        c, s = math.cos(x[THC]), math.sin(x[THC])
        ddx, ddy = x[X] - x[XC], x[Y] - x[YC]
        v = (c * ddx + s * ddy) / dt
        g = 1.0 + x[MP]
        H = np.zeros((1, N_STATE))
        H[0, X], H[0, Y], H[0, XC], H[0, YC] = g * c / dt, g * s / dt, -g * c / dt, -g * s / dt
        H[0, THC] = g * (-s * ddx + c * ddy) / dt
        H[0, MP] = v
        return np.array([g * v]), H

    def _h_vo(self, with_lateral: bool) -> tuple[FloatArray, FloatArray]:
        """(3.8) of the ground point p0 = (l, 0): in the new frame it is at q = R(-dth) (p0 - t),
        t the translation in the clone's frame; the camera reports (l - q_x, -q_y) times (1 + eps)."""
        x, l_ = self.kf.x, self.l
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
        if with_lateral:
            return f, H
        return f[:1], H[:1]

    # ------------------------------------------------------------------ outputs
    @property
    def pose(self) -> FloatArray:
        return self.kf.x[list(POSE)].copy()

    @property
    def pose_covariance(self) -> FloatArray:
        return self.kf.P[X:TH + 1, X:TH + 1].copy()  # x, y, theta: the first three states

    def twist(self) -> tuple[float, float, float, FloatArray]:
        """Body velocities (v_x, v_y, w) from the last encoder step and the state, and their 3x3
        covariance: the slips' through the EKM's Jacobian, the encoder noise, and v_y's."""
        x, P = self.kf.x, self.kf.P
        J = self._vel_jac  # the velocities depend on i_r, i_l, v_y only (contiguous in the state)
        C = J @ P[IR:VY + 1, IR:VY + 1] @ J.T
        C[0, 0] += 0.5 * self._enc_var
        C[2, 2] += 2.0 * self._enc_var / (self.b * self.b)
        return self.v, float(x[VY]), self.w, C

    def _slip_estimate(self, used: bool, rejected: tuple[str, ...]) -> SlipFilterEstimate:
        x, P = self.kf.x, self.kf.P
        std_max = math.sqrt(max(P[IR, IR], P[IL, IL]))
        return SlipFilterEstimate(
            i_r=float(x[IR]), i_l=float(x[IL]), var_r=float(P[IR, IR]), var_l=float(P[IL, IL]), cov_rl=float(P[IR, IL]),
            scale_error=float(x[EPS]), scale_std=math.sqrt(float(P[EPS, EPS])), gyro_bias=float(x[BETA]),
            gyro_bias_std=math.sqrt(float(P[BETA, BETA])), held=not used, valid=std_max <= self.slip_params.max_valid_std,
            used=int(used), rejected=rejected)


def _wrap(a: FloatArray) -> FloatArray:
    # (a + pi) mod 2 pi - pi rather than core.models.wrap_angle's arctan2 form: they differ in the
    # last bit, which a closed-loop run amplifies to a millimetre of the figures quoted in docs
    return np.asarray((np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi, dtype=float)
