"""Nav2's MPPI controller (nav2_mppi_controller, Jazzy f4108e5b), vectorised in numpy and
re-implemented without a costmap (docs/nav2.md).

One cycle (Optimizer::evalControl, iteration_count 1): the noised controls cv = u + eps
(eps drawn once at construction and reused: regenerate_noises false, the plugin's default);
DiffDrive propagation from the measured twist with the acceleration clamps (MotionModel::predict
clamps cv in place); yaw integrated first, then x, y with the previous step's yaw
(integrateStateVelocities); the critics that need no costmap (Constraint, Goal, GoalAngle,
PreferForward, PathAlign, PathFollow, PathAngle; Twirling off as in the bringup list); the
control cost gamma / sigma^2 * sum u (cv - u); softmax weights exp(-(c - min c) / T);
u = sum w cv; the velocity and acceleration clamps of the sequence; the 9-point quadratic
Savitzky-Golay filter with the last four executed controls; the command u[1] (the period
equals model_dt, so the sequence shifts); the shift. Float32, as Nav2's xtensor code.
Left out: CostCritic, ObstaclesCritic and the fallback (they need a costmap), the path
inversion handling (the paths here never reverse).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.control.base import (
    ControllerContext,
    ControlOutput,
    ReferenceState,
    SlipEstimate,
)
from fitorobot_nav.core.control.path_follow import (
    FloatArray,
    GoalChecker,
    GoalTolerance,
    first_after_integrated_distance,
    goal_armed,
    not_a_path_step,
    section_params,
    twist_output,
)
from fitorobot_nav.core.models import RobotParams

F32 = NDArray[np.float32]
IntArray = NDArray[np.intp]

#: Savitzky-Golay quadratic 9-point coefficients of utils::savitskyGolayFilter
SAVGOL_9 = np.array([-21.0, 14.0, 39.0, 54.0, 59.0, 54.0, 39.0, 14.0, -21.0], dtype=np.float32) / np.float32(231.0)


@dataclass(frozen=True)
class MppiParams:
    """The plugin's defaults (optimizer.cpp, critics/*.cpp), batch_size 2000 as nav2_bringup's
    nav2_params.yaml. Speeds and accelerations are within this robot's limits: the fastest
    sample, |vx| + b/2 |wz| = 0.5 + 0.25 * 1.9 = 0.975 m/s per track, against robot.v_max 2 m/s."""

    model_dt: float = field(default=0.05, metadata={"range": (0.005, 1.0), "doc": "prediction step; also the control period (the sequence shifts by one step a cycle) [s]"})
    time_steps: int = field(default=56, metadata={"range": (21, 500), "doc": "prediction horizon [steps]"})
    batch_size: int = field(default=2000, metadata={"range": (1, 100000), "doc": "sampled trajectories per cycle"})
    temperature: float = field(default=0.3, metadata={"range": (1e-4, 100.0), "doc": "softmax temperature"})
    gamma: float = field(default=0.015, metadata={"range": (0.0, 100.0), "doc": "control cost weight"})
    vx_max: float = field(default=0.5, metadata={"range": (0.01, 2.0), "doc": "forward speed limit [m/s]"})
    vx_min: float = field(default=-0.35, metadata={"range": (-2.0, 0.0), "doc": "reverse speed limit [m/s]"})
    wz_max: float = field(default=1.9, metadata={"range": (0.01, 8.0), "doc": "yaw rate limit [rad/s]"})
    ax_max: float = field(default=3.0, metadata={"range": (0.01, 100.0), "doc": "acceleration limit [m/s^2]"})
    ax_min: float = field(default=-3.0, metadata={"range": (-100.0, -0.01), "doc": "deceleration limit [m/s^2]"})
    az_max: float = field(default=3.5, metadata={"range": (0.01, 100.0), "doc": "angular acceleration limit [rad/s^2]"})
    vx_std: float = field(default=0.2, metadata={"range": (1e-4, 10.0), "doc": "sampling noise std of vx [m/s]"})
    wz_std: float = field(default=0.4, metadata={"range": (1e-4, 10.0), "doc": "sampling noise std of wz [rad/s]"})
    seed: int = field(default=0, metadata={"range": (0, 2**32 - 1), "doc": "seed of the noise, drawn once (regenerate_noises false)"})
    prune_distance: float = field(default=1.5, metadata={"range": (0.1, 100.0), "doc": "path kept ahead of the closest pose [m]"})
    max_robot_pose_search_dist: float = field(default=1.5, metadata={"range": (0.1, 100.0), "doc": "search the closest path pose this far along the path [m] (half the 3 m local costmap)"})
    constraint_weight: float = field(default=4.0, metadata={"range": (0.0, 1e4), "doc": "ConstraintCritic cost_weight"})
    goal_weight: float = field(default=5.0, metadata={"range": (0.0, 1e4), "doc": "GoalCritic cost_weight"})
    goal_threshold: float = field(default=1.4, metadata={"range": (0.0, 100.0), "doc": "GoalCritic threshold_to_consider [m]"})
    goal_angle_weight: float = field(default=3.0, metadata={"range": (0.0, 1e4), "doc": "GoalAngleCritic cost_weight"})
    goal_angle_threshold: float = field(default=0.5, metadata={"range": (0.0, 100.0), "doc": "GoalAngleCritic threshold_to_consider [m]"})
    prefer_forward_weight: float = field(default=5.0, metadata={"range": (0.0, 1e4), "doc": "PreferForwardCritic cost_weight"})
    prefer_forward_threshold: float = field(default=0.5, metadata={"range": (0.0, 100.0), "doc": "PreferForwardCritic threshold_to_consider [m]"})
    path_align_weight: float = field(default=10.0, metadata={"range": (0.0, 1e4), "doc": "PathAlignCritic cost_weight"})
    path_align_offset: int = field(default=20, metadata={"range": (0, 10000), "doc": "PathAlignCritic offset_from_furthest [poses]"})
    path_align_point_step: int = field(default=4, metadata={"range": (1, 100), "doc": "PathAlignCritic trajectory_point_step"})
    path_align_threshold: float = field(default=0.5, metadata={"range": (0.0, 100.0), "doc": "PathAlignCritic threshold_to_consider [m]"})
    path_follow_weight: float = field(default=5.0, metadata={"range": (0.0, 1e4), "doc": "PathFollowCritic cost_weight"})
    path_follow_offset: int = field(default=6, metadata={"range": (0, 10000), "doc": "PathFollowCritic offset_from_furthest [poses]"})
    path_follow_threshold: float = field(default=1.4, metadata={"range": (0.0, 100.0), "doc": "PathFollowCritic threshold_to_consider [m]"})
    path_angle_weight: float = field(default=2.2, metadata={"range": (0.0, 1e4), "doc": "PathAngleCritic cost_weight"})
    path_angle_offset: int = field(default=4, metadata={"range": (0, 10000), "doc": "PathAngleCritic offset_from_furthest [poses]"})
    path_angle_threshold: float = field(default=0.5, metadata={"range": (0.0, 100.0), "doc": "PathAngleCritic threshold_to_consider [m]"})
    path_angle_max_angle: float = field(default=0.785398, metadata={"range": (0.0, 3.1416), "doc": "PathAngleCritic max_angle_to_furthest [rad] (mode 0, forward preference)"})
    twirling_weight: float = field(default=0.0, metadata={"range": (0.0, 1e4), "doc": "TwirlingCritic cost_weight (0: off, as nav2_bringup)"})
    xy_goal_tolerance: float = field(default=0.25, metadata={"range": (0.001, 10.0), "doc": "goal checker xy tolerance [m] (SimpleGoalChecker)"})
    yaw_goal_tolerance: float = field(default=0.25, metadata={"range": (0.001, 6.3), "doc": "goal checker yaw tolerance [rad]"})


# --------------------------------------------------------------------------- the pieces


def shortest_angular_distance(frm: F32 | float, to: F32 | float) -> F32:
    """utils::shortest_angular_distance = normalize_angles(to - from), in [-pi, pi)."""
    a = np.asarray(to, dtype=np.float32) - np.asarray(frm, dtype=np.float32)
    pi = np.float32(math.pi)
    theta = np.fmod(a + pi, np.float32(2.0) * pi)
    return np.asarray(np.where(theta < 0.0, theta + pi, theta - pi), dtype=np.float32)


def propagate(cvx: F32, cwz: F32, v0: float, w0: float, p: MppiParams) -> tuple[F32, F32]:
    """MotionModel::predict (DiffDrive), arrays time-major (time_steps, batch): vx[0] = v0,
    vx[j] = cv[j-1] clamped to the acceleration limits around vx[j-1]; cvx, cwz are clamped in
    place, as in the source (the control cost and the update read the clamped values)."""
    t, b = cvx.shape
    vx = np.empty((t, b), dtype=np.float32)
    wz = np.empty((t, b), dtype=np.float32)
    vx[0], wz[0] = v0, w0
    dt = p.model_dt
    hi_v, lo_v, dw = np.float32(dt * p.ax_max), np.float32(dt * p.ax_min), np.float32(dt * p.az_max)
    symmetric = abs(p.ax_max + p.ax_min) < 1e-12
    lo, hi = np.empty(b, dtype=np.float32), np.empty(b, dtype=np.float32)
    for j in range(1, t):
        last = vx[j - 1]
        if symmetric:
            np.add(last, lo_v, out=lo)
            np.add(last, hi_v, out=hi)
        else:  # forward: [last + min, last + max]; reverse: mirrored
            pos = last > 0
            lo[:], hi[:] = np.where(pos, last + lo_v, last - hi_v), np.where(pos, last + hi_v, last - lo_v)
        np.minimum(np.maximum(cvx[j - 1], lo, out=vx[j]), hi, out=vx[j])
        cvx[j - 1] = vx[j]
        lw = wz[j - 1]
        np.subtract(lw, dw, out=lo)
        np.add(lw, dw, out=hi)
        np.minimum(np.maximum(cwz[j - 1], lo, out=wz[j]), hi, out=wz[j])
        cwz[j - 1] = wz[j]
    return vx, wz


def _cumsum0(a: F32) -> F32:
    """Cumulative sum along the time axis (in place): a row loop is 4x np.cumsum here."""
    for j in range(1, len(a)):
        np.add(a[j], a[j - 1], out=a[j])
    return a


def _dist(dx: F32, dy: F32) -> F32:
    """sqrt(dx^2 + dy^2) (np.hypot's overflow guard costs 5x and is not needed at metres)."""
    return np.sqrt(dx * dx + dy * dy)


def integrate(vx: F32, wz: F32, pose: FloatArray, dt: float) -> tuple[F32, F32, F32]:
    """integrateStateVelocities (time-major): yaw = yaw0 + cumsum(wz dt); x, y advance along
    the yaw of the step before (yaw0 for the first)."""
    yaw0 = np.float32(pose[2])
    dtf = np.float32(dt)
    yaws = _cumsum0(wz * dtf)
    yaws += yaw0
    c = np.empty_like(yaws)
    s = np.empty_like(yaws)
    np.cos(yaws[:-1], out=c[1:])
    np.sin(yaws[:-1], out=s[1:])
    c[0], s[0] = np.cos(yaw0), np.sin(yaw0)
    vdt = vx * dtf
    c *= vdt
    s *= vdt
    x = _cumsum0(c)
    x += np.float32(pose[0])
    y = _cumsum0(s)
    y += np.float32(pose[1])
    return x, y, yaws


def softmax_update(costs: F32, cvx: F32, cwz: F32, temperature: float) -> tuple[F32, F32, F32]:
    """The weights exp(-(c - min c) / T) / sum and the weighted controls (updateControlSequence)."""
    e = np.exp(-(costs - costs.min()) / np.float32(temperature)).astype(np.float32)
    w = (e / e.sum()).astype(np.float32)
    return w, (cvx @ w).astype(np.float32), (cwz @ w).astype(np.float32)


def savitzky_golay(seq: F32, history: F32) -> F32:
    """utils::savitskyGolayFilter on one axis: the first n - 1 points of ``seq`` filtered with
    the four previous executed controls before it and its last point repeated after it; the
    last point unchanged."""
    n = len(seq)
    if n - 1 < 20:  # "too short to smooth meaningfully"
        return seq.copy()
    padded = np.concatenate([history.astype(np.float32), seq, np.repeat(seq[-1:], 4)])
    out = seq.copy()
    out[:n - 1] = np.correlate(padded, SAVGOL_9, mode="valid")[:n - 1]
    return out


def suffix_argmin(d: F32) -> IntArray:
    """S[i, m] = the first index of the minimum of d[i, m:] (the restricted argmin of the loop)."""
    b, n = d.shape
    suf = np.minimum.accumulate(d[:, ::-1], axis=1)[:, ::-1]
    nxt = np.full((b, n), np.inf, dtype=np.float32)
    nxt[:, :-1] = suf[:, 1:]
    idx = np.where(d <= nxt, np.arange(n), n)
    return np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]


