"""From a geometric path (waypoints) to the reference robot (2.7)-(2.8) (docs/planning.md).

1. Curve. Every interior waypoint is a corner of the polyline, rounded by a circular
   arc tangent to both legs (anchored at its vertex: the straights keep their lines).
   Its radius is the largest whose tangent length fits in half of each adjacent leg (so
   a densely sampled arc comes back as the arc it samples), capped so that the arc
   passes within ``corner_tolerance_m`` of the vertex, never below ``min_radius_m``. A
   corner that cannot be rounded at ``min_radius_m`` within its legs is smoothed: its
   waypoint is dropped (the curve cuts it) and :attr:`PathPlan.smoothed` says where and
   by how much. The curvature (piecewise constant) is then averaged over
   ``transition_length_m`` (an exact box filter): every jump becomes a linear ramp, i.e.
   a clothoid, so the curvature is continuous, and an average never exceeds the largest
   value, so the radius bound holds. The ramps cut the corners by a few cm; a similarity
   transform about the start (rotation and scale within a fraction of a percent) puts
   the end back on the last waypoint (not on a re-plan, whose start pose is kept).
2. Speed. v(s) <= min(the waypoints' speed, ``speed_mps``, the track limit
   v (1 + |kappa| b / 2) <= ``track_speed_max_mps``, the lateral acceleration
   v^2 |kappa| <= ``lateral_accel_mps2``); a forward pass with ``accel_mps2`` from the
   start speed (rest) and a backward pass with ``decel_mps2`` to rest at the end.
3. Time. The trajectory's cells (``dt``) take the arc length and the heading change the
   profile covers in them: v_k = ds / dt and omega_k = dtheta / dt, so the reference
   track speeds (2.8) v_k +- omega_k b / 2 are time averages of the pointwise ones and
   keep their limits exactly; the reference pose is integrated with (2.7) (exact arcs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.dubins import dubins_path, tangent_polygon
from fitorobot_nav.core.models import unicycle_step
from fitorobot_nav.core.planning import PathLimits, ReferenceState, Scenario, Trajectory, plan

__all__ = ["PathLimits", "PathError", "PathStart", "PathPlan", "plan_path", "plan_goal", "plan_scenario"]

FloatArray = NDArray[np.float64]


class PathError(ValueError):
    """A path the planner refuses: ``index`` is the waypoint (0-based) or -1 for the whole path."""

    def __init__(self, index: int, problem: str) -> None:
        super().__init__(f"point {index}: {problem}" if index >= 0 else problem)
        self.index, self.problem = index, problem


@dataclass(frozen=True)
class PathStart:
    """Where a (re-)plan starts: the reference robot's pose, speed and curvature."""

    x: float
    y: float
    theta: float
    v: float = 0.0
    kappa: float = 0.0


@dataclass(frozen=True)
class SmoothedCorner:
    index: int  # waypoint index in the input
    x: float
    y: float
    deviation_m: float  # distance from the waypoint to the curve
    problem: str


@dataclass(frozen=True)
class PathPlan:
    """The planned curve (samples every ds) with its speed and time, and the trajectory."""

    s: FloatArray
    x: FloatArray
    y: FloatArray
    theta: FloatArray
    kappa: FloatArray
    v: FloatArray
    t: FloatArray  # time at each sample [s]
    trajectory: Trajectory
    smoothed: tuple[SmoothedCorner, ...] = ()

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def goal(self) -> tuple[float, float, float]:
        return float(self.x[-1]), float(self.y[-1]), float(self.theta[-1])

    def remaining_m(self, t: float) -> float:
        """Path length ahead of the reference at time t."""
        return float(self.s[-1] - np.interp(t, self.t, self.s))


def validate_points(points: FloatArray, where: str = "") -> None:
    """PathError for fewer than two points, non-finite values or duplicate consecutive points."""
    pre = f"{where}: " if where else ""
    if points.ndim != 2 or points.shape[1] < 2 or len(points) < 2:
        raise PathError(-1, f"{pre}a path needs at least two points (x, y), got {len(points)}")
    for k, row in enumerate(points):
        if not np.all(np.isfinite(row[:2])):
            raise PathError(k, f"{pre}non-finite coordinate ({row[0]!r}, {row[1]!r})")
        if k and math.hypot(row[0] - points[k - 1, 0], row[1] - points[k - 1, 1]) < 1e-6:
            raise PathError(k, f"{pre}duplicate of point {k - 1} ({row[0]:g}, {row[1]:g})")


