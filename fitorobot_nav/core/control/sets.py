"""Sets for the tube MPC of Chapter 5: zonotopes, H-polytopes, the maximal RPI set.

Zonotope ``{c + G xi : ||xi||_inf <= 1}``: closed under linear maps and Minkowski
sums; its support function is exact and closed-form,

    h_Z(a) = a'c + ||G'a||_1,

so the tightenings (5.19)-(5.20) need no LP and no vertices (notes, Chapter 5).

Polytope ``{x : H x <= h}`` (H-representation): intersection by stacking rows,
redundancy removal by one LP per row (scipy HiGHS), and the robust pre-set
``{x : H M x <= h - h_W(H')}`` used by the pre-set iteration of (5.21).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fitorobot_nav.core.control.lp import linprog

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Zonotope:
    """{c + G xi : ||xi||_inf <= 1}; ``g`` is (n, m), one generator per column."""

    c: FloatArray
    g: FloatArray

    @staticmethod
    def box(half_widths: ArrayLike, center: ArrayLike | None = None) -> Zonotope:
        h = np.asarray(half_widths, dtype=float)
        c = np.zeros_like(h) if center is None else np.asarray(center, dtype=float)
        return Zonotope(c, np.diag(h))

    @staticmethod
    def point(x: ArrayLike) -> Zonotope:
        c = np.asarray(x, dtype=float)
        return Zonotope(c, np.zeros((c.size, 0)))

    @property
    def dim(self) -> int:
        return int(self.c.size)

    @property
    def order(self) -> int:
        return int(self.g.shape[1])

    def map(self, m: ArrayLike) -> Zonotope:
        """M Z."""
        mm = np.asarray(m, dtype=float)
        return Zonotope(mm @ self.c, mm @ self.g)

    def scale(self, s: float) -> Zonotope:
        return Zonotope(s * self.c, s * self.g)

    def __add__(self, other: Zonotope) -> Zonotope:
        """Minkowski sum Z1 + Z2."""
        return Zonotope(self.c + other.c, np.hstack([self.g, other.g]))

    def compact(self, tol: float = 1e-14) -> Zonotope:
        """Drop zero generators and merge parallel ones (exact: same set)."""
        g = self.g[:, np.linalg.norm(self.g, axis=0) > tol]
        out: list[FloatArray] = []
        for col in g.T:
            for k, o in enumerate(out):
                # parallel (either sign): |a.b| = |a||b|
                if abs(abs(col @ o) - np.linalg.norm(col) * np.linalg.norm(o)) <= 1e-12 * max(1.0, col @ col):
                    out[k] = o + np.sign(col @ o) * col
                    break
            else:
                out.append(col.copy())
        return Zonotope(self.c.copy(), np.array(out).T if out else np.zeros((self.dim, 0)))

    def support(self, a: ArrayLike) -> FloatArray:
        """h(a) = a'c + ||G'a||_1 for a direction (n,) or directions as rows (m, n)."""
        aa = np.asarray(a, dtype=float)
        return np.asarray(aa @ self.c + np.abs(aa @ self.g).sum(axis=-1), dtype=float)

    def interval_hull(self) -> FloatArray:
        """Half-widths of the smallest enclosing box about c: the row sums of |G|."""
        return np.asarray(np.abs(self.g).sum(axis=1), dtype=float)

    def contains(self, x: ArrayLike, tol: float = 1e-9) -> bool:
        """Membership by an LP (small zonotopes; used by tests and certificates)."""
        xx = np.asarray(x, dtype=float) - self.c
        m = self.order
        if m == 0:
            return bool(np.all(np.abs(xx) <= tol))
        res = linprog(np.zeros(m), A_eq=self.g, b_eq=xx, bounds=[(-1 - tol, 1 + tol)] * m, method="highs")
        return bool(res.status == 0)


@dataclass(frozen=True)
class Polytope:
    """{x : H x <= h}."""

    h_mat: FloatArray
    h_vec: FloatArray

    @staticmethod
    def box(lo: ArrayLike, hi: ArrayLike) -> Polytope:
        lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        n = lo_a.size
        return Polytope(np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([hi_a, -lo_a]))

    @property
    def dim(self) -> int:
        return int(self.h_mat.shape[1])

    @property
    def n_facets(self) -> int:
        return int(self.h_mat.shape[0])

    def intersect(self, other: Polytope) -> Polytope:
        return Polytope(np.vstack([self.h_mat, other.h_mat]), np.concatenate([self.h_vec, other.h_vec]))

    def contains(self, x: ArrayLike, tol: float = 1e-9) -> bool:
        return bool(np.all(self.h_mat @ np.asarray(x, dtype=float) <= self.h_vec + tol))

    def margin(self, x: ArrayLike) -> float:
        """min_i (h_i - H_i x): >= 0 inside."""
        return float(np.min(self.h_vec - self.h_mat @ np.asarray(x, dtype=float)))

    def normalized(self) -> Polytope:
        n = np.linalg.norm(self.h_mat, axis=1)
        keep = n > 1e-12
        if np.any(~keep) and np.any(self.h_vec[~keep] < -1e-12):
            # a row 0 x <= negative: empty; keep one such row so is_empty() sees it
            return Polytope(np.zeros((1, self.dim)), np.array([-1.0]))
        return Polytope(self.h_mat[keep] / n[keep, None], self.h_vec[keep] / n[keep])

    def chebyshev(self) -> tuple[FloatArray | None, float]:
        """Centre and radius of the largest inscribed ball (radius < 0: empty)."""
        p = self.normalized()
        n = p.dim
        c = np.zeros(n + 1)
        c[-1] = -1.0
        a = np.hstack([p.h_mat, np.ones((p.n_facets, 1))])
        res = linprog(c, A_ub=a, b_ub=p.h_vec, bounds=[(None, None)] * n + [(None, 1e6)], method="highs")
        if res.status != 0 or res.x is None:
            return None, -1.0
        return np.asarray(res.x[:n]), float(res.x[-1])

    def is_empty(self, tol: float = 1e-9) -> bool:
        _, r = self.chebyshev()
        return r < tol

    def maximize(self, a: ArrayLike) -> float:
        """The support function h_P(a) by an LP (inf if unbounded)."""
        res = linprog(-np.asarray(a, dtype=float), A_ub=self.h_mat, b_ub=self.h_vec,
                      bounds=[(None, None)] * self.dim, method="highs")
        if res.status == 3:
            return float("inf")
        if res.status != 0:
            raise RuntimeError(f"LP failed: {res.message}")
        return float(-res.fun)

    def remove_redundant(self, tol: float = 1e-9) -> Polytope:
        """Drop every row implied by the others (one HiGHS LP per row); duplicates first."""
        p = self.normalized()
        # exact duplicates (after normalisation): keep the tightest
        order = np.lexsort((p.h_vec,))
        rows: list[int] = []
        for i in order:
            if not any(np.allclose(p.h_mat[i], p.h_mat[j], atol=1e-12) for j in rows):
                rows.append(int(i))
        hm, hv = p.h_mat[rows], p.h_vec[rows]
        keep = np.ones(len(rows), dtype=bool)
        for i in range(len(rows)):
            keep[i] = False
            others = keep.copy()
            res = linprog(-hm[i], A_ub=hm[others], b_ub=hv[others] + 0.0, bounds=[(None, None)] * p.dim,
                          method="highs")
            # without row i the maximum of H_i x exceeds h_i (or is unbounded): row i is needed
            needed = res.status == 3 or (res.status == 0 and -res.fun > hv[i] + tol)
            keep[i] = bool(needed) or res.status not in (0, 3)
        return Polytope(hm[keep], hv[keep])

    def contains_polytope(self, other: Polytope, tol: float = 1e-9) -> bool:
        """other subset of self (each row of self bounds other)."""
        return all(other.maximize(self.h_mat[i]) <= self.h_vec[i] + tol for i in range(self.n_facets))

    def minkowski_diff_zonotope(self, z: Zonotope) -> Polytope:
        """P - Z (Pontryagin difference): h_i -> h_i - h_Z(H_i), exact."""
        return Polytope(self.h_mat, self.h_vec - z.support(self.h_mat))

    def vertices_2d_projection(self, dims: tuple[int, int], n_dirs: int = 90) -> FloatArray:
        """Outer polygon of the projection onto two coordinates by support LPs (figures)."""
        pts = []
        for t in np.linspace(0, 2 * np.pi, n_dirs, endpoint=False):
            a = np.zeros(self.dim)
            a[dims[0]], a[dims[1]] = np.cos(t), np.sin(t)
            res = linprog(-a, A_ub=self.h_mat, b_ub=self.h_vec, bounds=[(None, None)] * self.dim, method="highs")
            if res.status == 0 and res.x is not None:
                pts.append(res.x[list(dims)])
        return np.array(pts)


def _reduce_qhull(p: Polytope, tol: float = 1e-9) -> tuple[Polytope, FloatArray] | None:
    """Irredundant rows and vertices of a bounded full-dimensional polytope, by qhull's
    half-space intersection about the Chebyshev centre (one HiGHS LP); None if empty."""
    from scipy.spatial import HalfspaceIntersection

    q = p.normalized()
    centre, radius = q.chebyshev()
    if centre is None or radius < tol:
        return None
    hs = HalfspaceIntersection(np.hstack([q.h_mat, -q.h_vec[:, None]]), centre)
    rows = sorted({int(i) for f in hs.dual_facets for i in f})
    return Polytope(q.h_mat[rows], q.h_vec[rows]), np.asarray(hs.intersections)


@dataclass(frozen=True)
class RpiResult:
    omega: Polytope
    iterations: int
    converged: bool
    empty: bool
    facets_per_iteration: tuple[int, ...]
    vertices: FloatArray | None = None


def robust_pre(p: Polytope, m: FloatArray, w: Zonotope) -> Polytope:
    """{x : M x + w in P for all w in W} = {x : H M x <= h - h_W(H')}."""
    return Polytope(p.h_mat @ m, p.h_vec - w.support(p.h_mat))


def maximal_rpi(x0: Polytope, closed_loops: list[FloatArray], w: Zonotope, max_iter: int = 200,
                tol: float = 1e-9) -> RpiResult:
    """Maximal robust positively invariant subset of ``x0`` (bounded) for x+ = M_j x + w, any j, w in W.

    Pre-set iteration (5.21): Omega_{k+1} = Omega_k cap_j Pre_j(Omega_k). Each step keeps
    only the new rows that cut Omega_k (checked on its vertices) and removes redundant
    rows exactly (qhull half-space intersection about the Chebyshev centre, a HiGHS LP;
    :meth:`Polytope.remove_redundant` is the LP-per-row equivalent). Stops when no new
    row cuts (Omega_{k+1} = Omega_k) or the set is empty. By convexity the result is
    invariant for every convex combination of the M_j (Section 5.3.3)."""
    red = _reduce_qhull(x0, tol)
    if red is None:
        return RpiResult(x0, 0, False, True, ())
    omega, verts = red
    facets = [omega.n_facets]
    for it in range(1, max_iter + 1):
        new_h, new_v = [], []
        for m in closed_loops:
            pre = robust_pre(omega, m, w).normalized()
            viol = (verts @ pre.h_mat.T).max(axis=0) > pre.h_vec + tol
            new_h.append(pre.h_mat[viol])
            new_v.append(pre.h_vec[viol])
        cut = np.vstack(new_h)
        if cut.shape[0] == 0:
            return RpiResult(omega, it, True, False, tuple(facets), verts)
        red = _reduce_qhull(omega.intersect(Polytope(cut, np.concatenate(new_v))), tol)
        if red is None:
            return RpiResult(omega, it, False, True, tuple(facets))
        omega, verts = red
        facets.append(omega.n_facets)
    return RpiResult(omega, max_iter, False, False, tuple(facets), verts)


__all__ = ["Polytope", "RpiResult", "Zonotope", "maximal_rpi", "robust_pre"]
