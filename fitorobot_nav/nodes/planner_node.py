"""Layer 1 planner node: publishes the reference robot on /reference.

/reference is nav_msgs/Odometry: pose = reference pose (2.7), twist.linear.x = v^rf,
twist.angular.z = omega^rf (2.8). The whole trajectory is planned before the run;
controllers that need the future reference get the planner core's preview.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fitorobot_msgs_py import Odometry
from fitorobot_nav.core.planning import Trajectory
from fitorobot_nav.nodes.common import odometry_msg
from fitorobot_nav.runtime.api import NodeHandle


@dataclass(frozen=True)
class PlannerNodeParams:
    rate_hz: float = field(default=20.0, metadata={"range": (0.1, 1000.0), "doc": "rate of /reference [Hz]"})
    grid_dt: float = field(default=0.01, metadata={"range": (1e-4, 0.1), "doc": "time grid of the planned reference [s]"})


class PlannerNode:
    def __init__(self, node: NodeHandle, params: PlannerNodeParams, trajectory: Trajectory) -> None:
        self.node, self.trajectory = node, trajectory
        self.pub = node.create_publisher(Odometry, "/reference")
        node.create_timer(1.0 / params.rate_hz, self._tick)
        self._tick()

    def _tick(self) -> None:
        t = self.node.now()
        r = self.trajectory.state(t)
        self.pub.publish(odometry_msg(t, r.pose, r.v(), r.omega(self.trajectory.b), frame_id="world",
                                      child_frame_id="reference"))