def furthest_reached(traj_x_last: F32, traj_y_last: F32, px: F32, py: F32) -> int:
    """utils::findPathFurthestReachedPoint: for trajectory i in order, the closest path point
    to its end among those at or after the running maximum; returns the maximum. Exactly
    the source's order-dependent loop, with the restricted argmins precomputed and the
    trajectories that do not move the maximum skipped in blocks."""
    d = (px[None, :] - traj_x_last[:, None]) ** 2 + (py[None, :] - traj_y_last[:, None]) ** 2
    s = suffix_argmin(d.astype(np.float32))
    m, i, b = 0, 0, len(traj_x_last)
    while i < b:
        col = s[i:, m]
        ahead = np.nonzero(col > m)[0]
        if len(ahead) == 0:
            break
        i += int(ahead[0])
        m = int(s[i, m])
        i += 1
    return m


def closest_path_points(path_dist: F32, traj_dist: F32) -> IntArray:
    """utils::findClosestPathPt along each trajectory, started from the previous result: the
    path point whose integrated distance is nearest; equal to the running maximum of the
    unrestricted answers (the distances only grow). ``traj_dist`` time-major (points, batch)."""
    n = len(path_dist)
    i = np.searchsorted(path_dist, traj_dist, side="right")
    top = i >= n
    ic = np.minimum(i, n - 1)
    prev = path_dist[np.maximum(ic - 1, 0)]
    g = np.where((traj_dist - prev) < (path_dist[ic] - traj_dist), ic - 1, ic)
    g = np.where(top, n - 1, g)
    return np.maximum.accumulate(g, axis=0)


