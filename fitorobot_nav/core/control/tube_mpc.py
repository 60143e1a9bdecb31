"""Online step of the robust tube-based MPC (5.22), Section 5.3.4.

Per control period:

1. the nominal state is reset to the measured error, e_bar(k) = e(k) (R_k = {0}; notes,
   Chapter 5); the planned reference over the horizon (``ControllerContext.preview``,
   at the intervals' midpoints) gives A_v(k+i) (2.29) and the input bounds (2.33);
2. the QP (5.22) in the sparse form (inputs and states as variables), set up ONCE in OSQP
   with a fixed sparsity pattern; each step updates the A_v entries and the bounds in
   place and warm-starts from the shifted previous solution; tolerances ``solver_eps``
   (1e-6) with polishing, far below the smallest tightening margin;
3. a defensive chain: OSQP warm -> OSQP cold -> a second solver (Clarabel or PIQP) ->
   the shifted previous solution -> the terminal (LMI) gain K(A_v) e; every fallback is
   counted and named in the status; the output is never NaN;
4. u(k) = g*_0 mapped to track speeds by (2.24)-(2.25) with the current slip estimate;
5. a certificate in the diagnostics: input margin in U, state margins in E - R_i,
   terminal margin in Omega - R_N, the one-step mismatch e(k) - e_bar_1(k-1) in R_1 = W,
   solver status, iterations and solve time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from fitorobot_nav.core.control.base import (
    ControllerContext,
    ControlOutput,
    ReferencePreview,
    ReferenceState,
    SlipEstimate,
    saturate_tracks,
)
from fitorobot_nav.core.control.registry import ControllerConfig, Preparer
from fitorobot_nav.core.control.tube_design import (
    FORMULATION_VERSION,
    MpcParams,
    TubeDesign,
    b_matrix,
    design_tube_mpc,
    input_bounds,
    input_rows,
    lag_weights,
)
from fitorobot_nav.core.models import nominal_error_matrix
from fitorobot_nav.core.planning import Trajectory
from fitorobot_nav.params import ConfigError, to_mapping

FloatArray = NDArray[np.float64]

FALLBACKS = ("osqp", "osqp_cold", "second_solver", "shifted", "terminal_gain")
INF = 1e30


@dataclass
class QpData:
    """The QP (5.22) as 0.5 z'Pz s.t. lb <= A z <= u, z = [g_0..g_{N-1}, x_1..x_N]."""

    p: sp.csc_matrix
    a: sp.csc_matrix
    lb: FloatArray
    u: FloatArray
    n: int
    a_idx: FloatArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # data indices of A_v entries

    def gi(self, i: int) -> int:
        return 2 * i

    def xi(self, i: int) -> int:  # i = 1..N
        return 2 * self.n + 3 * (i - 1)


def a_v_entries(v_ref: FloatArray, nominal_slip: tuple[float, float], ts: float, b: float) -> FloatArray:
    """(N, 3): the varying entries (0,1), (1,0), (1,2) of A_v (2.29) for each step."""
    w = ((1 - nominal_slip[0]) * v_ref[:, 0] - (1 - nominal_slip[1]) * v_ref[:, 1]) / b
    return np.stack([ts * w, -ts * w, ts * 0.5 * (v_ref[:, 0] + v_ref[:, 1])], axis=1)


@dataclass
class _Triplets:
    """COO entries of the constraint matrix under construction."""

    rows: list[int] = field(default_factory=list)
    cols: list[int] = field(default_factory=list)
    vals: list[float] = field(default_factory=list)

    def put(self, rr: int, cc: int, v: float) -> None:
        self.rows.append(rr)
        self.cols.append(cc)
        self.vals.append(v)


def _dynamics_rows(design: TubeDesign, qd: QpData, t: _Triplets) -> tuple[int, list[tuple[int, int]]]:
    """x_{i+1} - A_i x_i - B sum_m w_m g_{i-m} = A_0 e0 + B o_0 (i = 0), B o_i (i > 0): the closed track
    loops apply each interval's command with their step response (track_response; lag_weights).
    Returns the row count and the (row, col) of the varying A_v entries (placeholders)."""
    prm = design.params
    bd = b_matrix(prm.ts)
    wts = lag_weights(prm.track_response, prm.track_response_omega)
    varying: list[tuple[int, int]] = []
    row = 0
    for i in range(qd.n):
        for a in range(3):
            t.put(row + a, qd.xi(i + 1) + a, 1.0)
            for c in range(2):
                if bd[a, c] != 0:
                    for m, wm in enumerate(wts[:, c]):
                        if i - m >= 0 and wm != 0.0:
                            t.put(row + a, qd.gi(i - m) + c, -wm * bd[a, c])
        if i > 0:
            for a in range(3):
                t.put(row + a, qd.xi(i) + a, -1.0)  # -I part of -A_i
            for (a, c) in ((0, 1), (1, 0), (1, 2)):
                t.put(row + a, qd.xi(i) + c, 1.0)  # placeholder for -A_i[a, c]
                varying.append((row + a, qd.xi(i) + c))
        row += 3
    return row, varying


