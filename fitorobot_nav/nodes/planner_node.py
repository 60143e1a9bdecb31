"""Layer 1 planner node: publishes the reference robot on /reference.

/reference is nav_msgs/Odometry: pose = reference pose (2.7), twist.linear.x = v^rf,
twist.angular.z = omega^rf (2.8). The trajectory is planned before the run (a scripted
scenario, a path or a goal); controllers that need the future reference get the planner
core's preview. During the run /plan (nav_msgs/Path) and /goal_pose
(geometry_msgs/PoseStamped) replace it, re-planned from the current reference state
(docs/planning.md). The path followed is published on ``path_topic`` (/planner/path,
transient local, its poses stamped with their reference times). Nav2's goal and progress
checkers run on /odom; the outcome is the ``outcome`` counter on /node_status.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fitorobot_msgs_py import Odometry, Point, Pose, PoseStamped, quaternion_from_yaw, yaw_from_quaternion
from fitorobot_msgs_py import Path as NavPath
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.navigation import (
    OUTCOME_CODES,
    GoalChecker,
    GoalCheckerParams,
    ProgressChecker,
    ProgressCheckerParams,
)
from fitorobot_nav.core.path_planner import (
    PathError,
    PathPlan,
    PathStart,
    plan_goal,
    plan_path,
    plan_scenario,
    validate_points,
)
from fitorobot_nav.core.planning import PathLimits, Scenario, Segment, Trajectory, plan
from fitorobot_nav.nodes.common import (
    RejectCounter,
    StatusReporter,
    header,
    node_parameters,
    odometry_msg,
    pose_of,
    require,
    subscribe_finite,
)
from fitorobot_nav.params import ConfigError, from_mapping, to_mapping
from fitorobot_nav.runtime.api import QOS_LATCHED, NodeHandle


@dataclass(frozen=True)
class PlannerNodeParams:
    rate_hz: float = field(default=20.0, metadata={"range": (0.1, 1000.0), "doc": "rate of /reference [Hz]"})
    grid_dt: float = field(default=0.01, metadata={"range": (1e-4, 0.1), "doc": "time grid of the planned reference [s]"})
    path: PathLimits = field(default_factory=PathLimits)
    goal_checker: GoalCheckerParams = field(default_factory=GoalCheckerParams)
    progress_checker: ProgressCheckerParams = field(default_factory=ProgressCheckerParams)
    path_topic: str = field(default="/planner/path", metadata={"doc": "topic of the path the planner follows (nav_msgs/Path, transient local; /plan is its input, as in Nav2 where /plan is the planner server's output)"})
    path_spacing_m: float = field(default=0.1, metadata={"range": (0.01, 10.0), "doc": "spacing of the poses published on path_topic [m]"})


@dataclass(frozen=True)
class FollowedPath:
    """The curve the reference follows: samples by arc length with their reference times
    (absolute, run time) and where it ends."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    t: np.ndarray

    @staticmethod
    def of(trajectory: Trajectory, t0: float = 0.0, plan: PathPlan | None = None) -> FollowedPath:
        if plan is not None:
            return FollowedPath(plan.s, plan.x, plan.y, plan.theta, plan.t + t0)
        p = trajectory.pose
        step = np.hypot(*np.diff(p[:, :2], axis=0).T)
        return FollowedPath(np.concatenate([[0.0], np.cumsum(step)]), p[:, 0], p[:, 1], p[:, 2], trajectory.t + t0)

    def remaining_m(self, t: float) -> float:
        return float(self.s[-1] - np.interp(t, self.t, self.s))

    def goal(self) -> tuple[float, float, float]:
        return float(self.x[-1]), float(self.y[-1]), float(self.theta[-1])

    def message(self, stamp: float, spacing: float) -> NavPath:
        n = max(2, int(self.s[-1] / spacing) + 1)
        idx = np.unique(np.concatenate([np.searchsorted(self.s, np.linspace(0.0, self.s[-1], n)).clip(0, len(self.s) - 1),
                                        [len(self.s) - 1]]))
        poses = [PoseStamped(header=header(float(self.t[k]), "world"),
                             pose=Pose(position=Point(x=float(self.x[k]), y=float(self.y[k]), z=0.0),
                                       orientation=quaternion_from_yaw(float(self.theta[k])))) for k in idx]
        return NavPath(header=header(stamp, "world"), poses=poses)


