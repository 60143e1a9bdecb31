"""Offline design of the robust tube-based MPC (Chapter 5, Section 5.3).

1. Local gains (5.13)-(5.15): K^n by discrete LQR on A^n (Q_M, R_M); K^r, K^l in closed form.
2. Reachable sets (5.18) as zonotopes, R_0 = {0}:
   R_{i+1} = A_cl^n R_i + dr A_cl^r R_i + dl A_cl^l R_i + W, with dr = max|dv_r| (R_i and
   W symmetric; notes, Chapter 5).
3. Exact tightenings by support functions: state box E (5.19) shrinks by the row sums
   of |G_i|; each input row c'u of U (5.20) by h_{Z_i}(c), Z_i = K^n R_i + dr K^r R_i + dl K^l R_i.
4. Terminal cost Phi(e) = e' P e from the LMI (4.19) over the 4 vertices of the A_v
   polytope (Section 5.3.3), with vertex gains K_j; terminal set Omega (5.21): maximal
   RPI set of the vertex closed loops A_v^j + B_d K_j under W inside E and {K_j e in U}.
5. Assumption 4: every tightened set non-empty (and Omega - R_N non-empty).

Everything the online QP needs is in :class:`TubeDesign` (JSON-serialisable, cached
by the registry). Conventions as in :mod:`lmi`: u = [v^rf - v^sl, omega^rf - omega^sl],
e(k+1) = A_v e + B_d u + w (2.28).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.control.errors import TubeDesignError
from fitorobot_nav.core.control.sets import Polytope, Zonotope, maximal_rpi
from fitorobot_nav.core.models import RobotParams, nominal_error_matrix
from fitorobot_nav.params import check_choices, to_mapping

FloatArray = NDArray[np.float64]

FORMULATION_VERSION = "tube-mpc-5.22-v2"  # v2: track response, stopping mode, self-contained JSON


@dataclass(frozen=True)
class MpcParams:
    """Section ``mpc_controller`` (docs/mpc.md)."""

    ts: float = field(default=0.35, metadata={"range": (0.01, 2.0), "doc": "sampling period Ts [s]; follows controller.period_s"})
    horizon: int = field(default=10, metadata={"range": (1, 60), "doc": "prediction horizon N (the book does not give it)"})
    nominal_slip: tuple[float, float] = field(default=(0.10, 0.10), metadata={
        "range": (-0.9, 0.9), "doc": "nominal signed slips [i_r, i_l] of A_v (2.29), Assumption 2; book 5.4: 0.10"})
    slip_range: tuple[float, float] = field(default=(-0.90, 0.25), metadata={
        "range": (-0.9, 0.9), "doc": "certified signed slip range (negative = skid): the input constraint mapping "
                                     "(2.33) takes its worst case (the largest slip; a skid only lowers the track "
                                     "speeds, so the lower end is not part of the design: -0.90, the square's and the "
                                     "calibration drive's inner tracks skid to -0.44 .. -0.70); online a slip "
                                     "estimate outside it is clipped to it and counted as params_clipped"})
    v_ref_range: tuple[float, float] = field(default=(0.2, 0.7), metadata={
        "range": (0.0, 10.0), "doc": "[min, max] reference track speed [m/s] of the A_v polytope (5.9)-(5.10); book: [0.1, 1.4]"})
    w_max: tuple[float, float, float] = field(default=(0.0431, 0.0184, 3.70), metadata={
        "range": (0.0, 10.0), "doc": "W = {|w_x| <= w_max[0] m, |w_y| <= w_max[1] m, |w_th| <= w_max[2] deg} "
                                     "(`design tube-w` on the dynamic plant, four terrains, fused localisation: "
                                     "1.2 x max of the MPC's own residuals, a bound; docs/mpc.md); book 5.4: "
                                     "0.0035 m, 0.25 deg"})
    w_coverage: float = field(default=1.0, metadata={"range": (0.0, 1.0), "doc": (
        "what w_max is: 1.0 = a bound (one step outside fails the certificate: the run is degraded); p < 1 = a set "
        "covering a fraction p of the residuals (a coverage figure: degraded only when the steps outside are "
        "improbable at p, binomial tail < 1e-3)")})
    e_max: tuple[float, float] = field(default=(1.025, 1.025), metadata={"range": (1e-3, 100.0), "doc": "state box E for e_x, e_y [m] (2.31); book 5.4: 0.5 (x 2.05 for the bounded W: docs/mpc.md)"})
    e_theta_max_deg: float = field(default=41.0, metadata={"range": (0.1, 180.0), "doc": "state box E for e_theta [deg] (2.31); book 5.4: 20"})
    q_m: tuple[float, float, float] = field(default=(1.0, 1.0, 1e-4), metadata={"range": (0.0, 1e6), "doc": "diag Q_M of (5.22) (book 5.4)"})
    r_m: tuple[float, float] = field(default=(1.0, 1.0), metadata={"range": (1e-6, 1e6), "doc": "diag R_M of (5.22) (book 5.4)"})
    q_lqr: tuple[float, float, float] = field(default=(1.0, 1.0, 0.1), metadata={"range": (1e-9, 1e6), "doc": "diag Q of the LQR giving K^n (5.13) and of the terminal-cost LMI"})
    r_lqr: tuple[float, float] = field(default=(1.0, 1.0), metadata={"range": (1e-6, 1e6), "doc": "diag R of the LQR giving K^n and of the terminal-cost LMI"})
    rpi_max_iter: int = field(default=100, metadata={"range": (1, 10000), "doc": "pre-set iterations allowed for the terminal set (5.21)"})
    solver_eps: float = field(default=1e-6, metadata={"range": (1e-12, 1e-3), "doc": "OSQP eps_abs = eps_rel (well below the smallest tightening margin)"})
    solver_max_iter: int = field(default=20000, metadata={"range": (10, 10**6), "doc": "OSQP iteration limit"})
    track_response: tuple[float, ...] = field(default=(-0.09, 0.125, 0.02), metadata={
        "range": (-1.0, 1.0), "doc": "closed track-speed loops in the prediction, body speed v: c_m, the interval mean "
                                     "of the response to a commanded step, minus 1, m intervals after it (per unit "
                                     "step); [] = the book's instantaneous input (2.28). Least squares on commanded "
                                     "against measured track speeds (encoders) of circle and U-shape runs (docs/mpc.md)"})
    track_response_omega: tuple[float, ...] = field(default=(-0.44, -0.04, -0.01), metadata={
        "range": (-1.0, 1.0), "doc": "the same for the turn rate omega: the tracks under the turning resistance reach "
                                     "a new differential slowly (first interval 56 %, about a 0.2 s lag)"})
    w_stop: tuple[float, float, float] = field(default=(0.0305, 0.0023, 1.30), metadata={
        "range": (0.0, 10.0), "doc": "W of the stopping mode while the reference moves [m, m, deg] (the decelerating "
                                     "robot, the estimate settling as it stops); its finite tube (docs/mpc.md)"})
    w_rest: tuple[float, float, float] = field(default=(0.0437, 0.0013, 1.30), metadata={
        "range": (0.0, 10.0), "doc": "W at rest [m, m, deg]: the one-step mismatch while the reference and the hold "
                                     "(zero track speeds) keep the robot still (the estimate settling, the tracks "
                                     "coasting down); the stopping mode's certificate (docs/mpc.md)"})
    w_online: bool = field(default=True, metadata={"doc": (
        "W online from the localiser (the book's Section 6.2): each step the state tightenings E - R_i shrink by "
        "the box L_k the fused filter's pose covariance gives at w_loc_confidence (the true error = the measured "
        "one - the localisation error); robust for W, probabilistic at that level for L_k (docs/mpc.md)")})
    w_loc_confidence: float = field(default=0.95, metadata={"range": (0.5, 0.9999), "doc": (
        "confidence of the localisation set: the ellipsoid d' Sigma^-1 d <= chi2_3(p) of the filter's pose "
        "covariance (exactly p for a consistent Gaussian error); the tightening uses its bounding box L_k, "
        "sqrt(chi2_3(p)) sigma per component (docs/mpc.md)")})
    stop_steps: int = field(default=10, metadata={"range": (0, 10000), "doc": (
        "terminal stopping mode (docs/mpc.md): while the period's reference is below v_ref_range (the start and the "
        "final stop, down to rest) u = K_s e (e_x, e_theta) moving and the hold u = 0 at rest; its certificate is "
        "the finite tube over this many moving periods from an entry box alpha E (at rest the hold keeps the robot "
        "still for any duration); 0: no stopping mode")})
    fallback_solver: str = field(default="clarabel", metadata={"choices": ("clarabel", "piqp"), "doc": "second solver of the defensive chain"})

    def __post_init__(self) -> None:
        check_choices(self)
        for name in ("v_ref_range", "slip_range"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name}: min {lo} > max {hi}")
        if not self.slip_range[1] < 1.0:
            raise ValueError("slip_range: slips must be below 1")
        if not self.v_ref_range[0] + self.v_ref_range[1] > 0.0:
            # the LQR of (5.13) is about the nominal speed; at v^rf = 0 e_y is not controllable (2.29)
            raise ValueError(f"v_ref_range: the nominal speed (min + max) / 2 = "
                             f"{0.5 * (self.v_ref_range[0] + self.v_ref_range[1])} must be > 0")

    @property
    def e_box(self) -> FloatArray:
        return np.array([self.e_max[0], self.e_max[1], math.radians(self.e_theta_max_deg)])

    @property
    def w_box(self) -> FloatArray:
        return np.array([self.w_max[0], self.w_max[1], math.radians(self.w_max[2])])

    @property
    def w_stop_box(self) -> FloatArray:
        return np.array([self.w_stop[0], self.w_stop[1], math.radians(self.w_stop[2])])

    @property
    def w_rest_box(self) -> FloatArray:
        return np.array([self.w_rest[0], self.w_rest[1], math.radians(self.w_rest[2])])


def lag_weights(c: Any, c_omega: Any = None) -> FloatArray:
    """(M+1, 2) weights w_m of the applied input per channel (v, omega): V~_i = sum_m w_m V_{i-m}
    for the interval means of the tracks' response c_m (V: commanded body velocities);
    w_0 = 1 + c_0, w_m = c_m - c_{m-1}, w_M = -c_{M-1} (each channel's weights sum to 1: a held
    command is applied as it is). ``c_omega`` None: the same response for both channels."""
    cv = np.asarray(tuple(c), dtype=float)
    cw = cv if c_omega is None else np.asarray(tuple(c_omega), dtype=float)
    m = max(cv.size, cw.size)
    cc = np.zeros((m, 2))
    cc[:cv.size, 0], cc[:cw.size, 1] = cv, cw
    if m == 0:
        return np.ones((1, 2))
    return np.vstack([1.0 + cc[:1], np.diff(cc, axis=0), -cc[-1:]])


def response_of(params: MpcParams) -> FloatArray:
    """(M, 2) the tracks' response c_m per channel (v, omega), zero-padded."""
    w = lag_weights(params.track_response, params.track_response_omega)
    return np.cumsum(w, axis=0)[:-1] - 1.0


