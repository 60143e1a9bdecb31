"""Layer 1 planner node: publishes the reference robot on /reference.

/reference is nav_msgs/Odometry: pose = reference pose (2.7), twist.linear.x = v^rf,
twist.angular.z = omega^rf (2.8). The whole trajectory is planned before the run;
controllers that need the future reference get the planner core's preview.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fitorobot_msgs_py import Odometry, Path, PoseStamped, quaternion_from_yaw
from fitorobot_nav.core.control.path_follow import path_from_poses
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.planning import Scenario, Segment, Trajectory, plan
from fitorobot_nav.nodes.common import (
    RejectCounter,
    StatusReporter,
    header,
    node_parameters,
    odometry_msg,
    require,
)
from fitorobot_nav.params import ConfigError
from fitorobot_nav.runtime.api import QOS_LATCHED, NodeHandle


@dataclass(frozen=True)
class PlannerNodeParams:
    rate_hz: float = field(default=20.0, metadata={"range": (0.1, 1000.0), "doc": "rate of /reference [Hz]"})
    grid_dt: float = field(default=0.01, metadata={"range": (1e-4, 0.1), "doc": "time grid of the planned reference [s]"})


class PlannerNode:
    def __init__(self, node: NodeHandle, params: PlannerNodeParams, trajectory: Trajectory) -> None:
        self.node, self.trajectory = node, trajectory
        self.pub = node.create_publisher(Odometry, "/reference")
        self.status = StatusReporter(node, RejectCounter())
        self.timer = node.create_timer(1.0 / params.rate_hz, self._tick)
        self.pub_plan = publish_plan(node, trajectory)
        self._tick()

    def _tick(self) -> None:
        t = self.node.now()
        r = self.trajectory.state(t)
        self.pub.publish(odometry_msg(t, r.pose, r.v(), r.omega(self.trajectory.b), frame_id="world",
                                      child_frame_id="reference"))


def plan_message(trajectory: Trajectory, t: float = 0.0, spacing: float = 0.05) -> Path:
    """The planned scenario's geometric path as nav_msgs/Path (world frame, a pose every
    ``spacing`` m, each oriented along the path): what Nav2's path followers take."""
    path = path_from_poses(trajectory.pose, spacing)
    msg = Path(header=header(t, "world"))
    for x, y, yaw in path:
        ps = PoseStamped(header=header(t, "world"))
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        ps.pose.orientation = quaternion_from_yaw(float(yaw))
        msg.poses.append(ps)
    return msg


#: the path the planner follows, for Nav2's path followers: the topic issue 23's planner
#: publishes it on (/plan is that planner's input, a user's new path)
PATH_TOPIC = "/planner/path"


def publish_plan(node: NodeHandle, trajectory: Trajectory) -> object:
    """PATH_TOPIC, once, latched (transient local): the path the planner follows, for the path
    followers (docs/nav2.md) and a viewer. Kept apart from the reference publication."""
    pub = node.create_publisher(Path, PATH_TOPIC, QOS_LATCHED)
    pub.publish(plan_message(trajectory, node.now()))
    return pub


def scenario_parameters(scenario: Scenario) -> dict[str, Any]:
    """A scenario as ROS 2 parameters (parallel arrays: every value a valid parameter type)."""
    seg = scenario.segments
    return {"name": scenario.name, "accel": float(scenario.accel), "start_pose": [float(v) for v in scenario.start_pose],
            "v_r": [s.v_r for s in seg], "v_l": [s.v_l for s in seg],
            "length_m": [s.length_m for s in seg], "angle_deg": [s.angle_deg for s in seg]}


def scenario_from_parameters(p: Mapping[str, Any]) -> Scenario:
    try:
        cols = [list(p[k]) for k in ("v_r", "v_l", "length_m", "angle_deg")]
        if len({len(c) for c in cols}) != 1:
            raise ValueError("v_r, v_l, length_m and angle_deg must have the same length")
        segs = tuple(Segment(float(a), float(b), float(c), float(d)) for a, b, c, d in zip(*cols))
        start = tuple(float(v) for v in p.get("start_pose", (0.0, 0.0, 0.0)))
        return Scenario(name=str(p.get("name", "scenario")), segments=segs, accel=float(p.get("accel", 0.5)),
                        start_pose=start)  # type: ignore[arg-type]
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"parameter 'scenario' is not a valid scenario: {exc}") from None


def trajectory_from_parameters(p: Mapping[str, Any] | None, b: float, grid_dt: float) -> Trajectory:
    """The planned reference from the ``scenario`` parameter (planned in each node that
    needs it: deterministic, so the planner and the controller's preview agree)."""
    return plan(scenario_from_parameters(require(p, "scenario")), b, grid_dt)


def make_node(node: NodeHandle) -> PlannerNode:
    """Factory: the node's own section plus ``robot`` and ``scenario``."""
    params, x = node_parameters(node, PlannerNodeParams, {"robot": RobotParams, "scenario": None})
    return PlannerNode(node, params, trajectory_from_parameters(x["scenario"], x["robot"].b, params.grid_dt))