def _constraint_rows(design: TubeDesign, qd: QpData, t: _Triplets, row: int) -> int:
    """The rows of E - R_i (5.19), U_i (5.20) and Omega - R_N after the dynamics; the next row."""
    n = qd.n
    for i in range(1, n + 1):  # E - R_i (5.19)
        for a in range(3):
            t.put(row + a, qd.xi(i) + a, 1.0)
        row += 3
    c_rows = input_rows(design.b)
    for i in range(n):  # U_i (5.20): C_j g_i
        for j in range(2):
            for c in range(2):
                t.put(row + j, qd.gi(i) + c, c_rows[j, c])
        row += 2
    hmat = design.terminal_h
    for k in range(hmat.shape[0]):  # Omega - R_N
        for c in range(3):
            if hmat[k, c] != 0:
                t.put(row + k, qd.xi(n) + c, hmat[k, c])
    return row + int(hmat.shape[0])


def _data_positions(a_mat: sp.csc_matrix, entries: list[tuple[int, int]]) -> FloatArray:
    """Indices into a_mat.data of the given (row, col) entries (a_mat with sorted indices)."""
    idx = []
    for rr, cc in entries:
        start, end = a_mat.indptr[cc], a_mat.indptr[cc + 1]
        pos = start + int(np.searchsorted(a_mat.indices[start:end], rr))
        assert a_mat.indices[pos] == rr
        idx.append(pos)
    return np.array(idx, dtype=np.int64)


def build_qp(design: TubeDesign) -> QpData:
    """Sparsity pattern and constant data of (5.22); the A_v entries hold placeholders."""
    prm = design.params
    n = prm.horizon
    nz = 5 * n
    q, r = np.diag(prm.q_m), np.diag(prm.r_m)
    blocks = [r] * n + [q] * (n - 1) + [design.p_terminal]
    p = sp.triu(sp.block_diag([2.0 * bk for bk in blocks], format="csc"), format="csc")
    qd = QpData(p=p, a=sp.csc_matrix((0, nz)), lb=np.zeros(0), u=np.zeros(0), n=n)
    t = _Triplets()
    n_dyn, varying = _dynamics_rows(design, qd, t)
    row = _constraint_rows(design, qd, t, n_dyn)
    a_mat = sp.csc_matrix((t.vals, (t.rows, t.cols)), shape=(row, nz))
    a_mat.sort_indices()
    lb = np.full(row, -INF)
    u = np.full(row, INF)
    lb[:n_dyn] = u[:n_dyn] = 0.0
    e_t = design.e_tight
    for i in range(1, n + 1):
        s = n_dyn + 3 * (i - 1)
        lb[s:s + 3], u[s:s + 3] = -e_t[i], e_t[i]
    u[row - design.terminal_h.shape[0]:] = design.terminal_hv_tight
    qd.a, qd.lb, qd.u, qd.a_idx = a_mat, lb, u, _data_positions(a_mat, varying)
    return qd


def body_input(v_ref: FloatArray, b: float) -> FloatArray:
    """(..., 2) track speeds -> (v, omega) of the body, the coordinates of u (2.13)-(2.14)."""
    v_ref = np.asarray(v_ref, dtype=float)
    return np.stack([0.5 * (v_ref[..., 0] + v_ref[..., 1]), (v_ref[..., 0] - v_ref[..., 1]) / b], axis=-1)


def lag_offsets(weights: FloatArray, r_body: FloatArray, past: FloatArray | None) -> FloatArray:
    """(N, 2) known part o_i of the applied input u~_i = sum_m w_m g_{i-m} + o_i (2.13)-(2.14):
    o_i = sum_{m <= i} w_m (R_i - R_{i-m}) + sum_{m > i} w_m (R_i - P_{i-m}), R the intervals' body
    references, P the commands issued before (``past[0]`` the last, body velocities with the slip
    they were issued with; None: at rest)."""
    n, mm = r_body.shape[0], len(weights)
    out = np.zeros((n, 2))
    for i in range(n):
        for m in range(mm):
            if i - m >= 0:
                out[i] += weights[m] * (r_body[i] - r_body[i - m])
            else:
                j = m - i - 1
                p = past[j] if past is not None and j < len(past) else np.zeros(2)
                out[i] += weights[m] * (r_body[i] - p)
    return out


