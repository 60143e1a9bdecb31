"""Nav2's Regulated Pure Pursuit (nav2_regulated_pure_pursuit_controller, Jazzy f4108e5b),
re-implemented without a costmap (docs/nav2.md).

One cycle (``computeVelocityCommands``): prune the path to the pose closest to the robot
within ``max_robot_pose_search_dist`` and transform the part within the local costmap's
extent to the robot frame (path_handler.cpp); lookahead L fixed or |v_odom| * lookahead_time
clamped; the carrot where the circle of radius L cuts the path (circleSegmentIntersection);
curvature 2y / (x^2 + y^2); rotate to the goal heading once inside the goal's xy tolerance,
rotate in place when the carrot is more than rotate_to_heading_min_angle off the heading;
otherwise v regulated by curvature below regulated_linear_scaling_min_radius, floored at
regulated_linear_scaling_min_speed, scaled on approach to the goal, clamped to
[0, desired_linear_vel], and omega = v * curvature. No slip, no acceleration limit on v
(Jazzy has none). Left out: the cost regulation and the collision check (they need a costmap;
with free space both are identities).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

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
    to_base_frame,
    twist_output,
)
from fitorobot_nav.core.models import RobotParams


@dataclass(frozen=True)
class RppParams:
    """Nav2 Jazzy's defaults (parameter_handler.cpp). Every speed is within this robot's limits:
    |v| + b/2 |omega| <= 0.5 + 0.25 * 1.8 = 0.95 m/s per track against robot.v_max 2 m/s."""

    controller_frequency: float = field(default=20.0, metadata={"range": (1.0, 100.0), "doc": "cycles per second (Nav2 controller_server's controller_frequency; this follower ignores controller.period_s) [Hz]"})
    desired_linear_vel: float = field(default=0.5, metadata={"range": (0.01, 2.0), "doc": "cruise speed [m/s] (Nav2 default)"})
    lookahead_dist: float = field(default=0.6, metadata={"range": (0.05, 10.0), "doc": "fixed lookahead distance [m]"})
    min_lookahead_dist: float = field(default=0.3, metadata={"range": (0.05, 10.0), "doc": "velocity-scaled lookahead: lower clamp [m]"})
    max_lookahead_dist: float = field(default=0.9, metadata={"range": (0.05, 10.0), "doc": "velocity-scaled lookahead: upper clamp [m]"})
    lookahead_time: float = field(default=1.5, metadata={"range": (0.01, 20.0), "doc": "velocity-scaled lookahead: |v_odom| times this [s]"})
    use_velocity_scaled_lookahead_dist: bool = field(default=False, metadata={"doc": "lookahead |v| * lookahead_time clamped, instead of lookahead_dist"})
    rotate_to_heading_angular_vel: float = field(default=1.8, metadata={"range": (0.01, 8.0), "doc": "yaw rate of a rotation in place [rad/s]"})
    use_rotate_to_heading: bool = field(default=True, metadata={"doc": "rotate in place towards the path and, at the goal, to its heading"})
    rotate_to_heading_min_angle: float = field(default=0.785, metadata={"range": (0.0, 3.1416), "doc": "rotate in place when the carrot is further off the heading [rad]"})
    max_angular_accel: float = field(default=3.2, metadata={"range": (0.01, 100.0), "doc": "angular acceleration limit of a rotation in place [rad/s^2]"})
    approach_velocity_scaling_dist: float = field(default=0.6, metadata={"range": (0.0, 10.0), "doc": "slow down when the remaining path is shorter [m]"})
    min_approach_linear_velocity: float = field(default=0.05, metadata={"range": (0.0, 2.0), "doc": "speed floor of the approach scaling [m/s]"})
    use_regulated_linear_velocity_scaling: bool = field(default=True, metadata={"doc": "slow down on curvature"})
    regulated_linear_scaling_min_radius: float = field(default=0.90, metadata={"range": (0.01, 100.0), "doc": "curvature regulation below this radius: v * r / r_min [m]"})
    regulated_linear_scaling_min_speed: float = field(default=0.25, metadata={"range": (0.0, 2.0), "doc": "floor of the regulated speed [m/s]"})
    max_robot_pose_search_dist: float = field(default=1.5, metadata={"range": (0.1, 100.0), "doc": "search the closest path pose this far along the path [m] (Nav2: half the 3 m local costmap)"})
    max_costmap_extent: float = field(default=1.5, metadata={"range": (0.1, 100.0), "doc": "path poses further from the robot are dropped [m] (half the local costmap)"})
    xy_goal_tolerance: float = field(default=0.25, metadata={"range": (0.001, 10.0), "doc": "goal checker xy tolerance [m] (SimpleGoalChecker)"})
    yaw_goal_tolerance: float = field(default=0.25, metadata={"range": (0.001, 6.3), "doc": "goal checker yaw tolerance [rad]"})

    def __post_init__(self) -> None:
        if not self.min_lookahead_dist <= self.max_lookahead_dist:
            raise ValueError(f"min_lookahead_dist {self.min_lookahead_dist} > max_lookahead_dist {self.max_lookahead_dist}")


def circle_segment_intersection(p1: tuple[float, float], p2: tuple[float, float], r: float) -> tuple[float, float]:
    """circleSegmentIntersection: where the segment p1 (inside) -> p2 (outside) crosses the
    circle of radius r about the origin (the closed form of the Jazzy source)."""
    x1, y1 = p1
    x2, y2 = p2
    dx, dy = x2 - x1, y2 - y1
    dr2 = dx * dx + dy * dy
    d = x1 * y2 - x2 * y1
    dd = (x2 * x2 + y2 * y2) - (x1 * x1 + y1 * y1)
    sq = math.sqrt(max(r * r * dr2 - d * d, 0.0))
    sg = math.copysign(1.0, dd)
    return (d * dy + sg * dx * sq) / dr2, (-d * dx + sg * dy * sq) / dr2


def lookahead_point(lookahead: float, path: FloatArray) -> tuple[float, float]:
    """getLookAheadPoint (interpolate_after_goal false): the first pose at least ``lookahead``
    from the robot, the exact circle crossing on the segment before it; else the last pose."""
    d = np.hypot(path[:, 0], path[:, 1])
    far = np.nonzero(d >= lookahead)[0]
    if len(far) == 0:
        return float(path[-1, 0]), float(path[-1, 1])
    k = int(far[0])
    if k == 0:
        return float(path[0, 0]), float(path[0, 1])
    return circle_segment_intersection((float(path[k - 1, 0]), float(path[k - 1, 1])),
                                       (float(path[k, 0]), float(path[k, 1])), lookahead)


def curvature(x: float, y: float) -> float:
    """calculateCurvature: 2y / (x^2 + y^2), 0 for a carrot within sqrt(0.001) m."""
    d2 = x * x + y * y
    return 2.0 * y / d2 if d2 > 0.001 else 0.0


def curvature_constraint(v: float, kappa: float, min_radius: float) -> float:
    """heuristics::curvatureConstraint: v (1 - |r - r_min| / r_min) = v r / r_min below r_min."""
    radius = abs(1.0 / kappa) if kappa != 0.0 else math.inf
    return v * (1.0 - abs(radius - min_radius) / min_radius) if radius < min_radius else v


def approach_velocity_constraint(v: float, path: FloatArray, min_v: float, scaling_dist: float) -> float:
    """heuristics::approachVelocityConstraint on the transformed path (robot frame)."""
    remaining = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T))) if len(path) > 1 else 0.0
    scale = math.hypot(float(path[-1, 0]), float(path[-1, 1])) / scaling_dist if remaining < scaling_dist else 1.0
    return min(v, max(v * scale, min_v))


class RegulatedPurePursuit:
    """RegulatedPurePursuitController (no costmap): :class:`PathFollower`."""

    def __init__(self, robot: RobotParams, params: RppParams, name: str = "rpp") -> None:
        self.robot, self.p, self.name = robot, params, name
        self.period_s = 1.0 / params.controller_frequency
        self.goal_checker = GoalChecker(GoalTolerance(params.xy_goal_tolerance, params.yaw_goal_tolerance))
        self._plan: FloatArray = np.zeros((0, 3))
        self._goal: FloatArray = np.zeros(3)
        self._has_reached_xy = False
        self._goal_reached = False

    def reset(self) -> None:
        self._has_reached_xy = False
        self._goal_reached = False
        self.goal_checker.reset()

    def set_plan(self, path: FloatArray) -> None:
        """setPlan: a new global plan (has_reached_xy_tolerance_ cleared)."""
        self._plan = np.asarray(path, dtype=float).copy()
        self._goal = self._plan[-1].copy()
        self.reset()

    def step(self, error: FloatArray, reference: ReferenceState, slip: SlipEstimate) -> ControlOutput:
        return not_a_path_step(self.name)

    def transform_plan(self, pose: FloatArray) -> FloatArray:
        """PathHandler::transformGlobalPlan: prune to the closest pose, keep what lies within
        the costmap's extent, in the robot frame."""
        plan = self._plan
        n = len(plan)
        ub = first_after_integrated_distance(plan, 0, self.p.max_robot_pose_search_dist)
        d = np.hypot(plan[:ub, 0] - pose[0], plan[:ub, 1] - pose[1])
        begin = int(np.argmin(d)) if ub > 0 else 0
        # keep two poses for the end-of-path direction (the source's prev(prev(upper bound)))
        if ub != 0 and n > 1 and begin == ub - 1:
            begin = max(ub - 2, 0)
        rest = np.hypot(plan[begin:, 0] - pose[0], plan[begin:, 1] - pose[1])
        out = np.nonzero(rest > self.p.max_costmap_extent)[0]
        end = n if len(out) == 0 else begin + int(out[0])
        self._plan = plan[begin:]
        return to_base_frame(plan[begin:end], pose)

    def lookahead(self, v_odom: float) -> float:
        p = self.p
        if p.use_velocity_scaled_lookahead_dist:
            return min(max(abs(v_odom) * p.lookahead_time, p.min_lookahead_dist), p.max_lookahead_dist)
        return p.lookahead_dist

    def rotate_to_heading(self, angle: float, omega_odom: float) -> tuple[float, float]:
        """rotateToHeading: v = 0, omega = sign * rotate_to_heading_angular_vel, accel-limited,
        and no faster than what stops within the angle left."""
        p = self.p
        sign = 1.0 if angle > 0.0 else -1.0
        w = sign * p.rotate_to_heading_angular_vel
        dt = self.period_s
        w = min(max(w, omega_odom - p.max_angular_accel * dt), omega_odom + p.max_angular_accel * dt)
        w_stop = math.sqrt(2.0 * p.max_angular_accel * abs(angle))
        if abs(w) > w_stop:
            w = sign * w_stop
        return 0.0, w

    def command(self, pose: FloatArray, v_odom: float, omega_odom: float) -> tuple[float, float, str, dict[str, float]]:
        """computeVelocityCommands: (v, omega, status, diagnostics)."""
        p = self.p
        path = self.transform_plan(pose)
        if len(path) == 0:
            return 0.0, 0.0, "invalid_path", {}
        lookahead = self.lookahead(v_odom)
        cx, cy = lookahead_point(lookahead, path)
        kappa = curvature(cx, cy)
        diag = {"lookahead_m": lookahead, "carrot_x": cx, "carrot_y": cy, "curvature": kappa}
        # shouldRotateToGoalHeading (stateful: once the carrot, the goal, is within the xy tolerance)
        if p.use_rotate_to_heading and not self._has_reached_xy and math.hypot(cx, cy) < p.xy_goal_tolerance:
            self._has_reached_xy = True
        if p.use_rotate_to_heading and self._has_reached_xy:
            v, w = self.rotate_to_heading(float(path[-1, 2]), omega_odom)
            return v, w, "rotate_to_goal_heading", diag
        angle_to_path = math.atan2(cy, cx)
        if p.use_rotate_to_heading and abs(angle_to_path) > p.rotate_to_heading_min_angle:
            v, w = self.rotate_to_heading(angle_to_path, omega_odom)
            return v, w, "rotate_to_path", diag
        v = p.desired_linear_vel
        if p.use_regulated_linear_velocity_scaling:
            v = curvature_constraint(v, kappa, p.regulated_linear_scaling_min_radius)
        v = max(v, p.regulated_linear_scaling_min_speed)
        v = approach_velocity_constraint(v, path, p.min_approach_linear_velocity, p.approach_velocity_scaling_dist)
        v = min(max(abs(v), 0.0), p.desired_linear_vel)
        return v, v * kappa, "ok", diag

    def follow(self, pose: FloatArray, v: float, omega: float) -> ControlOutput:
        if len(self._plan) == 0:
            return ControlOutput(0.0, 0.0, status="no_plan")
        armed = goal_armed(self._plan, self.p.max_robot_pose_search_dist)
        if self._goal_reached or (armed and self.goal_checker.is_goal_reached(pose, self._goal)):
            self._goal_reached = True
            return ControlOutput(0.0, 0.0, status="goal_reached", diagnostics={"goal_reached": 1.0})
        vc, wc, status, diag = self.command(np.asarray(pose, dtype=float), v, omega)
        return twist_output(self.robot, vc, wc, status, diag)


def make_rpp(ctx: ControllerContext) -> RegulatedPurePursuit:
    return RegulatedPurePursuit(ctx.robot, section_params(ctx, RppParams, "rpp_controller"), name="rpp")


def make_rpp_tuned(ctx: ControllerContext) -> RegulatedPurePursuit:
    return RegulatedPurePursuit(ctx.robot, section_params(ctx, RppParams, "rpp_tuned_controller"), name="rpp-tuned")


__all__ = [
    "RegulatedPurePursuit",
    "RppParams",
    "approach_velocity_constraint",
    "circle_segment_intersection",
    "curvature",
    "curvature_constraint",
    "lookahead_point",
    "make_rpp",
    "make_rpp_tuned",
]