def _arc_radius(defl: float, avail: float, lim: PathLimits) -> tuple[float, bool]:
    """(radius, fits) of a corner's arc fillet: the largest radius whose tangent length
    fits ``avail``, capped so the arc passes within corner_tolerance_m of the vertex, at
    least min_radius (``fits`` False when even that needs more than ``avail``)."""
    half = 0.5 * abs(defl)
    r_fit = avail / math.tan(half)
    sag = 1.0 / math.cos(half) - 1.0
    r_tol = lim.corner_tolerance_m / sag if sag > 0 else math.inf
    r_min = lim.min_radius_m * RADIUS_MARGIN
    return max(r_min, min(r_fit, r_tol)), r_fit >= r_min


#: Dubins radii tried for a goal, in units of min_radius_m (the first whose curve ends on the goal)
GOAL_RADIUS_FACTORS = (1.2, 1.5, 2.0, 3.0)

#: the arcs are laid out at min_radius_m times this: the final similarity transform that
#: puts the curve's end on the last waypoint scales the curvature by a fraction of it
RADIUS_MARGIN = 1.05


def _arc_pieces(pts: FloatArray, lim: PathLimits, protected: frozenset[int]) -> tuple[
        list[tuple[float, float]], list[int], list[tuple[int, str]]]:
    """Pieces (length, curvature) of the polyline with an arc fillet in every corner; the
    kept point indices; the dropped ones and why. The worst corner that cannot be rounded
    at min_radius within its share of each adjacent leg (all of an end leg, half of another) is dropped until every corner fits."""
    keep = list(range(len(pts)))
    dropped: list[tuple[int, str]] = []
    while True:
        p = pts[keep]
        seg = np.diff(p, axis=0)
        leg = np.hypot(seg[:, 0], seg[:, 1])
        head = np.arctan2(seg[:, 1], seg[:, 0])
        defl = (np.diff(head) + math.pi) % (2 * math.pi) - math.pi
        half_d = np.minimum(0.5 * np.abs(defl), 0.5 * math.pi - 1e-6)
        need = lim.min_radius_m * RADIUS_MARGIN * np.tan(half_d) + 1e-12
        fits: list[tuple[float, float]] = []  # (tangent length, signed curvature)
        worst, worst_need = -1, 0.0
        for k, d in enumerate(defl):
            # each leg is shared by its two corners in proportion to what they need at the
            # smallest radius (an end leg, or one next to a straight corner, is all theirs)
            left = leg[k] * need[k] / (need[k - 1] + need[k]) if k > 0 else leg[k]
            right = leg[k + 1] * need[k] / (need[k] + need[k + 1]) if k + 1 < len(defl) else leg[k + 1]
            avail = float(min(left, right))
            if abs(d) < 1e-9:
                fits.append((0.0, 0.0))
                continue
            if abs(d) > math.pi - 1e-6:
                ok, r, ratio = False, lim.min_radius_m, math.inf
            else:
                r, ok = _arc_radius(float(d), avail, lim)
                ratio = r * math.tan(0.5 * abs(d)) / avail
            fits.append((r * math.tan(0.5 * min(abs(d), math.pi - 1e-6)), math.copysign(1.0 / r, d)))
            if not ok and keep[k + 1] not in protected and ratio > worst_need:
                worst, worst_need = k + 1, ratio
        if worst < 0:
            break
        d_w = abs(float(defl[worst - 1]))
        dropped.append((keep[worst], "a reversal" if worst_need == math.inf else
                        f"a turn of {math.degrees(d_w):.0f} deg that needs a radius below min_radius_m = "
                        f"{lim.min_radius_m:g} m within its legs"))
        del keep[worst]
        kp = pts[keep]
        # a leg shorter than the curve's sample step is no path (a reversal cut to a few mm: Hypothesis)
        if np.any(np.hypot(*np.diff(kp, axis=0).T) < max(1e-6, lim.ds_m)):
            raise PathError(keep[worst - 1], "the path turns back onto itself here (a reversal: the robot "
                                             "drives forward only)")
    pieces: list[tuple[float, float]] = []
    prev_t = 0.0
    for k in range(len(leg)):
        t_next = fits[k][0] if k < len(fits) else 0.0
        straight = float(leg[k] - prev_t - t_next)
        if straight > 1e-12:
            pieces.append((straight, 0.0))
        if k < len(fits) and fits[k][1] != 0.0:
            kap = fits[k][1]
            pieces.append((abs(float(defl[k])) / abs(kap), kap))
        prev_t = t_next
    return pieces, keep, dropped


