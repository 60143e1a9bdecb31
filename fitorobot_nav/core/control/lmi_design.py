"""Offline synthesis of the LMI-based slip-compensation controller (Section 4.3).

Problem (4.40): minimise mu over S = P^-1 > 0, mu and one Y_j = K_j S per vertex
gamma^j of the parameter box Gamma (Remark 3, 16 vertices), subject to

- (4.19)  stability / LQR-overbound LMI, one per vertex;
- (4.30)  right-track input LMI, one per vertex;
- (4.31)  left-track input LMI, one per vertex (with the corrected C_l^j, see below);
- (4.36)  state-box constraints f_i S f_i' <= (e_i^M)^2;
- (4.39)  performance region Psi inside the ellipsoid, one LMI per vertex of Psi.

The problem is solved once (offline) with cvxpy + Clarabel.  Only a certified
``optimal`` status is accepted; afterwards every LMI is re-assembled from the
numerical solution and its smallest eigenvalue is recorded.  When (4.40) is
infeasible, :func:`diagnose_infeasibility` re-solves with each constraint family
dropped (and pairs of families) and bisects the largest feasible scaling of Psi.

Notes on the book's text (see docs/lmi.md):
- the printed C_l^j and eta_l of (4.31) are garbled.  From (2.25),
  v_l = (v_l^rf - u_1 + (b/2) u_2) / (1 - i_l), hence
  C_l^j = [-1/(1-i_l), +b/(2(1-i_l))], d_l^j = v_l^rf/(1-i_l) and
  eta_l = v_l^M - v_l^{rf,M}/(1 - i_l^M), the mirror image of (4.21)-(4.26).
- (4.26) replaces the per-vertex eta^j by the smallest one (``input_bound =
  "uniform"``, the book's choice).  eta^j is a constant per vertex, so the
  per-vertex bound is an LMI as well; ``input_bound = "per_vertex"`` uses it
  (still sufficient for (4.44) when the online weights reproduce gamma, see
  :mod:`fitorobot_nav.core.control.lmi`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fitorobot_nav.core.control.errors import LmiDesignError
from fitorobot_nav.core.models import ParameterBox, RobotParams, discrete_error_matrices
from fitorobot_nav.params import from_mapping, to_mapping

FloatArray = NDArray[np.float64]

#: Bumped whenever the formulation changes, so cached artefacts are invalidated.
FORMULATION_VERSION = "lmi-4.40-v3"  # v2: signed slip box, parameter-dependent Lyapunov function; v3: integral state

#: Constraint families of (4.40), in the book's order.
FAMILIES: tuple[str, ...] = ("stability_4_19", "input_right_4_30", "input_left_4_31", "state_4_36", "psi_4_39")

SOLVER = "CLARABEL"


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class LmiDesignParams:
    """Parameters of the offline design (4.40).  Defaults: see docs/lmi.md."""

    ts: float = field(default=0.35, metadata={"range": (0.01, 2.0), "doc": "sampling period Ts [s] (2.27)"})
    v_max: float = field(default=2.0, metadata={"range": (0.1, 10.0),
                                               "doc": "track speed limit v_r^M = v_l^M [m/s] (4.20), Table 4.1"})
    q_l: tuple[float, float, float] = field(default=(1.0, 1.0, 0.1), metadata={
        "range": (1e-6, 1e6), "doc": "diagonal of the state weight Q_L (4.13), book: diag(1, 1, 0.1)"})
    r_l: tuple[float, float] = field(default=(10.0, 10.0), metadata={
        "range": (1e-6, 1e6), "doc": "diagonal of the input weight R_L (4.13), book: 10 I"})
    v_ref_range: tuple[float, float] = field(default=(0.1, 0.6), metadata={
        "range": (0.0, 10.0), "doc": "[min, max] reference track speed v_j^rf [m/s] of the box Gamma (Assumption 1); "
                                     "book 4.4: [0.1, 1.4]"})
    slip_range: tuple[float, float] = field(default=(-0.30, 0.25), metadata={
        "range": (-0.95, 0.95), "doc": "[min, max] signed track slip i_j of the box Gamma (Assumption 1; negative = "
                                       "the track skids, issue 15; the plant's -0.24 .. +0.13 with margin), "
                                       "book: [0, 0.25]"})
    e_max: tuple[float, float] = field(default=(0.5, 0.5), metadata={
        "range": (1e-4, 100.0), "doc": "state box E (2.31): |e_x| <= e_max[0], |e_y| <= e_max[1] [m], Table 4.1"})
    e_theta_max_deg: float = field(default=20.0, metadata={
        "range": (0.01, 180.0), "doc": "state box E (2.31): |e_theta| <= this [deg], Table 4.1"})
    psi: tuple[float, float] = field(default=(0.2, 0.1), metadata={
        "range": (0.0, 100.0), "doc": "performance region Psi (4.37): |e_x| <= psi[0], |e_y| <= psi[1] [m]; "
                                      "Table 4.1: 0.25, 0.25 (e_y 0.1 with the integral state: docs/lmi.md)"})
    psi_theta_deg: float = field(default=8.0, metadata={
        "range": (0.0, 180.0), "doc": "performance region Psi (4.37): |e_theta| <= this [deg], Table 4.1: 10"})
    input_bound: str = field(default="uniform", metadata={
        "choices": ("uniform", "per_vertex"),
        "doc": "eta in (4.30)-(4.31): 'uniform' = the book's worst case (4.26); 'per_vertex' = eta^j of (4.25)"})
    lyapunov: str = field(default="parameter_dependent", metadata={
        "choices": ("common", "parameter_dependent"),
        "doc": "'common': the book's one S = P^-1 for all of Gamma (4.19); 'parameter_dependent': S(gamma) = "
               "sum_j rho_j S_j with a slack G (Daafouz & Bernussou 2001), (4.19) over all 256 vertex pairs, "
               "valid for any rate of change of gamma (docs/lmi.md)"})
    integral: str = field(default="lateral", metadata={
        "choices": ("none", "lateral"),
        "doc": "'lateral': integral action on the lateral error, an augmented state z(k+1) = z(k) + Ts v^rf e_y(k) "
               "(e_y integrated over the travelled distance) in the design (4 states; removes the steady e_y offset of constant turns, issue 25); 'none': the book's "
               "three states"})
    q_i: float = field(default=1.0, metadata={
        "range": (1e-6, 1e6), "doc": "weight of the integral state z in Q_L (integral: lateral) [1/m^4]"})
    e_i_max: float = field(default=5.0, metadata={
        "range": (1e-4, 100.0), "doc": "state box E on the integral state: |z| <= this [m^2] (integral: lateral); "
                                       "online z is clipped to it (anti-windup)"})
    psi_i: float = field(default=0.001, metadata={
        "range": (0.0, 100.0), "doc": "performance region Psi on the integral state: |z| <= this [m^2] "
                                      "(integral: lateral)"})
    s_min: float = field(default=1e-7, metadata={"range": (0.0, 1.0), "doc": "S >= s_min I (strict S > 0)"})
    lmi_margin: float = field(default=1e-7, metadata={
        "range": (0.0, 1.0), "doc": "every LMI of (4.40) is imposed as >= lmi_margin I (scalar ones with the same "
                                   "slack), so the verified smallest eigenvalues are positive, not -1e-9"})
    eig_tol: float = field(default=1e-6, metadata={
        "range": (0.0, 1.0), "doc": "tolerance on the LMIs' smallest eigenvalues when verifying a solution"})
    psi_bisect_tol: float = field(default=1e-3, metadata={
        "range": (1e-6, 0.5), "doc": "resolution of the bisection on the Psi scaling when infeasible"})
    weights: str = field(default="closed_form", metadata={
        "choices": ("closed_form", "lp"),
        "doc": "online convex weights of the polytope vertices: the exact closed-form multilinear weights, "
               "or the LP (4.10) as the book (not part of the offline design)"})
    gamma_box: str = field(default="config", metadata={
        "choices": ("config", "trajectory"),
        "doc": "parameter box Gamma of a run: v_ref_range x slip_range ('config'), or the planned trajectory's "
               "reference track speeds (cruise) with slip_range ('trajectory'); `design lmi` uses 'config'"})

    def __post_init__(self) -> None:
        for name in ("v_ref_range", "slip_range"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name}: min {lo} > max {hi}")
        if self.v_ref_range[0] <= 0.0:
            raise ValueError("v_ref_range: reference track speeds must be positive (Assumption 1)")

    @property
    def n_state(self) -> int:
        """3: the error (2.9); 4 with the integral state z of e_y (``integral: lateral``)."""
        return 4 if self.integral == "lateral" else 3

    @property
    def e_box(self) -> FloatArray:
        """E half-widths [e_x, e_y, e_theta(, z)] in m, m, rad(, m^2)."""
        box = [self.e_max[0], self.e_max[1], math.radians(self.e_theta_max_deg)]
        return np.array(box + ([self.e_i_max] if self.n_state == 4 else []))

    @property
    def psi_box(self) -> FloatArray:
        """Psi half-widths [e_x, e_y, e_theta(, z)] in m, m, rad(, m^2)."""
        box = [self.psi[0], self.psi[1], math.radians(self.psi_theta_deg)]
        return np.array(box + ([self.psi_i] if self.n_state == 4 else []))

    @property
    def q_diag(self) -> FloatArray:
        """Diagonal of Q_L over the design's states (q_l, and q_i for the integral state)."""
        return np.array(list(self.q_l) + ([self.q_i] if self.n_state == 4 else []))