def update_qp(qd: QpData, design: TubeDesign, e0: FloatArray, v_ref: FloatArray,
              past: FloatArray | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
    """New A values (varying entries), lb and u for the measured error and the planned references.

    ``v_ref``: (N, 2) reference track speeds at k..k+N-1. ``past``: (M, 2) the body velocities
    the controller commanded in the last M periods, latest first (None: the robot at rest)."""
    prm = design.params
    n = qd.n
    ent = a_v_entries(v_ref, prm.nominal_slip, prm.ts, design.b)
    ax = -ent[1:].ravel()  # -A_i[a, c] for i = 1..N-1 in (0,1), (1,0), (1,2) order
    a0 = np.eye(3)
    a0[0, 1], a0[1, 0], a0[1, 2] = ent[0]
    lb, u = qd.lb.copy(), qd.u.copy()
    rhs = a0 @ e0
    wts = lag_weights(prm.track_response, prm.track_response_omega)
    if len(wts) > 1:
        off = lag_offsets(wts, body_input(v_ref, design.b), past) @ b_matrix(prm.ts).T  # (N, 3)
        rhs = rhs + off[0]
        lb[3:3 * n] = u[3:3 * n] = off[1:].ravel()
    lb[0:3] = u[0:3] = rhs
    lo, hi = input_bounds(v_ref, design.v_max, prm.slip_range[1])  # (N, 2)
    s = 6 * n
    ut = design.u_tight[:n]
    lb[s:s + 2 * n] = (lo + ut).ravel()
    u[s:s + 2 * n] = (hi - ut).ravel()
    return ax, lb, u


def dense_problem(qd: QpData, ax: FloatArray, lb: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Full P (symmetric) and A with the current A_v entries (fallback solvers, tests)."""
    a = qd.a.copy()
    a.data[qd.a_idx] = ax
    p = qd.p.toarray()
    p = p + np.triu(p, 1).T
    return p, a.toarray()


def solve_clarabel(p: FloatArray, a: FloatArray, lb: FloatArray, u: FloatArray) -> tuple[FloatArray | None, str]:
    import clarabel

    eq = np.isclose(lb, u) & (np.abs(lb) < INF / 2)
    up = (~eq) & (u < INF / 2)
    lo = (~eq) & (lb > -INF / 2)
    a_c = np.vstack([a[eq], a[up], -a[lo]])
    b_c = np.concatenate([u[eq], u[up], -lb[lo]])
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + lo.sum()))]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(p), format="csc"), np.zeros(p.shape[0]),
                                    sp.csc_matrix(a_c), b_c, cones, settings)
    sol = solver.solve()
    status = str(sol.status)
    if "Solved" in status and "Almost" not in status:
        return np.asarray(sol.x), status
    return None, status


def solve_piqp(p: FloatArray, a: FloatArray, lb: FloatArray, u: FloatArray) -> tuple[FloatArray | None, str]:
    import piqp

    eq = np.isclose(lb, u) & (np.abs(lb) < INF / 2)
    ineq = ~eq
    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    g = np.vstack([a[ineq], -a[ineq]])
    h = np.concatenate([np.minimum(u[ineq], 1e10), np.minimum(-lb[ineq], 1e10)])
    solver.setup(p, np.zeros(p.shape[0]), a[eq], u[eq], g, h)
    status = solver.solve()
    if status == piqp.PIQP_SOLVED:
        return np.asarray(solver.result.x), str(status)
    return None, str(status)


@dataclass(frozen=True)
class QpProblem:
    """One step's QP (5.22): the A_v entries and bounds over the fixed sparsity of
    :class:`QpData`, and the warm start (the shifted previous solution, or None)."""

    qd: QpData
    ax: FloatArray
    lb: FloatArray
    u: FloatArray
    warm: FloatArray | None = None

    def dense(self) -> tuple[FloatArray, FloatArray]:
        return dense_problem(self.qd, self.ax, self.lb, self.u)


@dataclass(frozen=True)
class QpResult:
    z: FloatArray | None  # None: no certified solution
    status: str
    iterations: int = 0


class QpSolver(Protocol):
    """One level of the defensive chain: a QP solver that answers or says it could not."""

    name: str

    def __call__(self, problem: QpProblem) -> QpResult: ...


#: the second solver of the chain (``mpc_controller.fallback_solver``) -> its module and function
SECOND_SOLVERS: Mapping[str, tuple[str, Callable[..., tuple[FloatArray | None, str]]]] = {
    "clarabel": ("clarabel", solve_clarabel), "piqp": ("piqp", solve_piqp)}


def second_solver_available(name: str) -> str | None:
    """None if ``name`` can run here, else why not (an unknown name, a missing package)."""
    import importlib.util

    if name not in SECOND_SOLVERS:
        return f"unknown second solver {name!r} (allowed: {', '.join(SECOND_SOLVERS)})"
    module = SECOND_SOLVERS[name][0]
    if importlib.util.find_spec(module) is None:
        return (f"second solver {name!r} is not installed (no module {module}; it is not a dependency: "
                f"pip install {module}, or use fallback_solver: clarabel)")
    return None


class DenseSecondSolver:
    """Clarabel or PIQP on the dense form of the QP. A solver that fails numerically
    (ValueError, RuntimeError, ArithmeticError) is a failed level; a missing package was
    refused at start-up (:func:`second_solver_available`)."""

    def __init__(self, name: str) -> None:
        why = second_solver_available(name)
        if why is not None:
            raise ConfigError(f"mpc_controller.fallback_solver: {why}")
        self.name = name
        self._fn = SECOND_SOLVERS[name][1]

    def __call__(self, problem: QpProblem) -> QpResult:
        p, a = problem.dense()
        try:
            z, status = self._fn(p, a, problem.lb, problem.u)
        except (ValueError, RuntimeError, ArithmeticError) as exc:  # the chain goes on
            return QpResult(None, f"{self.name} error: {exc}")
        return QpResult(z, status)


def osqp_interrupt_flag(solver: Any) -> Callable[[], bool] | None:
    """OSQP's own Ctrl-C flag, ``osqp_is_interrupted()`` of its C library, or None if the
    solver's extension does not export it.

    For the length of each solve OSQP replaces the SIGINT handler with one that only sets this
    flag (cleared when the next solve starts), and it reads the flag between iterations only:
    a Ctrl-C that lands in the solution polishing is swallowed and the solve reports success.
    Read right after the solve, the flag still shows it. (``ctypes.CDLL`` of the loaded
    extension returns the same library, hence the same flag.)"""
    import ctypes

    path = getattr(getattr(solver, "ext", None), "__file__", None)
    if not path:
        return None
    try:
        fn = ctypes.CDLL(path).osqp_is_interrupted
    except (OSError, AttributeError):
        return None
    fn.restype, fn.argtypes = ctypes.c_int, []
    return lambda: bool(fn())


class _Osqp:
    """OSQP, set up once by the controller: warm-started from the shifted previous solution,
    or cold (zero primal and dual)."""

    def __init__(self, ctrl: TubeMpcController, warm: bool) -> None:
        self.ctrl, self.warm = ctrl, warm
        self.name = "osqp" if warm else "osqp_cold"

    def __call__(self, problem: QpProblem) -> QpResult:
        z, status, iters = self.ctrl._solve_osqp(problem.ax, problem.lb, problem.u,
                                                 problem.warm if self.warm else None)
        return QpResult(z, status, iters)


def sidak_z(confidence: float) -> float:
    """z of a 3-component box at joint level ``confidence``: Phi^-1((1 + p^(1/3)) / 2) (the box of
    independent components; kept for comparison, the controller uses :func:`chi2_radius`)."""
    from statistics import NormalDist

    return float(NormalDist().inv_cdf(0.5 * (1.0 + confidence ** (1.0 / 3.0))))


def chi2_radius(confidence: float, dof: int = 3) -> float:
    """r with P(chi^2_dof <= r^2) = ``confidence``: the ellipsoid {d' Sigma^-1 d <= r^2} holds a
    Gaussian error of covariance Sigma with exactly that probability (dof 3: e_x, e_y, e_theta)."""
    from scipy.stats import chi2

    return float(math.sqrt(chi2.ppf(confidence, dof)))


def localisation_cov(cov_xy: FloatArray, var_yaw: float, heading: float) -> tuple[float, float, float, float]:
    """The filter's pose covariance in the error frame of (2.9), e = R(theta) (p_ref - p):
    (var e_x, var e_y, cov(e_x, e_y), var e_theta); the position block rotated, the heading apart."""
    c, s_ = math.cos(heading), math.sin(heading)
    sxx, sxy, syy = float(cov_xy[0][0]), 0.5 * (float(cov_xy[0][1]) + float(cov_xy[1][0])), float(cov_xy[1][1])
    # R Sigma R', R = [[c, s], [-s, c]] (scalars: this runs every step)
    vx = c * c * sxx + 2.0 * c * s_ * sxy + s_ * s_ * syy
    vy = s_ * s_ * sxx - 2.0 * c * s_ * sxy + c * c * syy
    cxy = c * s_ * (syy - sxx) + (c * c - s_ * s_) * sxy
    return max(vx, 0.0), max(vy, 0.0), cxy, max(float(var_yaw), 0.0)


def localisation_box(cov_xy: FloatArray, var_yaw: float, heading: float, confidence: float,
                     z: float | None = None) -> FloatArray:
    """Half-widths (e_x, e_y, e_theta) of the box L bounding the localisation set of the error frame
    of (2.9): the ellipsoid {d' Sigma^-1 d <= r^2}, Sigma = :func:`localisation_cov` (the filter's
    position block and heading variance), r = :func:`chi2_radius` (3 dof), which holds a Gaussian
    error with exactly ``confidence`` when the covariance is consistent. Its bounding box, r sigma_i
    per component, is what the tightening E - R_i - L needs (the ellipsoid's support along each axis)."""
    if z is None:
        z = chi2_radius(confidence)
    vx, vy, _, vt = localisation_cov(cov_xy, var_yaw, heading)
    return np.array([z * math.sqrt(vx), z * math.sqrt(vy), z * math.sqrt(vt)])


@dataclass(frozen=True)
class _Mode:
    """The period's mode and its range flags (TubeMpcController._mode)."""

    stop: bool
    entering: bool
    stop_long: bool
    speed_out: bool
    horizon_out: bool


class StopMode:
    """The terminal stopping mode (docs/mpc.md): u = K_s e (:func:`tube_design.stop_gains`) while the
    period's reference is below the MPC's speed box; certified by the finite tube of
    :func:`tube_design.stop_certificate` for entries inside alpha E."""

    def __init__(self, design: TubeDesign) -> None:
        self.design = design
        self.k = np.asarray(design.stop_gain, dtype=float)
        self.entry = np.asarray(design.stop_entry, dtype=float)
        self.weights = lag_weights(design.params.track_response, design.params.track_response_omega)

    def step(self, e: FloatArray, v_ref0: FloatArray, past: FloatArray, entering: bool
             ) -> tuple[FloatArray, FloatArray, float | None]:
        """(u, the predicted next error x_1, the entry margin min(alpha E - |e|) when entering)."""
        prm = self.design.params
        # at rest the hold: zero track speeds (u = the reference's own body input, 0); moving, K_s e
        rest = bool(np.all(np.abs(np.asarray(v_ref0, dtype=float)) <= 1e-9))
        u = np.zeros(2) if rest else self.k @ e
        a0 = nominal_error_matrix((float(v_ref0[0]), float(v_ref0[1])), prm.nominal_slip, prm.ts, self.design.b)
        vr = np.asarray(v_ref0, dtype=float).reshape(1, 2)
        applied = self.weights[0] * u + lag_offsets(self.weights, body_input(vr, self.design.b), past)[0]
        x1 = a0 @ e + b_matrix(prm.ts) @ applied
        entry = float(np.min(self.entry - np.abs(e))) if entering else None
        return u, x1, entry


class TubeMpcController:
    """Robust tube MPC (5.22) with an OSQP set up once, warm-started, and a fallback chain."""

    name = "mpc"

    def __init__(self, design: TubeDesign, preview: ReferencePreview | None = None,
                 lmi_gain: Any = None) -> None:
        import osqp

        self.design = design
        self.prm = design.params
        self.preview = preview
        self.n = self.prm.horizon
        self.qp = build_qp(design)
        self._osqp = osqp.OSQP()
        self._settings = dict(verbose=False, eps_abs=self.prm.solver_eps, eps_rel=self.prm.solver_eps,
                              eps_prim_inf=1e-9, eps_dual_inf=1e-9, polishing=True, warm_starting=True,
                              max_iter=self.prm.solver_max_iter, adaptive_rho=True, polish_refine_iter=5,
                              # measured on the circle (bench): no scaling, frequent checks and rho updates
                              # take the warm-started solve from ~125 to ~30 iterations at eps 1e-6
                              scaling=0, check_termination=5, adaptive_rho_interval=10)
        ax0, l0, u0 = update_qp(self.qp, design, np.zeros(3), np.tile(np.mean(self.prm.v_ref_range), (self.n, 2)))
        a = self.qp.a.copy()
        a.data[self.qp.a_idx] = ax0
        self._osqp.setup(P=self.qp.p, q=np.zeros(5 * self.n), A=a, l=l0, u=u0, **self._settings)
        self._interrupted = osqp_interrupt_flag(self._osqp)
        self._c_rows = input_rows(design.b)
        self._w_box = design.params.w_box
        self._w_rest_box = design.params.w_rest_box
        self._w_stop_box = design.params.w_stop_box
        self._z = chi2_radius(self.prm.w_loc_confidence)
        self._e_tight_min = np.min(design.e_tight[1:], axis=0)  # the smallest E - R_i half-widths, i = 1..N
        # the chain's solver levels, in order (tests replace one to force the next)
        self.solvers: list[QpSolver] = [_Osqp(self, warm=True), _Osqp(self, warm=False),
                                        DenseSecondSolver(self.prm.fallback_solver)]
        self.counters: dict[str, int] = {k: 0 for k in FALLBACKS}
        self.counters["mismatch_outside_W"] = 0
        self._stop = StopMode(design) if self.prm.stop_steps > 0 else None
        self.reset()

    def reset(self) -> None:
        self._prev_z: FloatArray | None = None
        self._prev_x1: FloatArray | None = None
        self._last_slip = tuple(self.prm.nominal_slip)
        # the body velocities this controller commanded (latest first), for the track loops'
        # response in the prediction (track_response); the robot starts at rest
        self._past = np.zeros((max(len(self.prm.track_response), len(self.prm.track_response_omega), 1), 2))
        self._was_stop = False
        self._loc_box: FloatArray | None = None
        self._loc_cov: tuple[float, float, float, float] | None = None
        self._loc_too_large = False
        self._prev_rest = False
        self._prev_stop = False
        self._stop_count = 0

    # ------------------------------------------------------------------ pieces

    def horizon_references(self, reference: ReferenceState) -> FloatArray:
        """(N, 2) reference track speeds of the intervals [k+i, k+i+1), i = 0..N-1, taken at
        their midpoints t + (i + 1/2) Ts from the plan's preview (held when there is none).

        The Euler model (2.26) integrates the reference over the interval; the midpoint is
        exact for the planner's acceleration ramps, where the value at t_k is off by Ts a / 2."""
        if self.preview is None:
            return np.tile((reference.v_r, reference.v_l), (self.n, 1))
        fut = self.preview(reference.t - 0.5 * self.prm.ts, self.n, self.prm.ts)
        return np.array([(s.v_r, s.v_l) for s in fut])

    def _solve_osqp(self, ax: FloatArray, lb: FloatArray, u: FloatArray, warm: FloatArray | None) -> tuple[FloatArray | None, str, int]:
        self._osqp.update(Ax=ax, Ax_idx=self.qp.a_idx, l=lb, u=u)
        if warm is not None:
            self._osqp.warm_start(x=warm)
        else:
            self._osqp.warm_start(x=np.zeros(5 * self.n), y=np.zeros(self.qp.lb.size))
        res = self._osqp.solve(raise_error=False)
        if "interrupt" in str(res.info.status).lower() or (self._interrupted is not None and self._interrupted()):
            # OSQP takes SIGINT during a solve (see osqp_interrupt_flag); the user's Ctrl-C must
            # still stop the run, also when it landed after OSQP's last look at it
            raise KeyboardInterrupt
        ok = res.info.status_val == 1 and res.x is not None and bool(np.all(np.isfinite(res.x)))
        return (np.asarray(res.x, dtype=float) if ok else None), str(res.info.status), int(res.info.iter)

    def set_localisation_covariance(self, cov_xy: FloatArray, var_yaw: float, heading: float) -> None:
        """The fused filter's pose covariance for this step (w_online; the controller node feeds
        it from /odom): the box L_k of :func:`localisation_box`; non-finite or absent: none."""
        if not self.prm.w_online:
            self._loc_box = None
            return
        cov = localisation_cov(cov_xy, var_yaw, heading)
        box = np.array([self._z * math.sqrt(cov[0]), self._z * math.sqrt(cov[1]), self._z * math.sqrt(cov[3])])
        ok = math.isfinite(box[0] + box[1] + box[2] + cov[2])
        self._loc_box = box if ok else None
        self._loc_cov = cov if ok else None

    def _tighten_for_localisation(self, lb: FloatArray, u: FloatArray) -> None:
        """E - R_i - L_k on x_1..x_N (bounds only, in place): the true error is the measured one
        minus the localisation error, in L_k at the stated level. Omega - R_N is not tightened: it
        is the measured error's invariant set (W robust), and x_N's state rows already keep
        x_N + R_N + L_k inside E."""
        box = self._loc_box
        self._loc_too_large = False
        if box is None:
            return
        if bool(np.any(box >= self._e_tight_min)):
            # L_k does not fit in E - R_i: the tightened set would be empty (OSQP rejects l > u). The
            # step keeps the measured error's robust certificate and says the localisation part is void
            self._loc_too_large = True
            return
        n = self.n
        s = 3 * n  # the state rows follow the dynamics rows
        lb[s:s + 3 * n].reshape(n, 3)[:] += box
        u[s:s + 3 * n].reshape(n, 3)[:] -= box

    def solve(self, e0: FloatArray, v_ref: FloatArray, past: FloatArray | None = None
              ) -> tuple[FloatArray | None, str, dict[str, float]]:
        """The QP through the solver levels of the chain (OSQP warm, OSQP cold, the second
        solver); returns (z or None, the level that answered or the last status, info).
        Counters: ``osqp`` the warm solves that answered, the later levels each attempt."""
        ax, lb, u = update_qp(self.qp, self.design, e0, v_ref, past)
        self._tighten_for_localisation(lb, u)
        warm = self._shift(self._prev_z) if self._prev_z is not None else None
        problem = QpProblem(self.qp, ax, lb, u, warm)
        t0 = time.perf_counter()
        iters = 0
        status = "not solved"
        for level, solver in zip(FALLBACKS, self.solvers):
            if level != "osqp":
                self.counters[level] += 1
            res = solver(problem)
            iters += res.iterations
            status = res.status
            if res.z is not None and np.all(np.isfinite(res.z)):
                if level == "osqp":
                    self.counters["osqp"] += 1
                info = {"qp_iterations": float(iters), "qp_solve_ms": 1000.0 * (time.perf_counter() - t0)}
                return np.asarray(res.z, dtype=float), level, info
        return None, status, {"qp_iterations": float(iters), "qp_solve_ms": 1000.0 * (time.perf_counter() - t0)}

    def _shift(self, z: FloatArray) -> FloatArray:
        """Shifted previous solution: g_1..g_{N-1}, K x_N; x_2..x_N, (A + B K) x_N (approx.)."""
        n = self.n
        g = z[:2 * n].reshape(n, 2)
        x = z[2 * n:].reshape(n, 3)
        k = self.design.k_vertices.mean(axis=0)
        a = self.design.a_vertices.mean(axis=0)
        g_last = k @ x[-1]
        x_last = (a + b_matrix(self.prm.ts) @ k) @ x[-1]
        return np.concatenate([g[1:].ravel(), g_last, x[1:].ravel(), x_last])

    # ------------------------------------------------------------------ step

    def step(self, error: np.ndarray, reference: ReferenceState, slip: SlipEstimate) -> ControlOutput:
        e = np.asarray(error, dtype=float)
        if not np.all(np.isfinite(e)):
            return ControlOutput(0.0, 0.0, status="non_finite_error_stopped", diagnostics={"fallback_level": 5.0})
        if slip.valid and math.isfinite(slip.i_r) and math.isfinite(slip.i_l):
            self._last_slip = (slip.i_r, slip.i_l)
        v_ref = self.horizon_references(reference)
        m = self._mode(v_ref)
        # signed slips (negative = skid) outside the certified slip_range are clipped to it below
        lo_i, hi_i = self.prm.slip_range
        slip_out = any(i < lo_i - 1e-9 or i > hi_i + 1e-9 for i in self._last_slip)
        ir = min(max(self._last_slip[0], lo_i), hi_i)
        il = min(max(self._last_slip[1], lo_i), hi_i)
        flags: list[str] = []
        diag: dict[str, float] = {}
        u, x, x1, level, info = self._act(e, v_ref, m, diag, flags)
        if level not in ("osqp", "stop"):
            flags.append(level)
        if not np.all(np.isfinite(u)):
            u = np.zeros(2)
            flags.append("non_finite_input_zeroed")
        diag.update(info)
        self._certificate_diagnostics(e, u, x, v_ref, diag, flags)
        self._prev_x1 = x1 if m.stop else (None if x is None else x[0].copy())
        self._prev_rest = bool(m.stop and diag.get("at_rest", 0.0) > 0.5)
        self._prev_stop = bool(m.stop)
        for key in ("input", "state", "terminal"):  # the summary keeps maxima: a violation's size
            diag[f"violation_{key}"] = max(0.0, -diag.get(f"margin_{key}", 0.0))
        diag["violation_mismatch"] = max(0.0, -diag.get("mismatch_margin", 0.0))
        diag["w_coverage"] = float(self.prm.w_coverage)  # 1: W is a bound; p < 1: a coverage level
        diag["fallback_level"] = float(FALLBACKS.index(level)) if level in FALLBACKS else (0.0 if m.stop else 5.0)
        diag["terminal_cost"] = float(e @ self.design.p_terminal @ e)
        v_r_s, v_l_s, saturated = self._tracks(u, v_ref, ir, il, diag)
        clipped = m.speed_out or slip_out
        diag["params_clipped"] = 1.0 if clipped else 0.0
        diag["speed_clipped"] = 1.0 if m.speed_out else 0.0
        diag["horizon_speed_clipped"] = 1.0 if m.horizon_out and not m.stop else 0.0
        diag["slip_clipped"] = 1.0 if slip_out else 0.0
        if saturated:
            flags.append("saturated")
        if clipped:
            flags.append("params_clipped")
        detail = {}
        if x is not None:
            detail = {f"x{i + 1}_{c}": float(x[i, j]) for i in (0, self.n - 1) for j, c in enumerate("xyt")}
        return ControlOutput(v_r=v_r_s, v_l=v_l_s, saturated=saturated, status="+".join(flags) or "ok",
                             diagnostics=diag, detail=detail)

    def _mode(self, v_ref: FloatArray) -> _Mode:
        """The period's mode from its own reference: inside the MPC's box the QP (5.22); below it
        (the start and the final stop, down to rest) the stopping mode with its finite tube."""
        lo_v, hi_v = self.prm.v_ref_range
        stop = self._stop is not None and bool(np.any(v_ref[0] < lo_v - 1e-9)) and bool(np.all(v_ref[0] <= hi_v + 1e-9))
        # later intervals below the box (the stop ahead) enter the QP at the box's edge: the
        # nominal plan only; the step's certificate (R_1 = W) concerns the first interval
        horizon_out = bool(np.any(v_ref[1:] < lo_v - 1e-9) or np.any(v_ref[1:] > hi_v + 1e-9))
        speed_out = bool(np.any(v_ref[0] > hi_v + 1e-9)) or (not stop and bool(np.any(v_ref[0] < lo_v - 1e-9)))
        stop_long = False
        entering = stop and not self._was_stop
        if stop:
            # the finite tube counts the moving periods of the stop; at rest (the hold u = 0, v^rf = 0:
            # e(k+1) = e(k) in (2.28), the robot still) the true error and the input stay put for any
            # duration, so rest periods do not use up the tube (docs/mpc.md)
            moving = bool(np.any(np.abs(v_ref[0]) > 1e-9))
            self._stop_count = (self._stop_count if self._was_stop else 0) + int(moving)
            stop_long = self._stop_count > self.prm.stop_steps
            speed_out = speed_out or stop_long
        self._was_stop = stop
        return _Mode(stop=stop, entering=entering, stop_long=stop_long, speed_out=speed_out, horizon_out=horizon_out)

    def _act(self, e: FloatArray, v_ref: FloatArray, m: _Mode, diag: dict[str, float], flags: list[str]
             ) -> tuple[FloatArray, FloatArray | None, FloatArray | None, str, dict[str, float]]:
        """(u, the QP's predicted states or None, the stopping mode's x_1 or None, the level, the
        solver's info): the stopping mode, or the QP with its fallback chain."""
        lo_v, hi_v = self.prm.v_ref_range
        if m.stop:
            assert self._stop is not None
            u, x1, entry = self._stop.step(e, v_ref[0], self._past, m.entering)
            rest = bool(np.all(np.abs(v_ref[0]) <= 1e-9))
            diag["at_rest"] = 1.0 if rest else 0.0
            diag["stop_mode"] = 1.0
            diag["stop_steps"] = float(self._stop_count)
            if entry is not None:
                diag["margin_stop_entry"] = entry
                if entry < -1e-9:
                    flags.append("stop_entry_outside")
            if m.stop_long:
                flags.append("stop_longer_than_certified")
            return u, None, x1, "stop", {"qp_iterations": 0.0, "qp_solve_ms": 0.0}
        z, level, info = self.solve(e, np.clip(v_ref, lo_v, hi_v), self._past)
        x: FloatArray | None
        if z is not None:
            u = z[0:2].copy()
            x = z[2 * self.n:].reshape(self.n, 3)
            self._prev_z = z
        elif self._prev_z is not None:
            self.counters["shifted"] += 1
            level = "shifted"
            z = self._shift(self._prev_z)
            self._prev_z = z
            u = z[0:2].copy()
            x = z[2 * self.n:].reshape(self.n, 3)
        else:
            self.counters["terminal_gain"] += 1
            level = "terminal_gain"
            u = self.design.vertex_gain(np.clip(v_ref[0], lo_v, hi_v)) @ e
            x = None
            self._prev_z = None
        return u, x, None, level, info

    def _certificate_diagnostics(self, e: FloatArray, u: FloatArray, x: FloatArray | None, v_ref: FloatArray,
                                 diag: dict[str, float], flags: list[str]) -> None:
        """The step's certificate: u in U, the prediction's margins, the localisation part, and the
        one-step mismatch against the W of the step that predicted it."""
        lo_u, hi_u = input_bounds(v_ref[0:1], self.design.v_max, self.prm.slip_range[1])
        cu = self._c_rows @ u
        diag["margin_input"] = float(min(np.min(hi_u[0] - cu), np.min(cu - lo_u[0])))
        if x is not None:
            lbox = self._loc_box if self._loc_box is not None and not self._loc_too_large else np.zeros(3)
            diag["margin_state"] = float(np.min(self.design.e_tight[1:] - lbox - np.abs(x)))
            diag["margin_terminal"] = float(np.min(self.design.terminal_hv_tight - self.design.terminal_h @ x[-1]))
        if self._loc_box is not None:  # the online localisation part (probabilistic at its level)
            for j, c in enumerate("xyt"):
                diag[f"loc_box_{c}"] = float(self._loc_box[j])
            diag["loc_confidence"] = float(self.prm.w_loc_confidence)
            if self._loc_cov is not None:  # the ellipsoid the box bounds (its coverage is the stated level)
                for key, v in zip(("loc_var_x", "loc_var_y", "loc_cov_xy", "loc_var_t"), self._loc_cov):
                    diag[key] = float(v)
                diag["loc_radius"] = float(self._z)
            if self._loc_too_large and x is not None:  # this step's QP went without L_k
                diag["loc_set_too_large"] = 1.0
                flags.append("localisation_set_too_large")
        if self._prev_x1 is None:
            return
        mis = e - self._prev_x1
        # the W of the step that predicted: the MPC's, the stopping mode's moving, or at rest
        w_chk = self._w_rest_box if self._prev_rest else (self._w_stop_box if self._prev_stop else self._w_box)
        diag["mismatch_from_rest"] = 1.0 if self._prev_rest else 0.0
        diag["mismatch_from_stop"] = 1.0 if self._prev_stop else 0.0
        mm = float(np.min(w_chk - np.abs(mis)))
        diag["mismatch_margin"] = mm
        # the residual itself, per component and relative to W (the summary names the worst)
        for j, c in enumerate("xyt"):
            diag[f"mismatch_{c}"] = float(mis[j])
            diag[f"mismatch_ratio_{c}"] = float(abs(mis[j]) / w_chk[j]) if w_chk[j] > 0 else 0.0
        if mm < -1e-9:  # float noise at W's boundary is not a violation
            self.counters["mismatch_outside_W"] += 1
            flags.append("mismatch_outside_W")

    def _tracks(self, u: FloatArray, v_ref: FloatArray, ir: float, il: float, diag: dict[str, float]
                ) -> tuple[float, float, bool]:
        """Track speeds (2.24)-(2.25) with the current signed slip estimate, clipped to the certified
        slip_range (the bound U of (2.33) holds only inside it); records the commanded body input."""
        half_b_u2 = 0.5 * self.design.b * float(u[1])
        # with the interval's reference (the one the model used): v^sl = v^rf - u_1 over the period
        v_r = (float(v_ref[0, 0]) - float(u[0]) - half_b_u2) / (1.0 - ir)
        v_l = (float(v_ref[0, 1]) - float(u[0]) + half_b_u2) / (1.0 - il)
        diag["u1"], diag["u2"] = float(u[0]), float(u[1])
        v_r_s, v_l_s, saturated = saturate_tracks(v_r, v_l, self.design.v_max)
        v_body = body_input(np.array([(1.0 - ir) * v_r_s, (1.0 - il) * v_l_s]), self.design.b)
        self._past = np.vstack([v_body, self._past[:-1]])
        diag["saturated"] = 1.0 if saturated else 0.0
        return v_r_s, v_l_s, saturated


# --------------------------------------------------------------------------- registry hooks


def _params(config: ControllerConfig) -> MpcParams:
    return config.params if isinstance(config.params, MpcParams) else MpcParams(ts=config.ts)


def _inputs(config: ControllerConfig, trajectory: Trajectory | None) -> Mapping[str, Any]:
    return {"formulation": FORMULATION_VERSION, "params": to_mapping(_params(config)), "b": config.robot.b,
            "v_max": config.robot.v_max}


def _build(config: ControllerConfig, trajectory: Trajectory | None) -> TubeDesign:
    return design_tube_mpc(_params(config), config.robot)


PREPARER: Preparer[TubeDesign] = Preparer(kind=FORMULATION_VERSION, inputs=_inputs, build=_build,
                                          dump=lambda d: d.to_json_dict(), load=TubeDesign.from_json_dict)


def make_mpc_controller(ctx: ControllerContext) -> TubeMpcController:
    opts = ctx.options or {}
    design = opts.get("artefact") or opts.get("design")
    if design is None:
        cfg = opts.get("config")
        design = _build(cfg if isinstance(cfg, ControllerConfig) else ControllerConfig(robot=ctx.robot, ts=ctx.ts), None)
    if not isinstance(design, TubeDesign):
        raise TypeError(f"options['artefact'] must be a TubeDesign, got {type(design).__name__}")
    if abs(design.params.ts - ctx.ts) > 1e-9:
        raise ValueError(f"tube design has Ts = {design.params.ts} s but the controller runs at {ctx.ts} s")
    return TubeMpcController(design, ctx.preview)


__all__ = ["FALLBACKS", "PREPARER", "SECOND_SOLVERS", "DenseSecondSolver", "QpData", "QpProblem", "QpResult",
           "QpSolver", "TubeMpcController", "build_qp", "localisation_box", "localisation_cov", "chi2_radius", "sidak_z", "dense_problem", "make_mpc_controller",
           "second_solver_available", "solve_clarabel", "solve_piqp", "update_qp"]