def _curve(pieces: list[tuple[float, float]], origin: tuple[float, float, float], lim: PathLimits,
           kappa0: float | None = None) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Samples (s, x, y, theta, kappa) every ds of the arc-fillet curve with its curvature
    averaged over transition_length (a box filter: the jumps between straights and arcs
    become linear ramps, i.e. clothoids, and |kappa| stays within its largest value).
    ``kappa0``: the curvature to start with (a re-plan), blended into the filtered one."""
    ds = lim.ds_m
    brk = np.concatenate([[0.0], np.cumsum([p[0] for p in pieces])])
    total = float(brk[-1])
    n = max(2, int(math.ceil(total / ds)) + 1)
    s = np.linspace(0.0, total, n)
    h = s[1] - s[0]
    idx = np.clip(np.searchsorted(brk, s, side="right") - 1, 0, len(pieces) - 1)
    raw = np.asarray([pieces[i][1] for i in idx])
    m = max(1, int(round(lim.transition_length_m / h)))
    if m > 1:
        # the exact mean of the piecewise-constant curvature over [s - L/2, s + L/2] (zero
        # beyond the ends: the curve starts and ends straight)
        cum = np.concatenate([[0.0], np.cumsum([p[0] * p[1] for p in pieces])])
        def integral(u: FloatArray) -> FloatArray:
            uc = np.clip(u, 0.0, total)
            j = np.clip(np.searchsorted(brk, uc, side="right") - 1, 0, len(pieces) - 1)
            kap_j = np.asarray([pieces[i][1] for i in j])
            return np.asarray(cum[j] + (uc - brk[j]) * kap_j, dtype=float)
        half = 0.5 * lim.transition_length_m
        kap = (integral(s + half) - integral(s - half)) / lim.transition_length_m
    else:
        kap = raw
    if kappa0 is not None:
        # w(0) = 1, w(L) = 0 and no net turn (the integral of (1 - u)(1 - 3u) over [0, 1] is
        # 0): the start curvature is met without turning the rest of the path
        u = np.clip(s / max(lim.transition_length_m, h), 0.0, 1.0)
        kap = kap + (kappa0 - kap[0]) * (1.0 - u) * (1.0 - 3.0 * u)
    x, y, th = _integrate(s, kap, origin)
    return s, x, y, th, kap


def _integrate(s: FloatArray, kap: FloatArray, origin: tuple[float, float, float]) -> tuple[
        FloatArray, FloatArray, FloatArray]:
    """(x, y, theta) along a curvature profile on a uniform arc-length grid: the heading
    by the trapezoid rule (exact for piecewise-linear curvature), the position by Simpson's."""
    h = float(s[1] - s[0])
    th = origin[2] + np.concatenate([[0.0], np.cumsum(0.5 * (kap[1:] + kap[:-1]) * h)])
    th_mid = th[:-1] + h * (0.75 * kap[:-1] + 0.25 * kap[1:]) * 0.5
    dx = h / 6.0 * (np.cos(th[:-1]) + 4 * np.cos(th_mid) + np.cos(th[1:]))
    dy = h / 6.0 * (np.sin(th[:-1]) + 4 * np.sin(th_mid) + np.sin(th[1:]))
    x = origin[0] + np.concatenate([[0.0], np.cumsum(dx)])
    y = origin[1] + np.concatenate([[0.0], np.cumsum(dy)])
    return x, y, th