def params_from_mapping(values: Mapping[str, Any] | None) -> LmiDesignParams:
    """Validated :class:`LmiDesignParams` from a mapping; accepts the ROS 2 layout
    ``{lmi_controller: {ros__parameters: {...}}}`` or the bare field mapping."""
    values = dict(values or {})
    if "lmi_controller" in values:
        values = dict(values["lmi_controller"] or {})
    if "ros__parameters" in values:
        values = dict(values["ros__parameters"] or {})
    return from_mapping(LmiDesignParams, values, where="lmi_controller.ros__parameters")


def box_from_params(params: LmiDesignParams) -> ParameterBox:
    """Gamma from the configured reference-speed and slip ranges (Assumption 1)."""
    (vlo, vhi), (ilo, ihi) = params.v_ref_range, params.slip_range
    return ParameterBox(lo=(vlo, vlo, ilo, ilo), hi=(vhi, vhi, ihi, ihi))


def box_from_trajectory(v_r_ref: ArrayLike, v_l_ref: ArrayLike, slip_range: tuple[float, float],
                        margin: float = 0.0) -> ParameterBox:
    """Gamma from the reference actually planned (the trajectory is known before the run).

    ``v_r_ref``, ``v_l_ref``: arrays of the planned reference track speeds [m/s];
    ``slip_range``: (min, max) slip of both tracks; ``margin`` widens the speed
    intervals by this many m/s on each side (the lower end stays >= 1e-3 m/s).
    """
    vr = np.asarray(v_r_ref, dtype=float).ravel()
    vl = np.asarray(v_l_ref, dtype=float).ravel()
    if vr.size == 0 or vl.size == 0:
        raise ValueError("box_from_trajectory: empty reference")
    if not (np.all(np.isfinite(vr)) and np.all(np.isfinite(vl))):
        raise ValueError("box_from_trajectory: non-finite reference speeds")
    ilo, ihi = float(slip_range[0]), float(slip_range[1])
    if not -1.0 < ilo <= ihi < 1.0:  # signed slips (negative = skid)
        raise ValueError(f"box_from_trajectory: slip range {slip_range} must satisfy -1 < min <= max < 1")
    lo_r, hi_r = max(float(vr.min()) - margin, 1e-3), float(vr.max()) + margin
    lo_l, hi_l = max(float(vl.min()) - margin, 1e-3), float(vl.max()) + margin
    return ParameterBox(lo=(lo_r, lo_l, ilo, ilo), hi=(hi_r, hi_l, ihi, ihi))