@dataclass
class CriticData:
    """What the critics read (CriticData): state velocities and trajectories (time-major,
    (time_steps, batch)), the pruned path, the robot pose and the goal."""

    vx: F32
    wz: F32
    x: F32
    y: F32
    yaws: F32
    px: F32
    py: F32
    pyaw: F32
    pose: FloatArray
    goal: FloatArray
    furthest: int | None = None
    # the goal counts for the critics' thresholds only on the path's last stretch (goal_armed)
    goal_armed: bool = True


def _within(pose: FloatArray, goal: FloatArray, tol: float, armed: bool = True) -> bool:
    """utils::withinPositionGoalTolerance (squared distance strictly inside); never before the
    path's last stretch (``armed``; a route that passes near its own end, docs/nav2.md)."""
    if not armed:
        return False
    dx, dy = float(pose[0] - goal[0]), float(pose[1] - goal[1])
    return dx * dx + dy * dy < tol * tol


def _furthest(data: CriticData) -> int:
    if data.furthest is None:
        data.furthest = furthest_reached(data.x[-1], data.y[-1], data.px, data.py)
    return data.furthest


def critic_costs(data: CriticData, p: MppiParams) -> F32:
    """The sum of the enabled critics' costs (cost_power 1 each)."""
    dt = np.float32(p.model_dt)
    costs = np.zeros(data.vx.shape[1], dtype=np.float32)
    pose, goal = data.pose, data.goal
    # ConstraintCritic (DiffDrive): speeds outside [vx_min, vx_max]
    over = np.maximum(data.vx - np.float32(p.vx_max), 0.0) + np.maximum(np.float32(p.vx_min) - data.vx, 0.0)
    costs += np.float32(p.constraint_weight) * over.sum(axis=0) * dt
    # GoalCritic: mean distance to the goal once within its threshold
    if p.goal_weight and _within(pose, goal, p.goal_threshold, data.goal_armed):
        costs += np.float32(p.goal_weight) * _dist(data.x - np.float32(goal[0]), data.y - np.float32(goal[1])).mean(axis=0)
    # GoalAngleCritic: mean heading error to the path's last yaw
    if p.goal_angle_weight and _within(pose, goal, p.goal_angle_threshold, data.goal_armed):
        ang = np.abs(shortest_angular_distance(data.yaws, data.pyaw[-1]))
        costs += np.float32(p.goal_angle_weight) * ang.mean(axis=0)
    # PreferForwardCritic: reversing
    if p.prefer_forward_weight and not _within(pose, goal, p.prefer_forward_threshold, data.goal_armed):
        costs += np.float32(p.prefer_forward_weight) * np.maximum(-data.vx, 0.0).sum(axis=0) * dt
    if p.path_align_weight and not _within(pose, goal, p.path_align_threshold, data.goal_armed):
        costs += path_align_cost(data, p)
    if p.path_follow_weight and len(data.px) >= 2 and not _within(pose, goal, p.path_follow_threshold, data.goal_armed):
        k = min(_furthest(data) + p.path_follow_offset, len(data.px) - 1)
        costs += np.float32(p.path_follow_weight) * _dist(data.x[-1] - data.px[k], data.y[-1] - data.py[k])
    if p.path_angle_weight and not _within(pose, goal, p.path_angle_threshold, data.goal_armed):
        costs += path_angle_cost(data, p)
    if p.twirling_weight and not _within(pose, goal, p.xy_goal_tolerance, data.goal_armed):
        costs += np.float32(p.twirling_weight) * np.abs(data.wz).mean(axis=0)
    return costs