def _bend_end(s: FloatArray, kap: FloatArray, origin: tuple[float, float, float],
              end: tuple[float, float, float], lim: PathLimits) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Keeping the start (pose, curvature), the end is put on ``end`` (x, y and
    heading) by adding three smooth curvature terms that vanish at both ends, u(1 - u),
    u(1 - u)(1 - 2u), u^2 (1 - u)^2 with u = s / S, and stretching the arc length by a
    factor near 1 (a nearly straight path's along-track error needs length, not curvature);
    by Gauss-Newton, the curvature terms alone first, then with the stretch (within 20 %).
    Kept only if the curvature stays within 1 / min_radius (the unbent curve otherwise)."""
    u = s / s[-1]
    basis = np.stack([u * (1 - u), u * (1 - u) * (1 - 2 * u), (u * (1 - u)) ** 2])

    def shape(c: FloatArray) -> tuple[FloatArray, FloatArray]:
        k = kap + c[:3] @ basis
        # stretching the length by e^c3 keeps the curvature per sample (heading per metre)
        return s * math.exp(float(c[3])), k

    def end_error(c: FloatArray) -> FloatArray:
        ss, k = shape(c)
        x, y, th = _integrate(ss, k, origin)
        return np.array([x[-1] - end[0], y[-1] - end[1], math.remainder(th[-1] - end[2], 2 * math.pi)])

    def solve(n: int) -> FloatArray | None:
        """Gauss-Newton on the first n unknowns (3: curvature only; 4: and the stretch)."""
        c = np.zeros(4)
        e = end_error(c)
        for _ in range(12):
            if math.hypot(e[0], e[1]) < 1e-4 and abs(e[2]) < 1e-5:
                return c
            jac = np.column_stack([(end_error(c + 1e-6 * np.eye(4)[i]) - e) / 1e-6 for i in range(n)])
            c[:n] -= np.linalg.lstsq(jac, e, rcond=None)[0]
            e = end_error(c)
            if not np.all(np.isfinite(e)):
                return None
        return c if math.hypot(e[0], e[1]) < 1e-3 and abs(e[2]) < 1e-3 else None

    ss, bent = s, kap
    for n in (3, 4):
        c = solve(n)
        if c is None or abs(c[3]) > 0.2:
            continue
        s_c, k_c = shape(c)
        if float(np.max(np.abs(k_c))) <= 1.0 / lim.min_radius_m and np.all(np.isfinite(k_c)):
            ss, bent = s_c, k_c
            break
    x, y, th = _integrate(ss, bent, origin)
    return ss, x, y, th, bent

def _fit_end(s: FloatArray, x: FloatArray, y: FloatArray, th: FloatArray, kap: FloatArray,
             end: tuple[float, float]) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """The similarity transform about the start point (rotation, uniform scale) that puts
    the curve's end on ``end``: the filter's shortcuts through the corners leave it a few
    cm off; the curvature scales by the inverse of the (near-1) scale. None when the end
    is near the start or the error is large against the chord (ill-conditioned)."""
    x0, y0 = x[0], y[0]
    a = complex(x[-1] - x0, y[-1] - y0)
    bb = complex(end[0] - x0, end[1] - y0)
    if abs(a) < 1e-9 or abs(a - bb) > 0.1 * abs(a):
        return None
    z = bb / a
    scale, rot = abs(z), math.atan2(z.imag, z.real)
    p = (np.asarray(x - x0) + 1j * np.asarray(y - y0)) * z
    return s * scale, x0 + p.real, y0 + p.imag, th + rot, kap / scale


def _speed_profile(s: FloatArray, kap: FloatArray, v_user: FloatArray, lim: PathLimits, b: float,
                   v0: float) -> FloatArray:
    ak = np.abs(kap)
    v_lim = np.minimum(v_user, lim.speed_mps)
    # (a 0.2 % margin: the limit holds at the samples; between them speed and curvature both
    # vary and their product may exceed it by a second-order amount, measured 0.03 %)
    v_lim = np.minimum(v_lim, 0.998 * lim.track_speed_max_mps / (1.0 + ak * b / 2.0))
    v_lim = np.minimum(v_lim, np.sqrt(lim.lateral_accel_mps2 / np.maximum(ak, 1e-12)))
    # a re-plan starting faster than its limits slows down at decel_mps2 rather than at once
    v_lim = np.maximum(v_lim, np.sqrt(np.maximum(v0 * v0 - 2.0 * lim.decel_mps2 * s, 0.0)))
    v = v_lim.copy()
    v[0] = v0
    v[-1] = 0.0
    h = np.diff(s)
    for i in range(1, len(v)):  # forward: the acceleration limit (v dv/ds <= a)
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * lim.accel_mps2 * h[i - 1]))
    for i in range(len(v) - 2, 0, -1):  # backward: the deceleration limit to rest
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * lim.decel_mps2 * h[i]))
    return v


def _time_grid(s: FloatArray, v: FloatArray, th: FloatArray, start: tuple[float, float, float], b: float,
               dt: float, name: str) -> tuple[FloatArray, Trajectory]:
    vm = v[1:] + v[:-1]
    h = np.diff(s)
    with np.errstate(divide="ignore"):
        dti = np.where(vm > 0, 2.0 * h / np.where(vm > 0, vm, 1.0), np.inf)
    if not np.all(np.isfinite(dti)):
        raise PathError(-1, "the speed profile stops before the end of the path")
    t = np.concatenate([[0.0], np.cumsum(dti)])
    t_end = float(t[-1])
    grid = np.arange(0.0, t_end, dt)
    grid = np.append(grid, t_end) if t_end - grid[-1] > 1e-9 else grid
    if len(grid) < 2:
        grid = np.array([0.0, t_end])
    # s(t) exactly for the constant acceleration of each sample interval (v^2 linear in s),
    # so the cells' mean speeds keep the acceleration limit even near rest
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(dti) - 1)
    tau = grid - t[i]
    acc = (v[i + 1] - v[i]) / dti[i]
    sg = np.minimum(s[i] + v[i] * tau + 0.5 * acc * tau * tau, s[i + 1])
    sg[-1] = s[-1]
    thg = np.interp(sg, s, th)
    cell = np.diff(grid)
    vk = np.diff(sg) / cell
    wk = np.diff(thg) / cell
    tracks = np.column_stack([vk + 0.5 * b * wk, vk - 0.5 * b * wk])
    poses = np.empty((len(grid), 3))
    poses[0] = start
    for k in range(len(cell)):
        poses[k + 1] = unicycle_step(poses[k], float(vk[k]), float(wk[k]), float(cell[k]))
    tracks = np.vstack([tracks, [0.0, 0.0]])
    traj = Trajectory(dt=dt, t=grid, pose=poses, tracks=tracks, b=b, name=name,
                      segment_index=np.zeros(len(grid), dtype=int))
    return t, traj


def _segment_speeds(x: FloatArray, y: FloatArray, pts: FloatArray, speeds: FloatArray) -> FloatArray:
    """Speed at each curve sample: that of the waypoint starting the nearest leg."""
    a, bb = pts[:-1], pts[1:]
    d = bb - a
    ll = np.maximum((d ** 2).sum(1), 1e-12)
    out = np.empty(len(x))
    for lo in range(0, len(x), 2048):
        px, py = x[lo:lo + 2048, None], y[lo:lo + 2048, None]
        u = np.clip(((px - a[:, 0]) * d[:, 0] + (py - a[:, 1]) * d[:, 1]) / ll, 0.0, 1.0)
        dist = (px - a[:, 0] - u * d[:, 0]) ** 2 + (py - a[:, 1] - u * d[:, 1]) ** 2
        out[lo:lo + 2048] = speeds[np.argmin(dist, axis=1)]
    return out


def distance_to_curve(px: float, py: float, x: FloatArray, y: FloatArray) -> float:
    return float(np.min(np.hypot(x - px, y - py)))


def lead_length(start: PathStart, limits: PathLimits) -> float:
    """The straight a re-plan follows along its start heading before its first corner."""
    return max(limits.transition_length_m, 0.5) + abs(start.kappa) * limits.transition_length_m


def plan_path(points: FloatArray, limits: PathLimits, b: float, dt: float = 0.01, *,
              speeds: FloatArray | None = None, start: PathStart | None = None, name: str = "path",
              protected: frozenset[int] = frozenset(), join: bool = True) -> PathPlan:
    """Plan the reference robot along the waypoints ``points`` (N, 2) [m], optional
    per-point ``speeds`` (N,) [m/s, NaN: the cruise speed], from rest at the first point
    with the first leg's heading, or from ``start`` (a re-plan: its pose, speed and
    curvature are kept; the path is joined at its point nearest one lead leg ahead, or,
    with ``join`` False, ``points`` already start with that lead point)."""
    pts = np.asarray(points, dtype=float)[:, :2]
    validate_points(pts)
    sp = np.full(len(pts), np.nan) if speeds is None else np.asarray(speeds, dtype=float)
    sp = np.where(np.isfinite(sp), sp, limits.speed_mps)
    origin: tuple[float, float, float] | None = None
    kappa0: float | None = None
    if start is not None:
        # keep the start pose, speed and curvature; follow the start heading for a lead
        # leg, then join the path at its point nearest the lead point's end and go on from
        # the next one at least a corner's room ahead
        ahead = lead_length(start, limits)
        if join:
            lead_pt = (start.x + ahead * math.cos(start.theta), start.y + ahead * math.sin(start.theta))
            dd = np.hypot(pts[:, 0] - lead_pt[0], pts[:, 1] - lead_pt[1])
            j = int(np.argmin(dd))
            while j < len(pts) - 1 and dd[j] < 2.0 * ahead:
                j += 1
            pts = np.vstack([[start.x, start.y], lead_pt, pts[j:]])
            sp = np.concatenate([[sp[j]], [sp[j]], sp[j:]])
        else:
            pts = np.vstack([[start.x, start.y], pts])
            sp = np.concatenate([[sp[0]], sp])
        protected = frozenset({1})
        validate_points(pts, "re-plan")
        origin, kappa0 = (start.x, start.y, start.theta), start.kappa
    pieces, keep, dropped = _arc_pieces(pts, limits, protected)
    kp = pts[keep]
    if origin is None:
        origin = (float(kp[0, 0]), float(kp[0, 1]), math.atan2(kp[1, 1] - kp[0, 1], kp[1, 0] - kp[0, 0]))
    s, x, y, th, kap = _curve(pieces, origin, limits, kappa0)
    # the end: the last waypoint, along the last leg (the filter spills a corner's turn past
    # the end when that corner is within half a transition length of it)
    leg = math.atan2(kp[-1, 1] - kp[-2, 1], kp[-1, 0] - kp[-2, 0])
    end = (float(kp[-1, 0]), float(kp[-1, 1]), float(th[-1] + math.remainder(leg - th[-1], 2 * math.pi)))
    fitted = _fit_end(s, x, y, th, kap, end[:2]) if start is None else None
    if fitted is not None and float(np.max(np.abs(fitted[4]))) <= 1.0 / limits.min_radius_m and \
            abs(math.remainder(float(fitted[3][-1]) - end[2], 2 * math.pi)) < 1e-3:
        s, x, y, th, kap = fitted
    else:
        # a re-plan (its start is kept), or a closed path (its end near its start: the
        # similarity transform is ill-conditioned there)
        s, x, y, th, kap = _bend_end(s, kap, origin, end, limits)
    v_user = _segment_speeds(x, y, pts, sp)
    v0 = 0.0 if start is None else max(0.0, start.v)
    v = _speed_profile(s, kap, v_user, limits, b, v0)
    t, traj = _time_grid(s, v, th, (float(x[0]), float(y[0]), float(th[0])), b, dt, name)
    smoothed = tuple(SmoothedCorner(i, float(pts[i, 0]), float(pts[i, 1]),
                                    distance_to_curve(float(pts[i, 0]), float(pts[i, 1]), x, y), why)
                     for i, why in dropped)
    return PathPlan(s=s, x=x, y=y, theta=th, kappa=kap, v=v, t=t, trajectory=traj, smoothed=smoothed)


def plan_goal(start: PathStart, goal: tuple[float, float, float], limits: PathLimits, b: float,
              dt: float = 0.01, name: str = "goal") -> PathPlan:
    """A feasible curve from ``start`` to the goal pose: the Dubins path at the smallest
    radius (from a lead leg ahead when the start moves), its tangent polygon rounded like
    any path. PathError if the goal is not finite or farther than max_goal_distance_m."""
    if not all(math.isfinite(v) for v in goal):
        raise PathError(-1, f"goal {goal}: not finite")
    dist = math.hypot(goal[0] - start.x, goal[1] - start.y)
    if dist > limits.max_goal_distance_m:
        raise PathError(-1, f"goal ({goal[0]:g}, {goal[1]:g}) is unreachable: {dist:.1f} m from the start, "
                            f"beyond planner.path.max_goal_distance_m = {limits.max_goal_distance_m:g} m")
    moving = start.v > 1e-3 or abs(start.kappa) > 1e-9
    if moving:
        ahead = lead_length(start, limits)
        q0 = (start.x + ahead * math.cos(start.theta), start.y + ahead * math.sin(start.theta), start.theta)
    else:
        q0 = (start.x, start.y, start.theta)
    if math.hypot(goal[0] - q0[0], goal[1] - q0[1]) < 1e-6 and abs(math.remainder(goal[2] - q0[2], 2 * math.pi)) < 1e-6:
        raise PathError(-1, f"goal ({goal[0]:g}, {goal[1]:g}) is where the robot already is")
    plan: PathPlan | None = None
    for factor in GOAL_RADIUS_FACTORS:
        # the smallest Dubins radius whose curve's end lands on the goal (the end correction
        # needs room within the curvature bound; a wider turn leaves more)
        r = limits.min_radius_m * factor
        poly = tangent_polygon(q0, dubins_path(q0, goal, r), r)
        if len(poly) < 2:
            raise PathError(-1, f"goal ({goal[0]:g}, {goal[1]:g}): no path")
        plan = (plan_path(poly, limits, b, dt, start=start, name=name, join=False) if moving
                else plan_path(poly, limits, b, dt, name=name))
        if math.hypot(plan.x[-1] - goal[0], plan.y[-1] - goal[1]) < 1e-3 and \
                abs(math.remainder(plan.theta[-1] - goal[2], 2 * math.pi)) < 1e-3:
            break
    assert plan is not None
    return plan


def plan_trajectory(scenario: Scenario, b: float, dt: float = 0.01) -> Trajectory:
    """The reference of any scenario: a path or a goal through :func:`plan_scenario`, the
    book's segments through :func:`fitorobot_nav.core.planning.plan`."""
    if scenario.waypoints or scenario.goal is not None:
        return plan_scenario(scenario, b, dt).trajectory
    return plan(scenario, b, dt)