# --------------------------------------------------------------------------- problem data


@dataclass(frozen=True)
class LmiProblemData:
    """Numerical data of (4.40): vertex matrices, input rows, bounds, Psi vertices."""

    a: FloatArray  # (16, 3, 3) A_gamma^j (2.27)
    b_d: FloatArray  # (3, 2) B_d (2.27)
    c_r: FloatArray  # (16, 2) C_r^j (4.21)
    c_l: FloatArray  # (16, 2) C_l^j (4.31, corrected)
    eta_r: FloatArray  # (16,) eta used in (4.30)
    eta_l: FloatArray  # (16,) eta used in (4.31)
    q_half: FloatArray  # (3, 3) Q_L^(1/2)
    r_half: FloatArray  # (2, 2) R_L^(1/2)
    e_box: FloatArray  # (3,) E half-widths (4.36)
    psi_vertices: FloatArray  # (8, 3) vertices of Psi (4.39)
    # parameter-dependent form: the slip-free rows c = C^j (1 - i^j) and one bound for all of Gamma,
    # eta_pd = min_j (v^M (1 - i^j) - v^rf,j) = min_j eta^j (1 - i^j)  (see _build_problem)
    c_r0: FloatArray  # (2,) [-1, -b/2]
    c_l0: FloatArray  # (2,) [-1, +b/2]
    eta_pd_r: float
    eta_pd_l: float


def problem_data(params: LmiDesignParams, box: ParameterBox, robot: RobotParams) -> LmiProblemData:
    b, ts, vm = robot.b, params.ts, params.v_max
    verts = box.vertices()
    a = np.empty((16, 3, 3))
    for j, g in enumerate(verts):
        a[j], b_d = discrete_error_matrices(g, ts, b)  # (2.27)
    _, b_d = discrete_error_matrices(verts[0], ts, b)
    if params.n_state == 4:
        a, b_d = augment_integral(a, b_d, ts, 0.5 * (verts[:, 0] + verts[:, 1]))
    ir, il = verts[:, 2], verts[:, 3]
    # (4.21): v_r = C_r^j u + d_r^j, C_r^j = [-1, -b/2] / (1 - i_r), d_r^j = v_r^rf / (1 - i_r)
    c_r = np.stack([-1.0 / (1 - ir), -0.5 * b / (1 - ir)], axis=1)
    # (2.25): v_l = (v_l^rf - u_1 + (b/2) u_2) / (1 - i_l)  ->  C_l^j = [-1, +b/2] / (1 - i_l)
    c_l = np.stack([-1.0 / (1 - il), 0.5 * b / (1 - il)], axis=1)
    eta_r_j = vm - verts[:, 0] / (1 - ir)  # eta_r^j = v_r^M - d_r^j (4.22)
    eta_l_j = vm - verts[:, 1] / (1 - il)
    if params.input_bound == "uniform":
        # (4.26): the worst case eta_r = v_r^M - v_r^{rf,M} / (1 - i_r^M) = min_j eta_r^j
        eta_r = np.full(16, eta_r_j.min())
        eta_l = np.full(16, eta_l_j.min())
    else:
        eta_r, eta_l = eta_r_j, eta_l_j
    psi_h = params.psi_box
    psi_vertices = np.array(list(itertools.product((-1.0, 1.0), repeat=params.n_state))) * psi_h
    return LmiProblemData(
        a=a, b_d=b_d, c_r=c_r, c_l=c_l, eta_r=eta_r, eta_l=eta_l,
        q_half=np.diag(np.sqrt(params.q_diag)), r_half=np.diag(np.sqrt(params.r_l)),
        e_box=params.e_box, psi_vertices=psi_vertices,
        c_r0=np.array([-1.0, -0.5 * b]), c_l0=np.array([-1.0, 0.5 * b]),
        eta_pd_r=float(np.min(vm * (1 - ir) - verts[:, 0])), eta_pd_l=float(np.min(vm * (1 - il) - verts[:, 1])),
    )


