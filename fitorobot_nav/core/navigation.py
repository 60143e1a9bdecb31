"""Nav2's goal and progress checks and a run's navigation outcome.

The two checkers follow nav2_controller's plugins (navigation2, Jazzy):

- :class:`GoalChecker` is ``SimpleGoalChecker``: the goal is reached when the robot is
  within ``xy_goal_tolerance`` of the goal position and within ``yaw_goal_tolerance`` of its
  heading; ``stateful`` latches the position test once it has passed (so a robot turning
  on the spot at the goal under localisation jitter is not asked to re-enter the window).
  ``path_length_tolerance`` is the gate Nav2 added after Jazzy (Kilted): while more than
  that length of the path is still ahead, the goal is not checked at all. Without it a
  path whose end lies near its start (the book's circle) would "reach" its goal at t = 0.
- :class:`ProgressChecker` is ``SimpleProgressChecker``: the robot must move more than
  ``required_movement_radius`` from a baseline pose within ``movement_time_allowance``;
  every time it does, the baseline moves to the current pose and the clock restarts.

Error names and codes are those of nav2_msgs/action/FollowPath's result (Jazzy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fitorobot_nav.core.models import wrap_angle

# nav2_msgs/action/FollowPath result codes (Jazzy)
NONE = 0
INVALID_PATH = 103
PATIENCE_EXCEEDED = 104
FAILED_TO_MAKE_PROGRESS = 105

#: outcome name -> (Nav2 error code, Nav2 error name). A run that ends (its duration) before
#: either checker decides has "timed_out": Nav2's controller server has no code for a caller's
#: time limit; the nearest, reported beside it, is PATIENCE_EXCEEDED (the BT navigator's
#: patience with the controller).
OUTCOMES: dict[str, tuple[int, str]] = {
    "goal_reached": (NONE, "NONE"),
    "failed_to_make_progress": (FAILED_TO_MAKE_PROGRESS, "FAILED_TO_MAKE_PROGRESS"),
    "timed_out": (PATIENCE_EXCEEDED, "PATIENCE_EXCEEDED"),
}
#: the planner node's numeric outcome (its /node_status counter ``outcome``)
OUTCOME_CODES = {"running": 0.0, "goal_reached": 1.0, "failed_to_make_progress": 2.0}
OUTCOME_BY_CODE = {v: k for k, v in OUTCOME_CODES.items()}


@dataclass(frozen=True)
class GoalCheckerParams:
    xy_goal_tolerance: float = field(default=0.25, metadata={"range": (0.0, 100.0), "doc": "goal reached within this distance of the goal position [m] (Nav2 SimpleGoalChecker default)"})
    yaw_goal_tolerance: float = field(default=0.25, metadata={"range": (0.0, 6.3), "doc": "... and within this heading error [rad] (Nav2 default)"})
    stateful: bool = field(default=True, metadata={"doc": "once within xy_goal_tolerance, the position test stays passed (Nav2 default true)"})
    path_length_tolerance: float = field(default=1.0, metadata={"range": (0.0, 1.0e5), "doc": "the goal is not checked while more than this length of the path is ahead of the robot (its nearest point, searched forward from its last progress, as Nav2 prunes the plan) [m] (Nav2 after Jazzy, default 1.0)"})


@dataclass(frozen=True)
class ProgressCheckerParams:
    required_movement_radius: float = field(default=0.5, metadata={"range": (0.0, 100.0), "doc": "the robot must move more than this from its baseline pose ... [m] (Nav2 SimpleProgressChecker default)"})
    movement_time_allowance: float = field(default=10.0, metadata={"range": (0.01, 3600.0), "doc": "... within this time, else it failed to make progress [s] (Nav2 default)"})


class GoalChecker:
    """Nav2's SimpleGoalChecker (see the module docstring)."""

    def __init__(self, params: GoalCheckerParams) -> None:
        self.params = params
        self.check_xy = True

    def reset(self) -> None:
        self.check_xy = True

    def is_goal_reached(self, pose: tuple[float, float, float], goal: tuple[float, float, float],
                        path_ahead_m: float = 0.0) -> bool:
        p = self.params
        if path_ahead_m > p.path_length_tolerance:
            return False
        if self.check_xy:
            dx, dy = pose[0] - goal[0], pose[1] - goal[1]
            if dx * dx + dy * dy > p.xy_goal_tolerance ** 2:
                return False
            if p.stateful:
                self.check_xy = False
        return abs(float(wrap_angle(goal[2] - pose[2]))) <= p.yaw_goal_tolerance


class ProgressChecker:
    """Nav2's SimpleProgressChecker: ``check`` is False once the robot has stayed within
    ``required_movement_radius`` of its baseline for longer than ``movement_time_allowance``."""

    def __init__(self, params: ProgressCheckerParams) -> None:
        self.params = params
        self.baseline: tuple[float, float] | None = None
        self.baseline_t = 0.0

    def reset(self) -> None:
        self.baseline = None

    def check(self, x: float, y: float, t: float) -> bool:
        if self.baseline is None or math.hypot(x - self.baseline[0], y - self.baseline[1]) > self.params.required_movement_radius:
            self.baseline, self.baseline_t = (x, y), t
            return True
        return not (t - self.baseline_t > self.params.movement_time_allowance)


#: how far ahead of its last progress the robot's nearest path sample is looked for [m]
PROGRESS_WINDOW_M = 2.0


def path_progress(s: np.ndarray, x: np.ndarray, y: np.ndarray, px: float, py: float, k0: int,
                  window_m: float = PROGRESS_WINDOW_M) -> int:
    """The robot's progress along a path sampled by arc length ``s``, as Nav2's controllers prune
    the plan: the sample closest to (px, py) among those from the last progress ``k0`` to
    ``window_m`` of path ahead of it. It only moves forward, so the end of a path that returns to
    its start is not the robot's nearest point at t = 0; ``s[-1] - s[k]`` is the path ahead that
    the goal checker's ``path_length_tolerance`` tests."""
    k1 = max(k0 + 1, int(np.searchsorted(s, s[k0] + window_m, side="right")))
    d2 = (x[k0:k1] - px) ** 2 + (y[k0:k1] - py) ** 2
    return k0 + int(np.argmin(d2))