class PlannerNode:
    """Publishes the reference; takes /plan (a new path) and /goal_pose (a new goal) during
    the run, re-planned from the current reference state; runs Nav2's goal and progress
    checkers on the estimate (/odom) and reports the outcome on /node_status."""

    def __init__(self, node: NodeHandle, params: PlannerNodeParams, trajectory: Trajectory,
                 plan: PathPlan | None = None) -> None:
        self.node, self.params, self.trajectory = node, params, trajectory
        self.t0 = 0.0
        self.b = trajectory.b
        self.followed = FollowedPath.of(trajectory, 0.0, plan)
        self.pub = node.create_publisher(Odometry, "/reference")
        self.pub_path = node.create_publisher(NavPath, params.path_topic, QOS_LATCHED)
        self.rejected = RejectCounter()
        self.status = StatusReporter(node, self.rejected)
        self.goal_checker = GoalChecker(params.goal_checker)
        self.progress_checker = ProgressChecker(params.progress_checker)
        self.outcome = "running"
        self.estimate: np.ndarray | None = None
        self.replans = 0
        self.refused = 0
        node.create_subscription(NavPath, "/plan", self._on_plan)
        node.create_subscription(PoseStamped, "/goal_pose", self._on_goal)
        subscribe_finite(node, Odometry, "/odom", self._on_odom, self.rejected)
        self._report()
        self.pub_path.publish(self.followed.message(node.now(), params.path_spacing_m))
        self.timer = node.create_timer(1.0 / params.rate_hz, self._tick)
        self._tick()

    # -- the reference and the checkers
    def _tick(self) -> None:
        t = self.node.now()
        r = self.trajectory.state(t - self.t0)
        self.pub.publish(odometry_msg(t, r.pose, r.v(), r.omega(self.b), frame_id="world",
                                      child_frame_id="reference"))
        if self.outcome == "running" and self.estimate is not None:
            e = self.estimate
            pose = (float(e[0]), float(e[1]), float(e[2]))
            if self.goal_checker.is_goal_reached(pose, self.followed.goal(), self.followed.remaining_m(t)):
                self._finish("goal_reached", t)
            elif not self.progress_checker.check(pose[0], pose[1], t):
                self._finish("failed_to_make_progress", t)

    def _finish(self, outcome: str, t: float) -> None:
        self.outcome = outcome
        self.node.log("info" if outcome == "goal_reached" else "warn", f"{outcome} at t = {t:.2f} s")
        self._report(t)

    def _report(self, t: float = -1.0) -> None:
        st = self.status
        st.counters.update(outcome=OUTCOME_CODES[self.outcome], outcome_t=float(t), replans=float(self.replans),
                           refused_plans=float(self.refused))
        gx, gy, gth = self.followed.goal()
        st.counters.update(goal_x=gx, goal_y=gy, goal_theta=gth)
        st.publish()

    def _on_odom(self, msg: Odometry) -> None:
        self.estimate = pose_of(msg)

    # -- new paths and goals
    def _start_state(self, t: float) -> PathStart:
        """Where a re-plan starts: the reference robot now (pose, speed, curvature); at rest
        after its plan ended, the estimate (a new start from rest where the robot is)."""
        r = self.trajectory.state(t - self.t0)
        v, w = r.v(), r.omega(self.b)
        if v > 1e-3:
            return PathStart(r.x, r.y, r.theta, v, w / v)
        e = self.estimate if self.estimate is not None else r.pose
        return PathStart(float(e[0]), float(e[1]), float(e[2]))

    def _adopt(self, plan: PathPlan, t: float, what: str) -> None:
        self.trajectory, self.t0 = plan.trajectory, t
        self.followed = FollowedPath.of(plan.trajectory, t, plan)
        self.goal_checker.reset()
        self.progress_checker.reset()
        self.outcome = "running"
        self.replans += 1
        self.node.log("info", f"{what}: re-planned at t = {t:.2f} s, {plan.length_m:.1f} m to "
                              f"({plan.x[-1]:.2f}, {plan.y[-1]:.2f})" +
                      "".join(f"; corner at point {c.index} smoothed ({c.deviation_m:.2f} m)" for c in plan.smoothed))
        self._report()
        self.pub_path.publish(self.followed.message(t, self.params.path_spacing_m))

    def _refuse(self, what: str, exc: Exception) -> None:
        self.refused += 1
        self.node.log("warn", f"{what} refused: {exc}")
        self._report()

    def _on_plan(self, msg: NavPath) -> None:
        t = self.node.now()
        pts = np.asarray([[p.pose.position.x, p.pose.position.y] for p in msg.poses], dtype=float).reshape(-1, 2)
        try:
            validate_points(pts, "/plan")
            plan = plan_path(pts, self.params.path, self.b, self.params.grid_dt, start=self._start_state(t), name="plan")
        except (PathError, ValueError) as exc:
            self._refuse("/plan", exc)
            return
        self._adopt(plan, t, "/plan")

    def _on_goal(self, msg: PoseStamped) -> None:
        t = self.node.now()
        p = msg.pose
        goal = (float(p.position.x), float(p.position.y), float(yaw_from_quaternion(p.orientation)))
        try:
            plan = plan_goal(self._start_state(t), goal, self.params.path, self.b, self.params.grid_dt, name="goal")
        except (PathError, ValueError) as exc:
            self._refuse("/goal_pose", exc)
            return
        self._adopt(plan, t, "/goal_pose")


