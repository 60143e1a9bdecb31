"""One localisation filter (beyond the book, issue 16): encoders, visual odometry, the visual
compass, a gyro and a Doppler radar fused in one extended Kalman filter.

Why an EKF (not a UKF): every model below is smooth and, over one encoder step or one camera
frame, nearly linear (the largest second-order term, the heading's effect on a 2 cm step, is
far below the measurement noise), so the EKF's first-order covariance is accurate; it needs
one 14x14 covariance product per encoder step, where a UKF would propagate 27 sigma points
through the model at 50 Hz. Why one filter (not a pose filter beside the slip filter of
issue 15): the same camera frame informs the slips and the pose; two filters would use it
twice and their covariances would claim independence that is not there.

State (15): the pose [x, y, theta] in world; the signed track slips [i_r, i_l] (2.1), so the
body's forward speed and yaw rate are the EKM's (2.4)-(2.6) functions of the slips and the
encoder input, v = (V_r (1 - i_r) + V_l (1 - i_l)) / 2, w = (V_r (1 - i_r) - V_l (1 - i_l)) / b;
the lateral skid velocity v_y, which (2.5) leaves out (a first-order Gauss-Markov process);
the ground camera's scale error eps (VO reads (1 + eps) times the true displacement: height
and focal error together); the gyro's yaw-rate bias beta; the compass's scale error kappa
(its focal calibration: it reads atan((1 + kappa) tan(dtheta))); the radar's multipath error
m (relative, first-order Gauss-Markov: consecutive windows share it); and three clones (stochastic
cloning): the pose [x_c, y_c, theta_c] at the start of the current measurement window and the
heading theta_k at the compass's keyframe; and b_k, the error every compass match against that
keyframe shares (reset at each renewal), so that relative measurements (VO displacement over
a frame, the compass against its keyframe, the gyro's integral over a window) are exact
functions of the state.

Prediction: each encoder reading, the EKM (2.5) with the slips in the state, plus v_y.
Measurements at the end of each window (a camera frame, or ``window_s`` of encoder time): the
sensors of :data:`~fitorobot_nav.core.estimation.fused_sensors.FUSED_SENSORS` (gyro, compass,
the straight's model turn, radar, VO; one measurement-model class each), each gated by its
Mahalanobis distance (chi-square, its dof) in the estimation core
(:class:`~fitorobot_nav.core.estimation.kalman.GatedKalman`); a rejection is counted by kind.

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

from fitorobot_nav.core.estimation.fused_sensors import (
    BETA,
    BK,
    CLONE,
    EPS,
    FUSED_CONSIDER,
    FUSED_LAYOUT,
    FUSED_SENSORS,
    FUSED_SOURCES,
    IL,
    IR,
    KAP,
    MP,
    N_STATE,
    POSE,
    SAMPLED_SOURCES,
    STATE_NAMES,
    TH,
    THC,
    THK,
    VY,
    XC,
    YC,
    CameraMeasurement,
    FusedParams,
    Sample,
    Window,
    X,
    Y,
)
from fitorobot_nav.core.estimation.kalman import (
    AdaptiveNoise,
    Gate,
    GatedKalman,
    LinearGaussian,
    Measurement,
    considered,
    walk_covariance,
    wrap,
)
from fitorobot_nav.core.estimation.slip_filter import SlipFilterEstimate, SlipFilterParams, SlipModel, slip_estimate
from fitorobot_nav.core.metrics import chi2_ppf

FloatArray = NDArray[np.float64]

_F_ROWS = (X, Y, TH, VY, MP)  # the prediction's Jacobian is the identity elsewhere
__all__ = ["BETA", "BK", "CLONE", "EPS", "FUSED_LAYOUT", "FUSED_SOURCES", "IL", "IR", "KAP", "MP", "N_STATE", "POSE",
           "STATE_NAMES", "TH", "THC", "THK", "VY", "XC", "YC", "CameraMeasurement", "FusedFilter", "FusedParams",
           "FusedUpdate", "LinearGaussian", "X", "Y"]


@dataclass
class WindowKalman(GatedKalman):
    """The gated filter whose recovery knows the window: a reset of the slips (a run of rejections
    taken as a change of the ground) replaces the old slips' error in the pose, through the
    window's prediction, by the new slips' (``slip_jacobian``: d(x, y, theta) / d(i_r, i_l)
    accumulated since the window's clone). Zeroing the slips' rows alone left the window's
    relative measurements unable to see the new slips (no covariance between them and the pose
    moved since the clone), and left the old slips' correlation between that motion and the
    clone: a VO displacement 10 sigma off then moved the pose and its clone together by ~10 times
    its innovation (the bogged run's +-1 m saw-tooth), the slips not at all."""

    slip_jacobian: FloatArray = field(default_factory=lambda: np.zeros((3, 2)))

    def predict_rows(self, x_new: FloatArray, rows: Sequence[int], F_rows: FloatArray, Q: FloatArray) -> None:
        super().predict_rows(x_new, rows, F_rows, Q)
        # J <- F_pose,pose J + F_pose,slips (the rows of x, y, theta come first: _F_ROWS)
        J = self.slip_jacobian
        J[0] += F_rows[0, TH] * J[2] + F_rows[0, IR:IL + 1]
        J[1] += F_rows[1, TH] * J[2] + F_rows[1, IR:IL + 1]
        J[2] += F_rows[2, IR:IL + 1]

    def reset(self) -> None:
        # the first-order error map for "the slips changed at the window's start":
        # e_pose' = e_pose - J e_slip_old + J e_slip_new, e_slip' = e_slip_new (variance v each);
        # with J = 0 this is reset_block's (rows zeroed, variance set)
        s, p, J = list(self.gate.reset_states), list(POSE), self.slip_jacobian
        A = np.eye(self.x.size)
        A[np.ix_(p, s)] = -J
        A[np.ix_(s, s)] = 0.0
        B = np.zeros((self.x.size, len(s)))
        B[p, :] = J
        B[s, :] = np.eye(len(s))
        self.P = A @ self.P @ A.T + self.gate.reset_variance * (B @ B.T)
        self.resets += 1


@dataclass(frozen=True)
class FusedUpdate:
    """One window's update: what was used and rejected, and the normalised innovations."""

    t: float
    used: tuple[str, ...]
    rejected: tuple[str, ...]
    nis: tuple[tuple[str, float, int], ...]  # (measurement, squared Mahalanobis distance, dof)
    slip: SlipFilterEstimate


class FusedFilter:
    """The 15-state EKF (:data:`FUSED_LAYOUT`). Feed it encoder readings (:meth:`on_encoders`),
    gyro and radar samples (:meth:`add_sample`), and close a window at each camera frame
    (:meth:`close_window`) or every ``window_s``."""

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
        gates = {k: chi2_ppf(params.gate_probability, k) for k in (1, 2)}
        self.kf = WindowKalman(x0, P0, Gate(gates.__getitem__, params.gate_recover, (IR, IL), slip.initial_slip_std ** 2))
        if params.vo_adaptive_frames > 0:
            self.kf.adaptive["vo"] = AdaptiveNoise(params.vo_adaptive_frames, max_factor=params.vo_adaptive_max)
        # the clones start as copies of the pose (fully correlated with it)
        for c, s in zip((*CLONE, THK), (*POSE, TH)):
            self.kf.clone((c,), (s,))
        self._gate = gates
        self._F_rows0 = np.eye(N_STATE)[list(_F_ROWS)]
        self._F_rows = self._F_rows0.copy()
        self._Q = np.zeros((N_STATE, N_STATE))
        self._q_slip = walk_covariance(slip.slip_walk, slip.slip_difference_walk)
        self._angles: FloatArray | None = None
        self.t: float | None = None
        self.t_clone: float | None = None
        self._buffers: dict[str, list[Sample]] = {s: [] for s in SAMPLED_SOURCES}
        self._win_enc = np.zeros(2)  # encoder angle travel over the window [rad]
        self._turn_ratio: float | None = None  # smoothed (V_r - V_l) / (|V_r| + |V_l|)
        self._turn_ratio0: float | None = None  # ... at the window's start
        self._turn_d2 = 0.0  # the largest squared change of it in the window so far (its noise added)
        self.v = self.w = 0.0  # last encoder step's EKM velocities
        self._vel_jac = np.zeros((3, 3))
        self._enc_var = 0.0
        self.last = self._slip_estimate(False, ())

    @property
    def counts(self) -> dict[str, int]:
        """Rejections by reason, cumulative."""
        return self.kf.counts

    @property
    def resets(self) -> int:
        return self.kf.resets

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
        q_turn = self._turn_change_noise(er, el, dt)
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

    def _turn_change_noise(self, er: float, el: float, dt: float) -> float:
        """The slips' extra variance of one encoder step (each slip) for the change of the turn.

        A change of the turn moves both slips at once (outer track forward, inner backward): each
        slip's std grows by turn_change_std times the change of the track-speed ratio since the
        window's start (the slip filter's "since the last update"), added step by step as that
        change grows so that the window's heading and position increments carry it. Per step as
        (std x the step's change)^2 instead, a change spread over n encoder steps gave 1/sqrt(n)
        of the std (a square corner's entry: 0.03 for a measured 0.3 change of the inner slip,
        the gyro then gated out and its turn lost, docs/localisation.md). The ratio is smoothed
        over ~0.1 s: the encoders' reading noise alone must not read as turning."""
        if not abs(er) + abs(el) > 1e-9:
            return 0.0
        k_step = (er - el) / (abs(er) + abs(el))
        k_prev = self._turn_ratio
        self._turn_ratio = k_step if k_prev is None else k_prev + dt / (0.1 + dt) * (k_step - k_prev)
        if self._turn_ratio0 is None:
            self._turn_ratio0 = self._turn_ratio
        d2 = (self._turn_ratio - self._turn_ratio0) ** 2
        if not d2 > self._turn_d2:
            return 0.0
        q = self.slip_params.turn_change_std ** 2 * (d2 - self._turn_d2)
        self._turn_d2 = d2
        return q

    # ------------------------------------------------------------------ window measurements
    def add_sample(self, source: str, t: float, value: float, variance: float) -> None:
        """A sample of a buffered source (:data:`SAMPLED_SOURCES`), used by the window holding its stamp."""
        if source in self.sources:
            self._buffers[source].append((float(t), float(value), float(variance)))

    def add_gyro(self, t: float, rate: float, variance: float) -> None:
        self.add_sample("gyro", t, rate, variance)

    def add_radar(self, t: float, speed: float, variance: float) -> None:
        self.add_sample("radar", t, speed, variance)

    def _take(self, buf: list[Sample], t: float) -> list[Sample]:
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
        sp = self.slip_params
        t0 = self.t_clone if self.t_clone is not None else t
        dt = max(t - t0, 0.0)
        samples = {s: self._take(buf, t) for s, buf in self._buffers.items()}
        vr, vl = (self.rho * self._win_enc / dt) if dt > 0 else (0.0, 0.0)
        self._win_enc = np.zeros(2)
        meas = self._window_measurements(Window(
            dt, float(vr), float(vl), samples, camera, self.params, sp.min_track_speed_mps, self.b,
            self.model.chi if self.model is not None else 1.0, self.l))
        kinds = {m.kind for m in meas}
        relaxed = self._window_process(dt, vr, vl, bool(kinds & {"radar", "vo"}), "compass" in kinds)
        evidence = set(kinds)
        if max(abs(vr), abs(vl)) < sp.standstill_speed_mps:
            evidence.add("standing")
        if relaxed:
            evidence.add("yaw_model")
        if 0.5 * (abs(vr) + abs(vl)) >= sp.min_track_speed_mps:
            evidence.add("moving")
        res = self.kf.update_all(meas, considered(FUSED_CONSIDER, evidence), self._yaw_corroborated(meas))
        self.kf.clamp((IR, IL), sp.slip_limit)
        self.kf.clone(CLONE, POSE)
        self.kf.slip_jacobian[:] = 0.0
        self._turn_ratio0, self._turn_d2 = self._turn_ratio, 0.0
        if camera is not None and camera.compass_key_renewed:
            self.kf.clone((THK,), (TH,))
            self.kf.x[BK] = 0.0  # a new keyframe, a new shared error
            self.kf.reset_block((BK,), camera.compass_key_sigma_rad ** 2)
        self.t_clone = t
        self.last = self._slip_estimate(bool(res.used), res.rejected)
        return FusedUpdate(t=t, used=res.used, rejected=res.rejected, nis=res.nis, slip=self.last)

    def _window_measurements(self, w: Window) -> list[Measurement]:
        """The window's measurements, in the order of :data:`FUSED_SENSORS`, from the enabled sensors."""
        out: list[Measurement] = []
        for sensor in FUSED_SENSORS:
            if sensor.source not in self.sources:
                continue
            m = sensor.measure(w)
            if isinstance(m, str):
                self.kf.count(m)
            elif m is not None:
                out.append(m)
        return out

    def _yaw_corroborated(self, meas: Sequence[Measurement]) -> frozenset[str]:
        """{"gyro", "compass"} when both are in the window and their innovations (each the error of
        the predicted heading, against the window's and the keyframe's clone) agree within their
        own noise (the gate's quantile), else empty: the turn changed faster than the slips' model
        says (a corner's entry), the prediction is wrong, not the two sensors."""
        got = {m.kind: m for m in meas if m.kind in ("gyro", "compass")}
        if len(got) < 2:
            return frozenset()
        nus, rs = [], []
        for k in ("gyro", "compass"):
            m = got[k]
            h, _, R = m.model.h(self.kf.x)
            nu = float(wrap(m.z - h)[0]) if m.model.angular else float((m.z - h)[0])
            nus.append(nu)
            rs.append(float(R[0, 0]))
        # the clones' own uncertainty relative to each other (both are past headings)
        P = self.kf.P
        rel = P[THC, THC] + P[THK, THK] - 2.0 * P[THC, THK] + P[BK, BK]
        agree = (nus[0] - nus[1]) ** 2 <= self._gate[1] * (rs[0] + rs[1] + max(rel, 0.0))
        return frozenset({"gyro", "compass"}) if agree else frozenset()

    def _window_process(self, dt: float, vr: float, vl: float, forward_seen: bool, yaw_seen: bool) -> bool:
        """Where the window measures neither, the slips relax to the learnt slip model's for the
        track speeds (a Gauss-Markov process about it): their common part without a forward speed
        (camera, radar), their difference without the compass. True if the difference relaxed:
        the model's yaw rate then makes the gyro's bias observable on the straights (without it
        and without a compass the bias would integrate into the heading unseen)."""
        sp = self.slip_params
        if self.model is None or not dt > 0 or 0.5 * (abs(vr) + abs(vl)) < sp.min_track_speed_mps:
            return False
        if forward_seen and yaw_seen:
            return False
        decay = math.exp(-dt / sp.model_tau_s)
        a_c, a_d = (1.0 if forward_seen else decay), (1.0 if yaw_seen else decay)
        self.kf.relax((IR, IL), np.array(self.model.slips(vr, vl, self.b)), np.array([a_c, a_d]),
                      np.array([sp.model_std ** 2, (2.0 * sp.model_std) ** 2]))
        return not yaw_seen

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
        return slip_estimate(self.kf.x, self.kf.P, (IR, IL, EPS, BETA), self.slip_params.max_valid_std, int(used), rejected)
