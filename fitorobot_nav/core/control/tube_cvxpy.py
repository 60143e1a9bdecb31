"""An independent cvxpy formulation of the QP (5.22), for cross-checks and the bench.

Written from (5.22) directly (dense variables, no sparsity bookkeeping), sharing only
the design's sets with :mod:`tube_mpc`. ``rebuild=True`` builds a new problem per call
(the naive online implementation the bench compares OSQP against); otherwise one
parametrised (DPP) problem is built once and re-solved.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.control.tube_design import TubeDesign, input_bounds, input_rows, response_of

FloatArray = NDArray[np.float64]


def _problem(design: TubeDesign, e0: Any, a01: Any, a12: Any, lo: Any, hi: Any, r_body: Any, past: Any
             ) -> tuple[Any, Any, Any]:
    import cvxpy as cp

    prm = design.params
    n, ts = prm.horizon, prm.ts
    g = cp.Variable((n, 2))
    x = cp.Variable((n + 1, 3))
    c = input_rows(design.b)
    q, r = np.diag(prm.q_m), np.diag(prm.r_m)
    resp = response_of(prm)  # (M, 2) per channel (v, omega)

    def commanded(j: int) -> Any:
        """V_j, the body velocity commanded for interval j: R_j - g_j in the horizon, else the past."""
        return r_body[j] - g[j] if j >= 0 else past[-j - 1]

    cons = [x[0] == e0]
    cost = 0
    for i in range(n):
        # the tracks' response: applied V~_i = V_i + sum_m c_m (V_{i-m} - V_{i-m-1}); u~_i = R_i - V~_i
        applied = commanded(i)
        for m, cm in enumerate(resp):
            applied = applied + cp.multiply(cm, commanded(i - m) - commanded(i - m - 1))
        ua = r_body[i] - applied
        cons += [
            x[i + 1, 0] == x[i, 0] + a01[i] * x[i, 1] + ts * ua[0],
            x[i + 1, 1] == x[i, 1] - a01[i] * x[i, 0] + a12[i] * x[i, 2],
            x[i + 1, 2] == x[i, 2] + ts * ua[1],
            c @ g[i] >= lo[i] + design.u_tight[i],
            c @ g[i] <= hi[i] - design.u_tight[i],
            cp.abs(x[i + 1]) <= design.e_tight[i + 1],
        ]
        cost += cp.quad_form(x[i], q) + cp.quad_form(g[i], r)
    cons.append(design.terminal_h @ x[n] <= design.terminal_hv_tight)
    cost += cp.quad_form(x[n], design.p_terminal)
    return cp.Problem(cp.Minimize(cost), cons), g, x


def _data(design: TubeDesign, v_ref: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    prm = design.params
    ir, il = prm.nominal_slip
    w = ((1 - ir) * v_ref[:, 0] - (1 - il) * v_ref[:, 1]) / design.b
    lo, hi = input_bounds(v_ref, design.v_max, prm.slip_range[1])
    r_body = np.stack([0.5 * (v_ref[:, 0] + v_ref[:, 1]), (v_ref[:, 0] - v_ref[:, 1]) / design.b], axis=1)
    return prm.ts * w, prm.ts * 0.5 * (v_ref[:, 0] + v_ref[:, 1]), lo, hi, r_body


def _past(design: TubeDesign, past: FloatArray | None) -> FloatArray:
    m = len(response_of(design.params)) + 1
    out = np.zeros((m, 2))
    if past is not None:
        k = min(m, len(past))
        out[:k] = np.asarray(past, dtype=float)[:k]
    return out


def solve_rebuilt(design: TubeDesign, e0: FloatArray, v_ref: FloatArray, solver: str = "CLARABEL",
                  past: FloatArray | None = None) -> tuple[FloatArray | None, str]:
    """Build and solve (5.22) from scratch; (g (N, 2) or None, status). ``past``: the body
    velocities commanded before, latest first (None: at rest)."""
    a01, a12, lo, hi, r_body = _data(design, v_ref)
    prob, g, _ = _problem(design, e0, a01, a12, lo, hi, r_body, _past(design, past))
    prob.solve(solver=solver)
    return (np.asarray(g.value) if prob.status == "optimal" else None), str(prob.status)


class ParametrisedQp:
    """(5.22) built once with cvxpy Parameters (DPP) and re-solved with Clarabel."""

    def __init__(self, design: TubeDesign) -> None:
        import cvxpy as cp

        n = design.params.horizon
        self.design = design
        self.e0 = cp.Parameter(3)
        self.a01 = cp.Parameter(n)
        self.a12 = cp.Parameter(n)
        self.lo = cp.Parameter((n, 2))
        self.hi = cp.Parameter((n, 2))
        self.r_body = cp.Parameter((n, 2))
        self.past = cp.Parameter((len(response_of(design.params)) + 1, 2))
        self.prob, self.g, self.x = _problem(design, self.e0, self.a01, self.a12, self.lo, self.hi, self.r_body, self.past)

    def solve(self, e0: FloatArray, v_ref: FloatArray, past: FloatArray | None = None) -> tuple[FloatArray | None, str]:
        a01, a12, lo, hi, r_body = _data(self.design, v_ref)
        self.e0.value, self.a01.value, self.a12.value, self.lo.value, self.hi.value = e0, a01, a12, lo, hi
        self.r_body.value, self.past.value = r_body, _past(self.design, past)
        self.prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        return (np.asarray(self.g.value) if self.prob.status == "optimal" else None), str(self.prob.status)


__all__ = ["ParametrisedQp", "solve_rebuilt"]
