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
    path_progress,
)
from fitorobot_nav.core.path_planner import (
    PathError,
    PathPlan,
    PathStart,
    plan_goal,
    plan_path,
    validate_points,
)
from fitorobot_nav.core.planning import PathLimits, Segment, Trajectory
from fitorobot_nav.nodes.common import (
    NodeParameters,
    RejectCounter,
    StatusReporter,
    header,
    node_inputs,
    odometry_msg,
    pose_of,
    subscribe_finite,
)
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

    def progress(self, x: float, y: float, k0: int) -> int:
        """The robot's progress (a sample index, core.navigation.path_progress)."""
        return path_progress(self.s, self.x, self.y, x, y, k0)

    def ahead_m(self, k: int) -> float:
        """Path length ahead of sample k (Nav2's path_length_tolerance tests this length of the
        pruned plan, from the robot)."""
        return float(self.s[-1] - self.s[k])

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
                 plan: PathPlan | None = None, followed: FollowedPath | None = None) -> None:
        self.node, self.params, self.trajectory = node, params, trajectory
        self.t0 = 0.0
        self.b = trajectory.b
        self.followed = followed if followed is not None else FollowedPath.of(trajectory, 0.0, plan)
        self.k_progress = 0  # the robot's progress along the followed path (a sample index)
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
            self.k_progress = self.followed.progress(pose[0], pose[1], self.k_progress)
            if self.goal_checker.is_goal_reached(pose, self.followed.goal(), self.followed.ahead_m(self.k_progress)):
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
        self.k_progress = 0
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


@dataclass(frozen=True)
class TrajectoryInputs:
    """The planned reference (:class:`~fitorobot_nav.core.planning.Trajectory`) as parameters:
    the run plan plans it once and hands the same samples to the planner and the controller
    (parallel arrays: every value a valid ROS 2 parameter type)."""

    name: str = ""
    dt: float = field(default=0.01, metadata={"range": (1e-4, 0.1)})
    b: float = 0.5  # the robot's track gauge the reference was planned with [m]
    t: tuple[float, ...] = (0.0,)
    x: tuple[float, ...] = (0.0,)
    y: tuple[float, ...] = (0.0,)
    theta: tuple[float, ...] = (0.0,)
    v_r: tuple[float, ...] = (0.0,)
    v_l: tuple[float, ...] = (0.0,)
    segment_index: tuple[int, ...] = ()
    # (v_r, v_l, length_m, angle_deg) of each scenario segment
    segments: tuple[tuple[float, float, float, float], ...] = ()

    def __post_init__(self) -> None:
        n = len(self.t)
        if not n or any(len(a) != n for a in (self.x, self.y, self.theta, self.v_r, self.v_l)):
            raise ValueError("t, x, y, theta, v_r and v_l must be non-empty and of the same length")

    @classmethod
    def of(cls, tr: Trajectory) -> TrajectoryInputs:
        return cls(name=tr.name, dt=float(tr.dt), b=float(tr.b), t=_floats(tr.t), x=_floats(tr.pose[:, 0]),
                   y=_floats(tr.pose[:, 1]), theta=_floats(tr.pose[:, 2]), v_r=_floats(tr.tracks[:, 0]),
                   v_l=_floats(tr.tracks[:, 1]), segment_index=tuple(int(k) for k in tr.segment_index),
                   segments=tuple((s.v_r, s.v_l, s.length_m, s.angle_deg) for s in tr.segments))

    def trajectory(self) -> Trajectory:
        return Trajectory(dt=self.dt, t=np.asarray(self.t, dtype=float),
                          pose=np.column_stack([self.x, self.y, self.theta]).astype(float),
                          tracks=np.column_stack([self.v_r, self.v_l]).astype(float), b=self.b, name=self.name,
                          segment_index=np.asarray(self.segment_index, dtype=int),
                          segments=tuple(Segment(*s) for s in self.segments))


def _floats(a: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in a)


@dataclass(frozen=True)
class PathInputs:
    """A path or goal scenario's geometric path as the path planner made it (arc length,
    pose and reference time of each sample); empty for a scripted scenario."""

    s: tuple[float, ...] = ()
    x: tuple[float, ...] = ()
    y: tuple[float, ...] = ()
    theta: tuple[float, ...] = ()
    t: tuple[float, ...] = ()

    @classmethod
    def of(cls, plan: PathPlan | None) -> PathInputs:
        if plan is None:
            return cls()
        return cls(_floats(plan.s), _floats(plan.x), _floats(plan.y), _floats(plan.theta), _floats(plan.t))

    def followed(self) -> FollowedPath | None:
        if not self.s:
            return None
        return FollowedPath(*(np.asarray(a, dtype=float) for a in (self.s, self.x, self.y, self.theta, self.t)))


@dataclass(frozen=True)
class PlannerInputs:
    """The planner's run-level inputs (beside its own section), filled in by the run plan."""

    robot: RobotParams = field(default_factory=RobotParams)
    reference: TrajectoryInputs = field(default_factory=TrajectoryInputs)
    followed_path: PathInputs = field(default_factory=PathInputs)  # ("path" is the section's: its limits)


def make_node(node: NodeHandle, parameters: NodeParameters = None) -> PlannerNode:
    """Factory: the node's own section and its :class:`PlannerInputs` (the reference the run
    plan planned, and a path scenario's geometric path)."""
    params, x = node_inputs(node, PlannerNodeParams, PlannerInputs, parameters)
    return PlannerNode(node, params, x.reference.trajectory(), followed=x.followed_path.followed())