def augment_integral(a: FloatArray, b_d: FloatArray, ts: float, v_rf: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(2.27) with the integral state z(k+1) = z(k) + Ts v^rf(k) e_y(k) appended (e_y integrated over
    the reference's travelled distance, [m^2]): the vertex matrices [[A_j, 0], [Ts v^rf_j f_y, 1]] and
    [B_d; 0], affine in gamma like A_gamma (v^rf = (v_r^rf + v_l^rf) / 2), so the vertex weights of
    (4.10) interpolate them too. u = K [e; z] (4.8) then rejects a constant disturbance of e_y (the
    lateral skid of a constant turn) in steady state: z settles only where e_y = 0. Integrating over
    distance rather than time keeps z from winding up where e_y is barely controllable (slow
    reference; at rest it stops by itself); a time integral needed |z| up to 10 m s at v^rf = 0.1 m/s,
    which left the LMI only a weak integral gain."""
    n = a.shape[0]
    a4 = np.zeros((n, 4, 4))
    a4[:, :3, :3] = a
    a4[:, 3, 1] = ts * np.asarray(v_rf, dtype=float)
    a4[:, 3, 3] = 1.0
    b4 = np.vstack([b_d, np.zeros((1, 2))])
    return a4, b4


# --------------------------------------------------------------------------- LMI assembly


def stability_matrix(a: FloatArray, b_d: FloatArray, s: Any, y: Any, mu: Any, q_half: FloatArray,
                     r_half: FloatArray, xp: Any = np) -> Any:
    """The (3n+2)x(3n+2) matrix of (4.19), n states (numpy with ``xp=np``, cvxpy with ``xp=cp``)."""
    n = a.shape[0]
    z33, z32, z23 = np.zeros((n, n)), np.zeros((n, 2)), np.zeros((2, n))
    ays = a @ s + b_d @ y
    if xp is np:
        return np.block([
            [s, ays.T, s @ q_half, y.T @ r_half],
            [ays, s, z33, z32],
            [q_half @ s, z33, mu * np.eye(n), z32],
            [r_half @ y, z23, z23, mu * np.eye(2)],
        ])
    return xp.bmat([
        [s, ays.T, s @ q_half, y.T @ r_half],
        [ays, s, z33, z32],
        [q_half @ s, z33, mu * np.eye(n), z32],
        [r_half @ y, z23, z23, mu * np.eye(2)],
    ])


def stability_pair_matrix(a: FloatArray, b_d: FloatArray, g: Any, s_i: Any, s_j: Any, y: Any, mu: Any,
                          q_half: FloatArray, r_half: FloatArray, xp: Any = np) -> Any:
    """(4.19) with a parameter-dependent S and a slack G (Daafouz & Bernussou 2001, Thm 3), for the
    transition from vertex i (A_i, S_i, Y_i) to vertex j (S_j):

        [[G + G' - S_i, (A_i G + B Y_i)', G' Q^1/2, Y_i' R^1/2],
         [A_i G + B Y_i, S_j,             0,        0        ],
         [Q^1/2 G,       0,               mu I,     0        ],
         [R^1/2 Y_i,     0,               0,        mu I     ]] >= 0.

    G' S_i^-1 G >= G + G' - S_i, so with K_i = Y_i G^-1 and P_i = S_i^-1 a congruence by
    diag(G^-1, I, I, I) gives (A_i + B K_i)' P_j (A_i + B K_i) - P_i + (Q + K_i' R K_i) / mu <= 0.
    Every block is affine in the i-data or in the j-data alone, so the 256 vertex pairs give the
    inequality for every gamma(k) -> gamma(k+1) in Gamma, whatever the rate. With G = S_i = S_j
    it is :func:`stability_matrix`."""
    n = a.shape[0]
    z33, z32, z23 = np.zeros((n, n)), np.zeros((n, 2)), np.zeros((2, n))
    ag = a @ g + b_d @ y
    if xp is np:
        return np.block([
            [g + g.T - s_i, ag.T, g.T @ q_half, y.T @ r_half],
            [ag, s_j, z33, z32],
            [q_half @ g, z33, mu * np.eye(n), z32],
            [r_half @ y, z23, z23, mu * np.eye(2)],
        ])
    return xp.bmat([
        [g + g.T - s_i, ag.T, g.T @ q_half, y.T @ r_half],
        [ag, s_j, z33, z32],
        [q_half @ g, z33, mu * np.eye(n), z32],
        [r_half @ y, z23, z23, mu * np.eye(2)],
    ])


def input_matrix(c: FloatArray, eta: float, s: Any, y: Any, xp: Any = np) -> Any:
    """The (n+1)x(n+1) matrix of (4.30)/(4.31): [[eta^2, C Y], [(C Y)', S]]."""
    n = s.shape[0]
    cy = (c @ y).reshape(1, n) if xp is np else xp.reshape(c @ y, (1, n), order="C")
    if xp is np:
        return np.block([[np.array([[eta**2]]), cy], [cy.T, s]])
    return xp.bmat([[np.array([[eta**2]]), cy], [cy.T, s]])


def psi_matrix(psi: FloatArray, s: Any, xp: Any = np, scale: Any = 1.0) -> Any:
    """The (n+1)x(n+1) matrix of (4.39): [[1, psi'], [psi, S]] (psi scaled by ``scale``)."""
    if xp is np:
        p = scale * psi.reshape(-1, 1)
        return np.block([[np.ones((1, 1)), p.T], [p, s]])
    p = scale * psi.reshape(-1, 1)
    return xp.bmat([[np.ones((1, 1)), p.T], [p, s]])


def _sym(m: Any) -> Any:
    return 0.5 * (m + m.T)


def _build_problem(data: LmiProblemData, params: LmiDesignParams, families: Sequence[str],
                   feasibility_only: bool = False) -> tuple[Any, dict[str, Any]]:
    """cvxpy Problem (4.40) with the given constraint families; Psi scaled by a Parameter."""
    import cvxpy as cp

    if params.lyapunov == "parameter_dependent":
        return _build_problem_pd(data, params, families, feasibility_only)
    n = data.a.shape[1]
    s = cp.Variable((n, n), symmetric=True, name="S")
    ys = [cp.Variable((2, n), name=f"Y{j}") for j in range(16)]
    mu = cp.Variable(nonneg=True, name="mu")
    psi_scale = cp.Parameter(nonneg=True, value=1.0, name="psi_scale")
    m = params.lmi_margin
    cons: list[Any] = [s >> params.s_min * np.eye(n)]  # S = P^-1 > 0
    for j in range(16):
        if "stability_4_19" in families:  # (4.19)
            cons.append(_sym(stability_matrix(data.a[j], data.b_d, s, ys[j], mu, data.q_half, data.r_half, cp))
                        >> m * np.eye(3 * n + 2))
        if "input_right_4_30" in families:  # (4.30)
            cons.append(_sym(input_matrix(data.c_r[j], float(data.eta_r[j]), s, ys[j], cp)) >> m * np.eye(n + 1))
        if "input_left_4_31" in families:  # (4.31)
            cons.append(_sym(input_matrix(data.c_l[j], float(data.eta_l[j]), s, ys[j], cp)) >> m * np.eye(n + 1))
    if "state_4_36" in families:
        for i in range(n):
            cons.append(s[i, i] <= data.e_box[i] ** 2 - m)  # (4.36) f_i S f_i' <= (e_i^M)^2
    if "psi_4_39" in families:
        for v in data.psi_vertices:  # (4.39)
            cons.append(_sym(psi_matrix(v, s, cp, psi_scale)) >> m * np.eye(n + 1))
    objective = cp.Minimize(0 if feasibility_only else mu)
    return cp.Problem(objective, cons), {"S": s, "Y": ys, "mu": mu, "psi_scale": psi_scale}


def _build_problem_pd(data: LmiProblemData, params: LmiDesignParams, families: Sequence[str],
                      feasibility_only: bool = False) -> tuple[Any, dict[str, Any]]:
    """(4.40) with the parameter-dependent Lyapunov function S(gamma) = sum_j rho_j S_j and one slack G.

    - (4.19): :func:`stability_pair_matrix` for all 16 x 16 vertex pairs (any rate of gamma);
    - (4.30)/(4.31): [[eta_pd^2, c Y_j], [(c Y_j)', G + G' - S_j]] >= 0 per vertex, c = C^j (1 - i^j)
      the slip-free row; affine in (Y_j, S_j), so it holds for Y(gamma), S(gamma), and
      G' S^-1 G >= G + G' - S gives |c K(gamma) e| <= eta_pd <= eta(gamma) (1 - i(gamma)) on
      {e' S(gamma)^-1 e <= 1}, hence v_j <= v^M as in (4.44) (eta_pd = min over Gamma of the
      affine v^M (1 - i) - v^rf: a constant bound, because eta(gamma)^2 (1 - i)^2 is not affine);
    - (4.36) and (4.39) on every S_j (both are convex in S, so they hold for S(gamma))."""
    import cvxpy as cp

    n = data.a.shape[1]
    g = cp.Variable((n, n), name="G")
    ss = [cp.Variable((n, n), symmetric=True, name=f"S{j}") for j in range(16)]
    ys = [cp.Variable((2, n), name=f"Y{j}") for j in range(16)]
    mu = cp.Variable(nonneg=True, name="mu")
    psi_scale = cp.Parameter(nonneg=True, value=1.0, name="psi_scale")
    m = params.lmi_margin
    cons: list[Any] = [sj >> params.s_min * np.eye(n) for sj in ss]
    for i in range(16):
        if "stability_4_19" in families:
            for j in range(16):
                cons.append(_sym(stability_pair_matrix(data.a[i], data.b_d, g, ss[i], ss[j], ys[i], mu,
                                                       data.q_half, data.r_half, cp)) >> m * np.eye(3 * n + 2))
        slack = g + g.T - ss[i]
        if "input_right_4_30" in families:
            cons.append(_sym(input_matrix(data.c_r0, data.eta_pd_r, slack, ys[i], cp)) >> m * np.eye(n + 1))
        if "input_left_4_31" in families:
            cons.append(_sym(input_matrix(data.c_l0, data.eta_pd_l, slack, ys[i], cp)) >> m * np.eye(n + 1))
        if "state_4_36" in families:
            for k in range(n):
                cons.append(ss[i][k, k] <= data.e_box[k] ** 2 - m)
        if "psi_4_39" in families:
            for v in data.psi_vertices:
                cons.append(_sym(psi_matrix(v, ss[i], cp, psi_scale)) >> m * np.eye(n + 1))
    objective = cp.Minimize(0 if feasibility_only else mu)
    return cp.Problem(objective, cons), {"S": ss, "G": g, "Y": ys, "mu": mu, "psi_scale": psi_scale}


def _solve(problem: Any) -> tuple[str, float]:
    import warnings

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the status carries the information
            problem.solve(solver=SOLVER)
    except Exception:
        # Clarabel stops with NumericalError when (4.40) is feasible only in the limit
        # (mu -> infinity): reported as such and diagnosed like an infeasible problem.
        return "solver_error", time.perf_counter() - t0
    return str(problem.status), time.perf_counter() - t0


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class LmiDesign:
    """A certified solution of (4.40): the vertex gains, P, mu and their provenance."""

    gains: FloatArray  # (16, 2, n) K_j = Y_j S^-1, ordered like ParameterBox.vertices(); n = params.n_state
    p: FloatArray  # (n, n) P = S^-1
    s: FloatArray  # (n, n) S
    mu: float
    box: ParameterBox
    params: LmiDesignParams
    b: float
    solver: str
    status: str
    solve_time_s: float
    min_eigenvalues: Mapping[str, float]
    input_hash: str
    eta_r: float  # smallest eta used for the right track
    eta_l: float
    # lyapunov = "parameter_dependent": S_j per vertex (S(gamma) = sum_j rho_j S_j); then ``s`` is
    # S at the box centre (all rho_j = 1/16) and ``p`` its inverse. None: the common S (4.19).
    s_vertices: FloatArray | None = None

    def __post_init__(self) -> None:
        # immutable contents, not only immutable attributes
        for name in ("gains", "p", "s"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        if self.s_vertices is not None:
            object.__setattr__(self, "s_vertices", _frozen(self.s_vertices))
        object.__setattr__(self, "min_eigenvalues", MappingProxyType(dict(self.min_eigenvalues)))

    @property
    def ts(self) -> float:
        return self.params.ts

    @property
    def v_max(self) -> float:
        return self.params.v_max

    @property
    def q_l(self) -> FloatArray:
        return np.diag(self.params.q_diag)

    @property
    def r_l(self) -> FloatArray:
        return np.diag(self.params.r_l)

    def ellipsoid_semi_axes(self) -> tuple[FloatArray, FloatArray]:
        """Semi-axis lengths (ascending) and unit directions (columns) of {e'Pe <= 1}."""
        lam, vec = np.linalg.eigh(self.s)
        return np.sqrt(np.maximum(lam, 0.0)), vec

    def extents(self) -> FloatArray:
        """max |e_i| over the ellipsoid, sqrt(f_i S f_i') (4.35); the largest over the vertex
        ellipsoids with a parameter-dependent S."""
        if self.s_vertices is not None:
            return np.asarray(np.sqrt(np.max(np.diagonal(self.s_vertices, axis1=1, axis2=2), axis=0)), dtype=float)
        return np.sqrt(np.diag(self.s))

    def s_stack(self) -> FloatArray:
        """(16, n, n): S_j per vertex (the common S repeated for the book's form)."""
        if self.s_vertices is not None:
            return np.asarray(self.s_vertices)
        return np.repeat(np.asarray(self.s)[None], 16, axis=0)

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "formulation": FORMULATION_VERSION,
            "gains": self.gains.tolist(),
            "P": self.p.tolist(),
            "S": self.s.tolist(),
            "mu": self.mu,
            "box": {"lo": list(self.box.lo), "hi": list(self.box.hi)},
            "params": to_mapping(self.params),
            "b": self.b,
            "solver": self.solver,
            "status": self.status,
            "solve_time_s": self.solve_time_s,
            "min_eigenvalues": dict(self.min_eigenvalues),
            "input_hash": self.input_hash,
            "eta_r": self.eta_r,
            "eta_l": self.eta_l,
            "S_vertices": None if self.s_vertices is None else np.asarray(self.s_vertices).tolist(),
        }

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> LmiDesign:
        if d.get("formulation") != FORMULATION_VERSION:
            raise ValueError(f"LMI artefact formulation {d.get('formulation')!r} != {FORMULATION_VERSION!r}")
        box = ParameterBox(lo=tuple(d["box"]["lo"]), hi=tuple(d["box"]["hi"]))
        return cls(
            gains=_frozen(np.array(d["gains"], dtype=float)), p=_frozen(np.array(d["P"], dtype=float)),
            s=_frozen(np.array(d["S"], dtype=float)), mu=float(d["mu"]), box=box,
            params=params_from_mapping(d["params"]), b=float(d["b"]), solver=str(d["solver"]),
            status=str(d["status"]), solve_time_s=float(d["solve_time_s"]),
            min_eigenvalues={k: float(v) for k, v in d["min_eigenvalues"].items()},
            input_hash=str(d["input_hash"]), eta_r=float(d["eta_r"]), eta_l=float(d["eta_l"]),
            s_vertices=None if d.get("S_vertices") is None else _frozen(np.array(d["S_vertices"], dtype=float)),
        )

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_json_dict(), indent=1))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> LmiDesign:
        return cls.from_json_dict(json.loads(Path(path).read_text()))


@dataclass(frozen=True)
class InfeasibilityReport:
    """Why (4.40) has no solution: which families, and how large Psi may be."""

    status: str  # the status of the full problem (4.40)
    feasibility_status: str  # the status of (4.40) as a pure feasibility problem (objective 0)
    drop_one: Mapping[str, str]  # family dropped -> status of the feasibility problem without it
    culprits: tuple[str, ...]  # families whose single removal restores feasibility
    culprit_pairs: tuple[tuple[str, str], ...]  # pairs, when no single family suffices
    psi_scale_max: float | None  # largest feasible scaling of Psi in [0, 1] (None: not even Psi = {0})
    geometric_psi_in_e: bool  # Psi fits in E at all (a necessary condition)

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "status": self.status, "feasibility_status": self.feasibility_status, "drop_one": dict(self.drop_one), "culprits": list(self.culprits),
            "culprit_pairs": [list(p) for p in self.culprit_pairs], "psi_scale_max": self.psi_scale_max,
            "geometric_psi_in_e": self.geometric_psi_in_e,
        }