def b_matrix(ts: float) -> FloatArray:
    return ts * np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])


def input_rows(b: float) -> FloatArray:
    """C_r, C_l of (2.32): v_j (1 - i_j) = v_j^rf + C_j u."""
    return np.array([[-1.0, -0.5 * b], [-1.0, 0.5 * b]])


def input_bounds(v_ref: FloatArray, v_max: float, slip_max: float) -> tuple[FloatArray, FloatArray]:
    """(2.33) with the worst slip: -v_max (1 - i^M) - v_j^rf <= C_j u <= v_max (1 - i^M) - v_j^rf.

    ``v_ref``: (..., 2) reference track speeds (known over the horizon from the plan)."""
    s = v_max * (1.0 - slip_max)
    return -s - v_ref, s - v_ref


def local_gains(params: MpcParams, b: float) -> dict[str, FloatArray]:
    """A^n, A^r, A^l (5.7)-(5.11), K^n (LQR), K^r, K^l (5.15) and the closed loops (5.14)-(5.16)."""
    ts = params.ts
    ir, il = params.nominal_slip
    eps_r, eps_l, chi = ts * (1 - ir) / b, ts * (1 - il) / b, ts / 2
    a_r = np.array([[0, eps_r, 0], [-eps_r, 0, chi], [0, 0, 0]], dtype=float)
    a_l = np.array([[0, -eps_l, 0], [eps_l, 0, chi], [0, 0, 0]], dtype=float)
    vbar = 0.5 * (params.v_ref_range[0] + params.v_ref_range[1])
    a_n = np.eye(3) + (a_r + a_l) * vbar
    bd = b_matrix(ts)
    q, r = np.diag(params.q_lqr), np.diag(params.r_lqr)
    try:
        from scipy.linalg import solve_discrete_are  # offline only: keeps scipy.linalg out of a cached run

        x = solve_discrete_are(a_n, bd, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise TubeDesignError(f"the LQR (5.13) about the nominal speed {vbar} m/s has no stabilising solution ({exc}): "
                              "check mpc_controller.v_ref_range, q_lqr and r_lqr", {"status": "lqr_failed"}) from None
    k_n = -np.linalg.solve(r + bd.T @ x @ bd, bd.T @ x @ a_n)  # u = K^n e
    k_r = np.array([[0, -eps_r / ts, 0], [0, 0, 0]], dtype=float)
    k_l = np.array([[0, eps_l / ts, 0], [0, 0, 0]], dtype=float)
    return {"A_n": a_n, "A_r": a_r, "A_l": a_l, "K_n": k_n, "K_r": k_r, "K_l": k_l,
            "Acl_n": a_n + bd @ k_n, "Acl_r": a_r + bd @ k_r, "Acl_l": a_l + bd @ k_l, "vbar": np.array([vbar, vbar])}


def reachable_sets(gains: Mapping[str, FloatArray], w: Zonotope, horizon: int, dv: tuple[float, float],
                   start: Zonotope | None = None) -> list[Zonotope]:
    """R_0 = {0} (or ``start``, symmetric about 0), ..., R_N of (5.18); ``dv`` = (max |dv_r|, max |dv_l|)."""
    out = [start if start is not None else Zonotope.point(np.zeros(3))]
    for _ in range(horizon):
        r = out[-1]
        nxt = r.map(gains["Acl_n"]) + r.map(gains["Acl_r"]).scale(dv[0]) + r.map(gains["Acl_l"]).scale(dv[1]) + w
        out.append(nxt.compact())
    return out


def input_tightening_sets(gains: Mapping[str, FloatArray], sets: list[Zonotope], dv: tuple[float, float]) -> list[Zonotope]:
    """K^n R_i + dr K^r R_i + dl K^l R_i of (5.20)."""
    return [(r.map(gains["K_n"]) + r.map(gains["K_r"]).scale(dv[0]) + r.map(gains["K_l"]).scale(dv[1])).compact()
            for r in sets]


def stop_gains(params: MpcParams, b: float, contraction: float = 0.5) -> dict[str, FloatArray]:
    """The stopping mode's law about its own speed box [0, v_ref_range[0]] (v-bar at its middle).

    At rest e_y cannot be steered ((2.29): it moves only with v^rf e_theta and omega^rf e_x), so the
    mode does not try: u = K_s e drives e_x and e_theta each by ``contraction`` per period
    (u_1 = -c e_x / Ts, u_2 = -c e_theta / Ts) and leaves e_y to its own dynamics; no scheduling
    (K^r = K^l = 0), so A_cl^r = A^r, A_cl^l = A^l in the tube (5.18)."""
    g = local_gains(replace(params, v_ref_range=(0.0, params.v_ref_range[0])), b)
    bd = b_matrix(params.ts)
    k_s = -contraction / params.ts * np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    zero = np.zeros((2, 3))
    return {**g, "K_n": k_s, "K_r": zero, "K_l": zero, "Acl_n": g["A_n"] + bd @ k_s, "Acl_r": g["A_r"], "Acl_l": g["A_l"]}


def _stop_tube(params: MpcParams, gains: Mapping[str, FloatArray], b: float, alpha: float
               ) -> tuple[FloatArray, FloatArray]:
    """Interval hulls of the stopping mode's tube X_0..X_M from X_0 = alpha E, and the largest
    |C_j u| per step, for any sequence of the two laws (K_s while the reference moves, the hold
    u = 0 at rest): each step the box of every law's image (A_cl^n + dr A_cl^r + dl A_cl^l over the
    speed box, as (5.18)) is taken, their union boxed, W added. Sound for any switching."""
    vbar = float(gains["vbar"][0])
    dv = max(abs(0.0 - vbar), abs(params.v_ref_range[0] - vbar))
    bd = b_matrix(params.ts)
    zero = np.zeros((2, 3))
    # the hold acts at rest only: its model is A_v(0) exactly (no speed spread)
    a_rest = gains["A_n"] - vbar * (gains["A_r"] + gains["A_l"]) + bd @ zero
    laws = [(gains["Acl_n"], gains["Acl_r"], gains["Acl_l"], gains["K_n"]), (a_rest, 0.0 * a_rest, 0.0 * a_rest, zero)]
    c_rows = input_rows(b)
    box = alpha * params.e_box
    hulls, u_need = [box], []
    for _ in range(params.stop_steps + 1):
        z = Zonotope.box(box)
        u_need.append(max(float(np.max(z.map(c_rows @ k).support(np.eye(2)))) for *_, k in laws))
        nxt = np.zeros(3)
        for (a_n, a_r, a_l, _k), w in zip(laws, (params.w_stop_box, params.w_rest_box)):
            img = z.map(a_n) + z.map(a_r).scale(dv) + z.map(a_l).scale(dv)
            nxt = np.maximum(nxt, img.interval_hull() + w)  # W while moving, W_rest at rest
        box = nxt
        hulls.append(box)
    return np.array(hulls[:-1]), np.array(u_need)


def stop_certificate(params: MpcParams, gains: Mapping[str, FloatArray], b: float, v_max: float) -> dict[str, Any]:
    """The terminal stopping mode's certificate, for ``stop_steps`` steps from entry.

    While the period's reference is below the MPC's box (speeds in [0, v_lo], v_lo = v_ref_range[0])
    the mode applies u = K_s e (``gains``: :func:`stop_gains`), and at rest the hold u = 0 (zero
    track speeds: the robot cannot realise a few cm/s, and does not need to). The tube of
    :func:`_stop_tube` from the entry box alpha E stays inside E and its inputs inside U (2.33)
    (worst slip, v^rf = v_lo) for i = 0..stop_steps; alpha (the largest such, by bisection) > 0
    certifies the mode; online an entry outside alpha E is flagged."""
    e_box = params.e_box
    u_room = v_max * (1.0 - params.slip_range[1]) - params.v_ref_range[0]

    def ok(alpha: float) -> bool:
        hulls, u_need = _stop_tube(params, gains, b, alpha)
        return bool(np.all(hulls <= e_box) and np.all(u_need <= u_room))

    lo, hi = 0.0, 1.0
    if not ok(0.0):
        alpha = -1.0
    elif ok(1.0):
        alpha = 1.0
    else:
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        alpha = lo
    hulls, u_need = _stop_tube(params, gains, b, max(alpha, 0.0))
    return {"steps": params.stop_steps, "speed_box": [0.0, params.v_ref_range[0]], "alpha": alpha,
            "laws": "u = K_s e while the reference moves, u = 0 at rest",
            # the tube's steps are the stop's moving periods; at rest the hold is certified for any duration
            "steps_count": "moving periods (reference not at rest)",
            "rest": "u = 0 and v^rf = 0: e(k+1) = e(k) in (2.28), the robot still; the input 0 is in U and the "
                    "true error constant for any duration (the measured error's one-step drift at rest, the "
                    "estimate settling, is checked against W_rest each period, not accumulated)",
            "entry_half_widths": (max(alpha, 0.0) * e_box).tolist(), "tube_hulls": hulls.tolist(),
            "input_need": u_need.tolist(), "input_room": u_room, "certified": bool(alpha > 0.0)}


def vertex_matrices(params: MpcParams, b: float) -> FloatArray:
    """The 4 vertices A_v^j of the A_v polytope (2.29) (A_v is affine in v_r^rf, v_l^rf)."""
    lo, hi = params.v_ref_range
    return np.array([nominal_error_matrix((vr, vl), params.nominal_slip, params.ts, b)
                     for vl in (lo, hi) for vr in (lo, hi)])


def terminal_lmi(a_vertices: FloatArray, bd: FloatArray, q: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """The LMI (4.19) on the A_v vertices: S, Y_j, mu with S >= I (the scale of (4.19) is free).

    Returns (P, K_j, mu): V(e) = e' P e, P = mu S^-1, decreases along every vertex closed loop
    by at least e'Qe + u'Ru with u = K_j e."""
    import cvxpy as cp

    from fitorobot_nav.core.control.lmi_design import stability_matrix

    s: Any = cp.Variable((3, 3), symmetric=True)
    ys: list[Any] = [cp.Variable((2, 3)) for _ in a_vertices]
    mu: Any = cp.Variable(nonneg=True)
    qh, rh = np.sqrt(q), np.sqrt(r)
    cons = [s >> np.eye(3)]
    for a, y in zip(a_vertices, ys):
        m = stability_matrix(a, bd, s, y, mu, qh, rh, cp)
        cons.append(0.5 * (m + m.T) >> 1e-9 * np.eye(11))
    prob: Any = cp.Problem(cp.Minimize(mu), cons)
    try:
        prob.solve(solver="CLARABEL")
    except cp.error.SolverError as exc:
        raise RuntimeError(f"terminal-cost LMI: {exc}") from None
    if prob.status != "optimal":
        raise RuntimeError(f"terminal-cost LMI status {prob.status}")
    sv = np.array(s.value, dtype=float)
    sv = 0.5 * (sv + sv.T)
    sinv = np.linalg.inv(sv)
    k = np.array([np.asarray(y.value) @ sinv for y in ys])
    p = float(mu.value) * sinv
    return 0.5 * (p + p.T), k, float(mu.value)


@dataclass(frozen=True)
class TubeDesign:
    """What the online QP (5.22) needs, plus the design's report."""

    params: MpcParams
    b: float
    v_max: float
    gains: Mapping[str, FloatArray]
    r_gen: tuple[FloatArray, ...]  # generators of R_0..R_N (centres are 0)
    e_tight: FloatArray  # (N+1, 3) half-widths of E - R_i
    u_tight: FloatArray  # (N+1, 2) h_{Z_i}(C_j) for the two input rows (subtracted from both sides)
    terminal_h: FloatArray  # Omega: H
    terminal_hv: FloatArray  # Omega: h
    terminal_hv_tight: FloatArray  # Omega - R_N: h - h_{R_N}(H)
    p_terminal: FloatArray
    k_vertices: FloatArray  # (4, 2, 3)
    a_vertices: FloatArray  # (4, 3, 3)
    report: Mapping[str, Any]
    stop_gain: FloatArray = field(default_factory=lambda: np.zeros((2, 3)))  # K_s of the stopping mode
    stop_entry: FloatArray = field(default_factory=lambda: np.zeros(3))  # alpha E: its certified entry box

    @property
    def horizon(self) -> int:
        return self.params.horizon

    def reachable(self, i: int) -> Zonotope:
        g = self.r_gen[i]
        return Zonotope(np.zeros(3), g)

    @property
    def terminal(self) -> Polytope:
        return Polytope(self.terminal_h, self.terminal_hv)

    @property
    def w(self) -> Zonotope:
        return Zonotope.box(self.params.w_box)

    def vertex_gain(self, v_ref: FloatArray) -> FloatArray:
        """K(A_v) = sum_j rho_j K_j with the bilinear weights of (v_r^rf, v_l^rf) in the box."""
        lo, hi = self.params.v_ref_range
        span = max(hi - lo, 1e-12)
        t = np.clip((np.asarray(v_ref, dtype=float) - lo) / span, 0.0, 1.0)
        w = np.array([(1 - t[0]) * (1 - t[1]), t[0] * (1 - t[1]), (1 - t[0]) * t[1], t[0] * t[1]])
        return np.asarray(np.einsum("j,jab->ab", w, self.k_vertices), dtype=float)

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "formulation": FORMULATION_VERSION, "params": to_mapping(self.params), "b": self.b, "v_max": self.v_max,
            "gains": {k: np.asarray(v).tolist() for k, v in self.gains.items()},
            "r_gen": [g.tolist() for g in self.r_gen], "e_tight": self.e_tight.tolist(), "u_tight": self.u_tight.tolist(),
            "terminal_h": self.terminal_h.tolist(), "terminal_hv": self.terminal_hv.tolist(),
            "terminal_hv_tight": self.terminal_hv_tight.tolist(), "p_terminal": self.p_terminal.tolist(),
            "k_vertices": self.k_vertices.tolist(), "a_vertices": self.a_vertices.tolist(), "report": dict(self.report),
            "stop_gain": self.stop_gain.tolist(), "stop_entry": self.stop_entry.tolist(),
        }

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> TubeDesign:
        from fitorobot_nav.params import from_mapping

        if d.get("formulation") != FORMULATION_VERSION:
            raise ValueError(f"tube design formulation {d.get('formulation')!r} != {FORMULATION_VERSION!r}")
        def arr(x: Any) -> FloatArray:
            return np.array(x, dtype=float)

        return cls(
            params=from_mapping(MpcParams, d["params"], "mpc_controller"), b=float(d["b"]), v_max=float(d["v_max"]),
            gains={k: arr(v) for k, v in d["gains"].items()},
            r_gen=tuple(arr(g).reshape(3, -1) for g in d["r_gen"]), e_tight=arr(d["e_tight"]), u_tight=arr(d["u_tight"]),
            terminal_h=arr(d["terminal_h"]), terminal_hv=arr(d["terminal_hv"]),
            terminal_hv_tight=arr(d["terminal_hv_tight"]), p_terminal=arr(d["p_terminal"]),
            k_vertices=arr(d["k_vertices"]), a_vertices=arr(d["a_vertices"]), report=dict(d["report"]),
            stop_gain=arr(d["stop_gain"]), stop_entry=arr(d["stop_entry"]),
        )


def _tightenings(params: MpcParams, gains: Mapping[str, FloatArray], b: float, v_max: float,
                 report: dict[str, Any]) -> tuple[list[Zonotope], FloatArray, FloatArray, float, float]:
    """Reachable sets (5.18), the exact tightenings (5.19)-(5.20), U (2.33) and Assumption 4:
    (R_0..R_N, E - R_i half-widths, input tightenings, u_lo, u_hi)."""
    vbar = float(gains["vbar"][0])
    dv = (max(abs(params.v_ref_range[0] - vbar), abs(params.v_ref_range[1] - vbar)),) * 2
    w = Zonotope.box(params.w_box)
    sets = reachable_sets(gains, w, params.horizon, dv)
    zs = input_tightening_sets(gains, sets, dv)
    c_rows = input_rows(b)
    e_tight = np.array([params.e_box - r.interval_hull() for r in sets])
    u_tight = np.array([z.support(c_rows) for z in zs])
    # the input set U: worst case over the whole reference range and slip range (2.33)
    vr_lo, vr_hi = params.v_ref_range
    s_u = v_max * (1.0 - params.slip_range[1])
    u_lo, u_hi = -s_u - vr_lo, s_u - vr_hi  # for both rows
    report["reachable_sets"] = [{"i": i, "generators": r.order, "interval_hull": r.interval_hull().tolist()}
                                for i, r in enumerate(sets)]
    report["tightened_state_half_widths"] = e_tight.tolist()
    report["input_tightening"] = u_tight.tolist()
    report["input_set_U"] = {"rows": c_rows.tolist(), "lo": u_lo, "hi": u_hi, "note": "worst case over v_ref_range and slip_range; "
                             "online the bounds use the planned v^rf(k+i)"}
    # Assumption 4: every tightened set is non-empty
    e_ok = bool(np.all(e_tight > 0))
    u_ok = bool(np.all(u_hi - u_tight > u_lo + u_tight))
    report["assumption_4"] = {"state_sets_nonempty": e_ok, "input_sets_nonempty": u_ok,
                              "smallest_state_margin": float(e_tight.min()),
                              "smallest_input_width": float((u_hi - u_lo - 2 * u_tight).min())}
    if not (e_ok and u_ok):
        report["status"] = "assumption_4_violated"
        raise TubeDesignError("Assumption 4 fails: a tightened set E - R_i or U - K R_i is empty "
                              f"(smallest state margin {e_tight.min():.4g}; reduce mpc_controller.w_max, horizon or v_ref_range, or "
                              "enlarge e_max / e_theta_max_deg)",
                              report)
    return sets, e_tight, u_tight, u_lo, u_hi


def _terminal_cost(params: MpcParams, b: float, report: dict[str, Any]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The terminal cost: the LMI on the A_v vertices; (A_v vertices, P, vertex gains K_j)."""
    bd = b_matrix(params.ts)
    a_v = vertex_matrices(params, b)
    try:
        p_term, k_v, mu = terminal_lmi(a_v, bd, np.diag(params.q_lqr), np.diag(params.r_lqr))
    except (RuntimeError, ArithmeticError) as exc:  # an uncertified LMI, or the solver failing outright
        report["status"] = "terminal_cost_failed"
        raise TubeDesignError(f"the terminal-cost LMI on the A_v vertices was not solved ({exc}): check "
                              "mpc_controller.v_ref_range, q_lqr and r_lqr", report) from None
    closed = [a_v[j] + bd @ k_v[j] for j in range(len(a_v))]
    report["spectral_radius"]["vertex_closed_loops"] = [float(max(abs(np.linalg.eigvals(m)))) for m in closed]
    report["terminal_cost"] = {"mu": mu, "P": p_term.tolist()}
    return a_v, p_term, k_v


def _terminal_set(params: MpcParams, b: float, closed: list[FloatArray], k_v: FloatArray, u_lo: float, u_hi: float,
                  r_n: Zonotope, report: dict[str, Any]) -> tuple[Polytope, FloatArray]:
    """The terminal set (5.21), the maximal RPI set of the vertex closed loops under W inside E and
    {K_j e in U}, and its tightening Omega - R_N; (Omega, the tightened right-hand sides)."""
    c_rows = input_rows(b)
    omega0 = Polytope.box(-params.e_box, params.e_box)
    for kj in k_v:
        omega0 = omega0.intersect(Polytope(np.vstack([c_rows @ kj, -(c_rows @ kj)]),
                                           np.concatenate([np.full(2, u_hi), np.full(2, -u_lo)])))
    rpi = maximal_rpi(omega0, closed, Zonotope.box(params.w_box), max_iter=params.rpi_max_iter)
    report["terminal_set"] = {"iterations": rpi.iterations, "converged": rpi.converged, "empty": rpi.empty,
                              "facets": rpi.omega.n_facets, "facets_per_iteration": list(rpi.facets_per_iteration)}
    if rpi.empty:
        report["status"] = "terminal_set_empty"
        raise TubeDesignError("the terminal set (5.21) is empty: W is too large for the vertex closed loops inside E and U",
                              report)
    if not rpi.converged:
        report["status"] = "terminal_set_not_converged"
        raise TubeDesignError(f"the pre-set iteration (5.21) did not converge in {rpi.iterations} iterations "
                              "(raise rpi_max_iter or shrink W)", report)
    omega = rpi.omega
    hv_tight = omega.h_vec - r_n.support(omega.h_mat)
    centre, radius = Polytope(omega.h_mat, hv_tight).chebyshev()
    report["terminal_set"]["omega_minus_R_N_inradius"] = radius
    report["terminal_set"]["extent"] = [omega.maximize(np.eye(3)[i]) for i in range(3)]
    if radius <= 0:
        report["status"] = "terminal_set_too_small"
        raise TubeDesignError("Omega - R_N is empty: the terminal constraint of (5.22) cannot be met", report)
    return omega, hv_tight


def _stop_mode(params: MpcParams, b: float, v_max: float, report: dict[str, Any]) -> tuple[FloatArray, FloatArray]:
    """The terminal stopping mode's gain and certified entry box (zeros without the mode)."""
    stop_k, stop_entry = np.zeros((2, 3)), np.zeros(3)
    if params.stop_steps > 0:
        sg = stop_gains(params, b)
        stop = stop_certificate(params, sg, b, v_max)
        stop_k, stop_entry = sg["K_n"], np.array(stop["entry_half_widths"])
        report["stop_mode"] = stop
        if not stop["certified"]:
            report["status"] = "stop_mode_uncertified"
            raise TubeDesignError(f"the stopping mode's finite tube over {params.stop_steps} steps leaves E or U from any "
                                  f"entry set (alpha {stop['alpha']:.3g}): reduce W or stop_steps", report)
    return stop_k, stop_entry


def design_tube_mpc(params: MpcParams, robot: RobotParams) -> TubeDesign:
    """The whole offline design; :class:`TubeDesignError` with the partial report on failure."""
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    b, v_max, n = robot.b, robot.v_max, params.horizon
    bd = b_matrix(params.ts)
    report: dict[str, Any] = {"status": "running", "N": n, "W_half_widths": {"w_x_m": params.w_box[0], "w_y_m": params.w_box[1],
                                                                          "w_theta_deg": params.w_max[2]}}
    t0 = time.perf_counter()
    gains = local_gains(params, b)
    timings["gains_s"] = time.perf_counter() - t0
    report["spectral_radius"] = {"A_cl_n": float(max(abs(np.linalg.eigvals(gains["Acl_n"]))))}
    # reachable sets and tightenings (exact by support functions)
    t0 = time.perf_counter()
    sets, e_tight, u_tight, u_lo, u_hi = _tightenings(params, gains, b, v_max, report)
    timings["reachable_and_tightening_s"] = time.perf_counter() - t0
    # terminal cost (LMI on the A_v vertices) and terminal set (5.21)
    t0 = time.perf_counter()
    a_v, p_term, k_v = _terminal_cost(params, b, report)
    timings["terminal_lmi_s"] = time.perf_counter() - t0
    closed = [a_v[j] + bd @ k_v[j] for j in range(len(a_v))]
    t0 = time.perf_counter()
    omega, hv_tight = _terminal_set(params, b, closed, k_v, u_lo, u_hi, sets[n], report)
    timings["terminal_set_s"] = time.perf_counter() - t0
    stop_k, stop_entry = _stop_mode(params, b, v_max, report)
    timings["total_s"] = time.perf_counter() - t_all
    report["timings"] = timings
    report["status"] = "ok"
    return TubeDesign(params=params, b=b, v_max=v_max, gains=gains, r_gen=tuple(r.g for r in sets), e_tight=e_tight,
                      u_tight=u_tight, terminal_h=omega.h_mat, terminal_hv=omega.h_vec, terminal_hv_tight=hv_tight,
                      p_terminal=p_term, k_vertices=k_v, a_vertices=a_v, report=report, stop_gain=stop_k,
                      stop_entry=stop_entry)


def with_period(params: MpcParams, ts: float) -> MpcParams:
    return replace(params, ts=ts)


__all__ = ["FORMULATION_VERSION", "MpcParams", "TubeDesign", "TubeDesignError", "design_tube_mpc", "input_bounds",
           "input_rows", "lag_weights", "local_gains", "response_of", "reachable_sets", "stop_certificate", "stop_gains", "terminal_lmi", "vertex_matrices"]