def plan_scenario(scenario: Scenario, b: float, dt: float = 0.01) -> PathPlan:
    """A scenario's path (its waypoints) or goal (a Dubins curve from start_pose)."""
    lim = scenario.limits
    if scenario.goal is not None:
        x, y, th = scenario.start_pose
        return plan_goal(PathStart(x, y, th), scenario.goal, lim, b, dt, scenario.name)
    pts = np.asarray(scenario.waypoints, dtype=float)
    return plan_path(pts[:, :2], lim, b, dt, speeds=pts[:, 2], name=scenario.name)


@dataclass(frozen=True)
class SampledPreview:
    """The reference's preview (ReferencePreview) from a published path: its poses with
    their reference times (the planner's /planner/path), interpolated in time; the speed
    and yaw rate from consecutive samples; held at rest at the end. The controller node
    gives it to a predictive controller after a re-plan."""

    t: FloatArray
    x: FloatArray
    y: FloatArray
    theta: FloatArray
    b: float

    def __call__(self, t0: float, n: int, dt: float) -> list[ReferenceState]:
        ts = t0 + dt * np.arange(1, n + 1)
        th = np.unwrap(self.theta)
        x, y, thi = (np.interp(ts, self.t, a) for a in (self.x, self.y, th))
        dtk = np.maximum(np.diff(self.t), 1e-9)
        v = np.hypot(np.diff(self.x), np.diff(self.y)) / dtk
        w = np.diff(th) / dtk
        k = np.clip(np.searchsorted(self.t, ts, side="right") - 1, 0, len(v) - 1)
        end = ts >= self.t[-1]
        vk, wk = np.where(end, 0.0, v[k]), np.where(end, 0.0, w[k])
        return [ReferenceState(float(t), float(a), float(c), float(d), float(p + 0.5 * self.b * q),
                               float(p - 0.5 * self.b * q)) for t, a, c, d, p, q in zip(ts, x, y, thi, vk, wk)]