@dataclass(frozen=True)
class LmiSolveOutcome:
    """The answer of one design: a certified design, or a diagnosed failure."""

    status: str
    design: LmiDesign | None
    infeasibility: InfeasibilityReport | None
    solve_time_s: float


def _frozen(a: FloatArray) -> FloatArray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def input_hash(params: LmiDesignParams, box: ParameterBox, robot: RobotParams) -> str:
    """sha256 of everything the design depends on (formulation, params, box, b)."""
    payload = {
        "formulation": FORMULATION_VERSION,
        # the online weight method does not change the design
        "params": {k: v for k, v in to_mapping(params).items() if k != "weights"},
        "box": {"lo": [float(x) for x in box.lo], "hi": [float(x) for x in box.hi]},
        "b": float(robot.b),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def lmi_min_eigenvalues(data: LmiProblemData, s: FloatArray, ys: FloatArray, mu: float) -> dict[str, float]:
    """Smallest eigenvalue of every LMI family of (4.40) at a numerical solution.

    ``ys``: (16, 2, 3) Y_j.  Scalar constraints (4.36) are reported as
    (e_i^M)^2 - f_i S f_i'.  Non-negative values mean satisfied.
    """
    def lmin(m: FloatArray) -> float:
        return float(np.linalg.eigvalsh(0.5 * (m + m.T))[0])

    out = {
        "S_positive": lmin(s),
        "stability_4_19": min(lmin(stability_matrix(data.a[j], data.b_d, s, ys[j], mu, data.q_half, data.r_half))
                              for j in range(16)),
        "input_right_4_30": min(lmin(input_matrix(data.c_r[j], float(data.eta_r[j]), s, ys[j])) for j in range(16)),
        "input_left_4_31": min(lmin(input_matrix(data.c_l[j], float(data.eta_l[j]), s, ys[j])) for j in range(16)),
        "state_4_36": float(np.min(data.e_box**2 - np.diag(s))),
        "psi_4_39": min(lmin(psi_matrix(v, s)) for v in data.psi_vertices),
    }
    return out


def lmi_min_eigenvalues_pd(data: LmiProblemData, ss: FloatArray, g: FloatArray, ys: FloatArray,
                           mu: float) -> dict[str, float]:
    """Smallest eigenvalue of every LMI family of the parameter-dependent form at a solution:
    the 256 pair matrices (4.19), the 16 x 2 input LMIs, (4.36) and (4.39) on every S_j."""
    def lmin(m: FloatArray) -> float:
        return float(np.linalg.eigvalsh(0.5 * (m + m.T))[0])

    slack = [g + g.T - ss[j] for j in range(16)]
    return {
        "S_positive": min(lmin(ss[j]) for j in range(16)),
        "stability_4_19": min(lmin(stability_pair_matrix(data.a[i], data.b_d, g, ss[i], ss[j], ys[i], mu,
                                                         data.q_half, data.r_half))
                              for i in range(16) for j in range(16)),
        "input_right_4_30": min(lmin(input_matrix(data.c_r0, data.eta_pd_r, slack[j], ys[j])) for j in range(16)),
        "input_left_4_31": min(lmin(input_matrix(data.c_l0, data.eta_pd_l, slack[j], ys[j])) for j in range(16)),
        "state_4_36": float(min(np.min(data.e_box**2 - np.diag(ss[j])) for j in range(16))),
        "psi_4_39": min(lmin(psi_matrix(v, ss[j])) for v in data.psi_vertices for j in range(16)),
    }


# --------------------------------------------------------------------------- synthesis


def solve_lmi_design(params: LmiDesignParams, box: ParameterBox | None = None, robot: RobotParams | None = None,
                     diagnose: bool = True) -> LmiSolveOutcome:
    """Solve (4.40) once; return a certified design or a diagnosed failure."""
    robot = robot or RobotParams()
    box = box or box_from_params(params)
    _check_box(box)
    data = problem_data(params, box, robot)
    if np.any(data.eta_r <= 0) or np.any(data.eta_l <= 0):
        # eta <= 0: the reference alone needs more than v^M at some vertex, (4.20) cannot hold.
        status = "infeasible"
        rep = diagnose_infeasibility(params, box, robot, status) if diagnose else None
        return LmiSolveOutcome(status=status, design=None, infeasibility=rep, solve_time_s=0.0)
    problem, var = _build_problem(data, params, FAMILIES)
    status, elapsed = _solve(problem)
    if status != "optimal":  # optimal_inaccurate is NOT accepted
        rep = (diagnose_infeasibility(params, box, robot, status)
               if diagnose and status in ("infeasible", "infeasible_inaccurate", "solver_error",
                                          "optimal_inaccurate") else None)
        if status == "solver_error" and rep is not None and rep.feasibility_status == "infeasible":
            # Clarabel failed on the minimisation, but certified the feasibility problem infeasible
            status = "infeasible"
        return LmiSolveOutcome(status=status, design=None, infeasibility=rep, solve_time_s=elapsed)
    ys = np.array([y.value for y in var["Y"]], dtype=float)
    mu = float(var["mu"].value)
    s_vertices: FloatArray | None = None
    if params.lyapunov == "parameter_dependent":
        s_vertices = np.array([0.5 * (np.asarray(sj.value) + np.asarray(sj.value).T) for sj in var["S"]], dtype=float)
        g = np.array(var["G"].value, dtype=float)
        eigs = lmi_min_eigenvalues_pd(data, s_vertices, g, ys, mu)
        s = s_vertices.mean(axis=0)  # S(gamma) at the box centre (every rho_j = 1/16)
        g_inv = np.linalg.inv(g)
    else:
        s = np.array(var["S"].value, dtype=float)
        s = 0.5 * (s + s.T)
        eigs = lmi_min_eigenvalues(data, s, ys, mu)
    # verification with the solution plugged in: a certified optimum must satisfy every LMI
    scale = max(1.0, mu)
    bad = {k: v for k, v in eigs.items() if v < -params.eig_tol * scale}
    if bad or eigs["S_positive"] <= 0:
        return LmiSolveOutcome(status=f"verification_failed: {bad}", design=None, infeasibility=None,
                               solve_time_s=elapsed)
    p = np.linalg.inv(s)
    p = 0.5 * (p + p.T)
    if s_vertices is None:
        gains = np.array([ys[j] @ p for j in range(16)])  # K_j = Y_j S^-1
        eta_r, eta_l = float(data.eta_r.min()), float(data.eta_l.min())
    else:
        gains = np.array([ys[j] @ g_inv for j in range(16)])  # K_j = Y_j G^-1
        eta_r, eta_l = data.eta_pd_r, data.eta_pd_l
    design = LmiDesign(
        gains=_frozen(gains), p=_frozen(p), s=_frozen(s), mu=mu, box=box, params=params, b=robot.b,
        solver=SOLVER, status=status, solve_time_s=elapsed, min_eigenvalues=eigs,
        input_hash=input_hash(params, box, robot), eta_r=eta_r, eta_l=eta_l, s_vertices=s_vertices,
    )
    return LmiSolveOutcome(status=status, design=design, infeasibility=None, solve_time_s=elapsed)


def synthesize_lmi(params: LmiDesignParams, box: ParameterBox | None = None,
                   robot: RobotParams | None = None) -> LmiDesign:
    """Certified design of (4.40) or :class:`LmiDesignError` (with the diagnosis)."""
    outcome = solve_lmi_design(params, box, robot, diagnose=True)
    if outcome.design is None:
        raise LmiDesignError(outcome)
    return outcome.design


def _check_box(box: ParameterBox) -> None:
    if box.lo[0] <= 0 or box.lo[1] <= 0:
        raise ValueError("ParameterBox: reference track speeds must be positive (Assumption 1)")
    # signed slips (2.1): negative = the track skids (the inner track of a skid-steer turn)
    if box.lo[2] <= -1 or box.lo[3] <= -1 or box.hi[2] >= 1 or box.hi[3] >= 1:
        raise ValueError("ParameterBox: slips must lie in (-1, 1)")


def _feasible(status: str) -> bool:
    return status in ("optimal", "optimal_inaccurate")


def diagnose_infeasibility(params: LmiDesignParams, box: ParameterBox, robot: RobotParams,
                           status: str = "infeasible") -> InfeasibilityReport:
    """Re-solve (4.40) as feasibility problems with families dropped; bisect the Psi scale.

    Feasibility problems (objective 0) are used because, without (4.39), the
    minimisation of mu degenerates (S, Y, mu -> 0).  For the diagnosis an
    ``optimal_inaccurate`` answer is read as "feasible"; the design itself never
    accepts it.
    """
    data = problem_data(params, box, robot)
    drop_one: dict[str, str] = {}
    for fam in FAMILIES:
        prob, _ = _build_problem(data, params, [f for f in FAMILIES if f != fam], feasibility_only=True)
        drop_one[fam] = _solve(prob)[0]
    culprits = tuple(f for f in FAMILIES if _feasible(drop_one[f]))
    pairs: list[tuple[str, str]] = []
    if not culprits:
        for pair in combinations(FAMILIES, 2):
            prob, _ = _build_problem(data, params, [f for f in FAMILIES if f not in pair], feasibility_only=True)
            if _feasible(_solve(prob)[0]):
                pairs.append(pair)
    # bisection on the Psi scaling, re-using one problem with a Parameter (4.39)
    prob, var = _build_problem(data, params, FAMILIES, feasibility_only=True)

    def ok(scale: float) -> bool:
        var["psi_scale"].value = scale
        return _feasible(_solve(prob)[0])

    var["psi_scale"].value = 1.0
    feasibility_status = _solve(prob)[0]
    psi_scale_max: float | None
    if _feasible(feasibility_status):
        psi_scale_max = 1.0  # feasible as a feasibility problem: the objective was the issue
    elif not ok(0.0):
        psi_scale_max = None
    else:
        lo, hi = 0.0, 1.0
        while hi - lo > params.psi_bisect_tol:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        psi_scale_max = lo
    # necessary condition: the smallest ellipsoid through the corners of Psi fits in E
    # (axis-aligned: sum_i (psi_i / e_i)^2 <= 1 is attainable iff it holds)
    ratio = params.psi_box / params.e_box
    geometric = bool(np.sum(ratio**2) <= 1.0 + 1e-12)
    return InfeasibilityReport(status=status, feasibility_status=feasibility_status, drop_one=drop_one, culprits=culprits, culprit_pairs=tuple(pairs),
                               psi_scale_max=psi_scale_max, geometric_psi_in_e=geometric)


# --------------------------------------------------------------------------- cache


def artefact_path(cache_dir: Path, digest: str) -> Path:
    return Path(cache_dir) / f"lmi_design_{digest[:16]}.json"


def load_or_synthesize(params: LmiDesignParams, box: ParameterBox | None = None, robot: RobotParams | None = None,
                       cache_dir: Path | None = None) -> LmiDesign:
    """Reuse the cached artefact while the hash of the inputs is unchanged; else solve and cache."""
    robot = robot or RobotParams()
    box = box or box_from_params(params)
    if cache_dir is None:
        return synthesize_lmi(params, box, robot)
    digest = input_hash(params, box, robot)
    path = artefact_path(Path(cache_dir), digest)
    if path.exists():
        try:
            design = LmiDesign.load(path)
        except (ValueError, KeyError, json.JSONDecodeError):
            design = None
        if design is not None and design.input_hash == digest:
            return design
    design = synthesize_lmi(params, box, robot)
    design.save(path)
    return design


__all__ = [
    "FAMILIES",
    "FORMULATION_VERSION",
    "InfeasibilityReport",
    "LmiDesign",
    "LmiDesignError",
    "LmiDesignParams",
    "LmiProblemData",
    "LmiSolveOutcome",
    "artefact_path",
    "augment_integral",
    "box_from_params",
    "box_from_trajectory",
    "diagnose_infeasibility",
    "input_hash",
    "lmi_min_eigenvalues",
    "lmi_min_eigenvalues_pd",
    "stability_pair_matrix",
    "load_or_synthesize",
    "params_from_mapping",
    "problem_data",
    "solve_lmi_design",
    "synthesize_lmi",
]