def path_align_cost(data: CriticData, p: MppiParams) -> F32:
    """PathAlignCritic (use_path_orientations false; every path point valid: no costmap)."""
    zero = np.zeros(data.vx.shape[1], dtype=np.float32)
    n = _furthest(data)
    if n < p.path_align_offset or n < 1:
        return zero
    px, py = data.px[:n], data.py[:n]
    seg = np.hypot(np.diff(px), np.diff(py)).astype(np.float32)
    path_dist = np.concatenate([[np.float32(0.0)], np.cumsum(seg, dtype=np.float32)]).astype(np.float32)
    tx, ty = data.x[::p.path_align_point_step], data.y[::p.path_align_point_step]
    if tx.shape[0] < 2:
        return zero
    traj_dist = _cumsum0(_dist(np.diff(tx, axis=0), np.diff(ty, axis=0)))
    k = closest_path_points(path_dist, traj_dist)
    d = _dist(px[k] - tx[1:], py[k] - ty[1:])
    out: F32 = (np.float32(p.path_align_weight) * d.mean(axis=0)).astype(np.float32)
    return out


def path_angle_cost(data: CriticData, p: MppiParams) -> F32:
    """PathAngleCritic, mode 0 (forward preference)."""
    k = min(_furthest(data) + p.path_angle_offset, len(data.px) - 1)
    gx, gy = float(data.px[k]), float(data.py[k])
    pose = data.pose
    yaw_to = math.atan2(gy - float(pose[1]), gx - float(pose[0]))
    if abs(float(shortest_angular_distance(yaw_to, float(pose[2])))) < p.path_angle_max_angle:
        return np.zeros(data.vx.shape[1], dtype=np.float32)
    between = np.arctan2(np.float32(gy) - data.y[-1], np.float32(gx) - data.x[-1])
    return (np.float32(p.path_angle_weight) * np.abs(shortest_angular_distance(data.yaws[-1], between))).astype(np.float32)