#: the path the planner follows, for Nav2's path followers (the default of
#: PlannerNodeParams.path_topic; /plan is the planner's input, a user's new path)
PATH_TOPIC = "/planner/path"


def scenario_parameters(scenario: Scenario) -> dict[str, Any]:
    """A scenario as ROS 2 parameters (parallel arrays: every value a valid parameter type;
    a waypoint without its own speed has speed -1)."""
    seg = scenario.segments
    out: dict[str, Any] = {"name": scenario.name, "accel": float(scenario.accel),
                           "start_pose": [float(v) for v in scenario.start_pose],
                           "v_r": [s.v_r for s in seg], "v_l": [s.v_l for s in seg],
                           "length_m": [s.length_m for s in seg], "angle_deg": [s.angle_deg for s in seg]}
    if scenario.waypoints or scenario.goal is not None:
        wp = scenario.waypoints
        out.update(waypoints_x=[float(p[0]) for p in wp], waypoints_y=[float(p[1]) for p in wp],
                   waypoints_speed=[float(p[2]) if math.isfinite(p[2]) else -1.0 for p in wp],
                   goal=[float(v) for v in scenario.goal] if scenario.goal is not None else [],
                   limits=to_mapping(scenario.limits), path_source=scenario.path_source)
    return out


def scenario_from_parameters(p: Mapping[str, Any]) -> Scenario:
    try:
        cols = [list(p[k]) for k in ("v_r", "v_l", "length_m", "angle_deg")]
        if len({len(c) for c in cols}) != 1:
            raise ValueError("v_r, v_l, length_m and angle_deg must have the same length")
        segs = tuple(Segment(float(a), float(b), float(c), float(d)) for a, b, c, d in zip(*cols))
        start = tuple(float(v) for v in p.get("start_pose", (0.0, 0.0, 0.0)))
        wp = tuple((float(x), float(y), float(v) if float(v) > 0 else math.nan)
                   for x, y, v in zip(p.get("waypoints_x", ()), p.get("waypoints_y", ()), p.get("waypoints_speed", ())))
        goal = tuple(float(v) for v in p.get("goal", ())) or None
        limits = from_mapping(PathLimits, p.get("limits") or {}, where="scenario.limits")
        return Scenario(name=str(p.get("name", "scenario")), segments=segs, accel=float(p.get("accel", 0.5)),
                        start_pose=start, waypoints=wp, goal=goal, limits=limits,  # type: ignore[arg-type]
                        path_source=str(p.get("path_source", "")))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"parameter 'scenario' is not a valid scenario: {exc}") from None


def trajectory_from_parameters(p: Mapping[str, Any] | None, b: float, grid_dt: float) -> Trajectory:
    """The planned reference from the ``scenario`` parameter (planned in each node that
    needs it: deterministic, so the planner and the controller's preview agree)."""
    return plan(scenario_from_parameters(require(p, "scenario")), b, grid_dt)


def make_node(node: NodeHandle) -> PlannerNode:
    """Factory: the node's own section plus ``robot`` and ``scenario``."""
    params, x = node_parameters(node, PlannerNodeParams, {"robot": RobotParams, "scenario": None})
    scenario = scenario_from_parameters(require(x["scenario"], "scenario"))
    b = x["robot"].b
    if scenario.waypoints or scenario.goal is not None:
        path_plan = plan_scenario(scenario, b, params.grid_dt)
        return PlannerNode(node, params, path_plan.trajectory, path_plan)
    return PlannerNode(node, params, plan(scenario, b, params.grid_dt))
