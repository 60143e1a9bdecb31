"""Geometric path followers (Nav2's Regulated Pure Pursuit and MPPI, docs/nav2.md).

Unlike the book's controllers, which track the time-parametrised reference robot (2.7)-(2.9),
a path follower is given the whole geometric path (``nav_msgs/Path`` on ``/plan``), the pose
estimate and the measured twist from ``/odom``, as ``nav2_core::Controller`` is
(``setPlan``, ``computeVelocityCommands(pose, twist, goal_checker)``). It knows no slip.

The goal check is Nav2's ``SimpleGoalChecker`` (xy 0.25 m, yaw 0.25 rad, stateful), run by
the controller server around the controller: once it reports the goal reached the follower
commands a stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.control.base import (
    ControllerContext,
    ControlOutput,
    ReferenceState,
    SlipEstimate,
    saturate_tracks,
)
from fitorobot_nav.core.models import RobotParams, track_speeds
from fitorobot_nav.params import from_mapping

FloatArray = NDArray[np.float64]


@runtime_checkable
class PathFollower(Protocol):
    """A controller that follows a geometric path (what ``nav2_core::Controller`` does)."""

    name: str
    #: the period the follower runs at (Nav2's controller_frequency), not controller.period_s
    period_s: float

    def set_plan(self, path: FloatArray) -> None:
        """The path to follow, (n, 3): x, y [m] and yaw [rad] in the /odom frame."""
        ...

    def follow(self, pose: FloatArray, v: float, omega: float) -> ControlOutput:
        """One control cycle from the pose estimate [x, y, theta] and the measured twist."""
        ...

    def reset(self) -> None:
        ...

    def step(self, error: FloatArray, reference: ReferenceState, slip: SlipEstimate) -> ControlOutput:
        ...


@dataclass(frozen=True)
class GoalTolerance:
    """Nav2's SimpleGoalChecker (nav2_controller/plugins/simple_goal_checker.cpp)."""

    xy: float = 0.25
    yaw: float = 0.25
    stateful: bool = True


class GoalChecker:
    """SimpleGoalChecker: reached when within xy and yaw tolerance; stateful: once the xy
    tolerance is met it is not checked again (only the yaw)."""

    def __init__(self, tol: GoalTolerance) -> None:
        self.tol = tol
        self._xy_reached = False

    def reset(self) -> None:
        self._xy_reached = False

    def is_goal_reached(self, pose: FloatArray, goal: FloatArray) -> bool:
        if not (self.tol.stateful and self._xy_reached):
            if math.hypot(float(pose[0] - goal[0]), float(pose[1] - goal[1])) > self.tol.xy:
                return False
            if self.tol.stateful:
                self._xy_reached = True
        dyaw = math.atan2(math.sin(float(goal[2] - pose[2])), math.cos(float(goal[2] - pose[2])))
        if abs(dyaw) <= self.tol.yaw:
            return True
        return False


def remaining_length(path: FloatArray) -> float:
    """Arc length of a (pruned) path [m]."""
    return float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T))) if len(path) > 1 else 0.0


def goal_armed(path: FloatArray, within: float) -> bool:
    """Whether the goal checker runs this cycle: once the pruned path left is shorter than
    ``within``. Nav2's controller server checks every cycle; on a route that passes close to
    its own end (the book's 375-degree circle passes 0.12 m from it 0.6 m after the start)
    that stops the robot at the start, so the check waits for the path's last stretch
    (docs/nav2.md)."""
    return remaining_length(path) <= within


def path_from_poses(xy: FloatArray, spacing: float = 0.05) -> FloatArray:
    """A path (n, 3) resampled every ``spacing`` m of arc length from dense points (x, y, ...),
    the yaw of each point the direction of the segment leaving it (as Nav2's planners
    orient their poses); the last point keeps the previous yaw."""
    p = np.asarray(xy, dtype=float)[:, :2]
    d = np.hypot(*np.diff(p, axis=0).T)
    keep = np.concatenate([[True], d > 1e-9])
    p = p[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    if len(p) < 2:
        raise ValueError("a path needs two distinct points")
    n = max(int(math.ceil(s[-1] / spacing)), 1)
    si = np.linspace(0.0, s[-1], n + 1)
    x, y = np.interp(si, s, p[:, 0]), np.interp(si, s, p[:, 1])
    yaw = np.arctan2(np.diff(y), np.diff(x))
    return np.column_stack([x, y, np.append(yaw, yaw[-1])])


def first_after_integrated_distance(xy: FloatArray, start: int, dist: float) -> int:
    """nav2_util::geometry_utils::first_after_integrated_distance: the first index after the
    path, from ``start``, has run longer than ``dist``; ``len`` if it never does."""
    n = len(xy)
    if start >= n:
        return n
    seg = np.hypot(*np.diff(xy[start:, :2], axis=0).T)
    over = np.nonzero(np.cumsum(seg) > dist)[0]
    return n if len(over) == 0 else start + int(over[0]) + 1


def to_base_frame(points: FloatArray, pose: FloatArray) -> FloatArray:
    """Path points (n, 3) expressed in the robot's frame at ``pose``."""
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    dx, dy = points[:, 0] - pose[0], points[:, 1] - pose[1]
    yaw = np.arctan2(np.sin(points[:, 2] - pose[2]), np.cos(points[:, 2] - pose[2]))
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, yaw])


P = TypeVar("P")


def section_params(ctx: ControllerContext, cls: type[P], section: str) -> P:
    """A follower's parameters: the resolved configuration's, else the section's defaults."""
    params = getattr(ctx.options.get("config"), "params", None)
    return params if isinstance(params, cls) else from_mapping(cls, {}, section)


def twist_output(robot: RobotParams, v: float, omega: float, status: str, diagnostics: dict[str, float]) -> ControlOutput:
    """A follower's (v, omega) as saturated track set-points (2.8), goal not yet reached."""
    vr, vl = track_speeds(v, omega, robot.b)
    vr_s, vl_s, sat = saturate_tracks(vr, vl, robot.v_max)
    return ControlOutput(vr_s, vl_s, saturated=sat, status=status, diagnostics={**diagnostics, "goal_reached": 0.0})


def not_a_path_step(name: str) -> ControlOutput:
    """What a path follower's ``step`` (the reference-tracking interface) returns: a stop."""
    return ControlOutput(0.0, 0.0, status=f"{name}_needs_path")


__all__ = [
    "GoalChecker",
    "GoalTolerance",
    "PathFollower",
    "first_after_integrated_distance",
    "goal_armed",
    "not_a_path_step",
    "path_from_poses",
    "remaining_length",
    "to_base_frame",
]