# --------------------------------------------------------------------------- the controller


class Mppi:
    """MPPIController (no costmap): :class:`PathFollower`."""

    def __init__(self, robot: RobotParams, params: MppiParams, name: str = "mppi") -> None:
        self.robot, self.p, self.name = robot, params, name
        self.period_s = params.model_dt  # setOffset: the period equals model_dt, the sequence shifts
        self.goal_checker = GoalChecker(GoalTolerance(params.xy_goal_tolerance, params.yaw_goal_tolerance))
        rng = np.random.default_rng(params.seed)
        shape = (params.time_steps, params.batch_size)  # time-major: each step one contiguous row
        # NoiseGenerator: drawn once, reused every cycle (regenerate_noises false)
        self.noise_vx = rng.normal(0.0, params.vx_std, shape).astype(np.float32)
        self.noise_wz = rng.normal(0.0, params.wz_std, shape).astype(np.float32)
        self._plan: FloatArray = np.zeros((0, 3))
        self._goal_reached = False
        self.reset()

    def reset(self) -> None:
        t = self.p.time_steps
        self.u_vx = np.zeros(t, dtype=np.float32)
        self.u_wz = np.zeros(t, dtype=np.float32)
        self.history = np.zeros((4, 2), dtype=np.float32)  # control_history_: vx, wz
        self._goal_reached = False
        self.goal_checker.reset()

    def set_plan(self, path: FloatArray) -> None:
        self._plan = np.asarray(path, dtype=float).copy()
        self.reset()

    def step(self, error: FloatArray, reference: ReferenceState, slip: SlipEstimate) -> ControlOutput:
        return not_a_path_step(self.name)

    def transform_path(self, pose: FloatArray) -> FloatArray:
        """PathHandler::transformPath: from the closest pose (searched within
        max_robot_pose_search_dist along the path) on for prune_distance; the passed part
        pruned. The odom frame is the costmap's global frame: no transform."""
        plan = self._plan
        ub = first_after_integrated_distance(plan, 0, self.p.max_robot_pose_search_dist)
        d = np.hypot(plan[:ub, 0] - pose[0], plan[:ub, 1] - pose[1])
        closest = int(np.argmin(d)) if ub > 0 else 0
        end = first_after_integrated_distance(plan, closest, self.p.prune_distance)
        self._plan = plan[closest:]
        return plan[closest:end]

    def optimize(self, pose: FloatArray, v0: float, w0: float, path: FloatArray, goal: FloatArray) -> dict[str, float]:
        """One iteration: sample, propagate, integrate, score, update u, constrain."""
        p = self.p
        cvx = self.u_vx[:, None] + self.noise_vx
        cwz = self.u_wz[:, None] + self.noise_wz
        vx, wz = propagate(cvx, cwz, v0, w0, p)
        x, y, yaws = integrate(vx, wz, pose, p.model_dt)
        data = CriticData(vx, wz, x, y, yaws, path[:, 0].astype(np.float32), path[:, 1].astype(np.float32),
                          path[:, 2].astype(np.float32), pose, goal,
                          goal_armed=goal_armed(self._plan, self.p.prune_distance))
        costs = critic_costs(data, p)
        # control cost on the (clamped) noises
        costs += np.float32(p.gamma / p.vx_std ** 2) * (self.u_vx @ (cvx - self.u_vx[:, None]))
        costs += np.float32(p.gamma / p.wz_std ** 2) * (self.u_wz @ (cwz - self.u_wz[:, None]))
        _, self.u_vx, self.u_wz = softmax_update(costs, cvx, cwz, p.temperature)
        self.constrain()
        return {"cost_min": float(costs.min()), "furthest_index": float(data.furthest if data.furthest is not None else -1)}

    def constrain(self) -> None:
        """applyControlSequenceConstraints (DiffDrive)."""
        p = self.p
        u, w = np.clip(self.u_vx, p.vx_min, p.vx_max), np.clip(self.u_wz, -p.wz_max, p.wz_max)
        hi, lo, dw = p.model_dt * p.ax_max, p.model_dt * p.ax_min, p.model_dt * p.az_max
        ul, wl = u.tolist(), w.tolist()
        for i in range(1, len(ul)):
            last = ul[i - 1]
            ul[i] = min(max(ul[i], last + lo), last + hi) if last > 0 else min(max(ul[i], last - hi), last - lo)
            wl[i] = min(max(wl[i], wl[i - 1] - dw), wl[i - 1] + dw)
        self.u_vx, self.u_wz = np.asarray(ul, dtype=np.float32), np.asarray(wl, dtype=np.float32)

    def command(self, pose: FloatArray, v0: float, w0: float) -> tuple[float, float, dict[str, float]]:
        """evalControl: optimise, smooth, take u[1], shift."""
        goal = self._plan[-1].copy()
        path = self.transform_path(pose)
        diag = self.optimize(pose, v0, w0, path, goal)
        self.u_vx = savitzky_golay(self.u_vx, self.history[:, 0])
        self.u_wz = savitzky_golay(self.u_wz, self.history[:, 1])
        off = 1  # shift_control_sequence: the period equals model_dt
        v, w = float(self.u_vx[off]), float(self.u_wz[off])
        self.history = np.vstack([self.history[1:], [[v, w]]]).astype(np.float32)
        self.u_vx = np.append(self.u_vx[1:], self.u_vx[-1]).astype(np.float32)
        self.u_wz = np.append(self.u_wz[1:], self.u_wz[-1]).astype(np.float32)
        return v, w, diag

    def follow(self, pose: FloatArray, v: float, omega: float) -> ControlOutput:
        if len(self._plan) == 0:
            return ControlOutput(0.0, 0.0, status="no_plan")
        pose = np.asarray(pose, dtype=float)
        armed = goal_armed(self._plan, self.p.max_robot_pose_search_dist)
        if self._goal_reached or (armed and self.goal_checker.is_goal_reached(pose, self._plan[-1])):
            self._goal_reached = True
            return ControlOutput(0.0, 0.0, status="goal_reached", diagnostics={"goal_reached": 1.0})
        vc, wc, diag = self.command(pose, v, omega)
        return twist_output(self.robot, vc, wc, "ok", diag)


def make_mppi(ctx: ControllerContext) -> Mppi:
    return Mppi(ctx.robot, section_params(ctx, MppiParams, "mppi_controller"), name="mppi")


def make_mppi_tuned(ctx: ControllerContext) -> Mppi:
    return Mppi(ctx.robot, section_params(ctx, MppiParams, "mppi_tuned_controller"), name="mppi-tuned")


__all__ = [
    "SAVGOL_9",
    "CriticData",
    "Mppi",
    "MppiParams",
    "closest_path_points",
    "critic_costs",
    "furthest_reached",
    "integrate",
    "make_mppi",
    "make_mppi_tuned",
    "propagate",
    "savitzky_golay",
    "shortest_angular_distance",
    "softmax_update",
    "suffix_argmin",
]
