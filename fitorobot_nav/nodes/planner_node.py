"""Layer 1 planner node: publishes the reference robot on /reference.

/reference is nav_msgs/Odometry: pose = reference pose (2.7), twist.linear.x = v^rf,
twist.angular.z = omega^rf (2.8). The whole trajectory is planned before the run;
controllers that need the future reference get the planner core's preview.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fitorobot_msgs_py import Odometry
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.planning import Segment, Trajectory
from fitorobot_nav.nodes.common import RejectCounter, StatusReporter, node_inputs, odometry_msg
from fitorobot_nav.runtime.api import NodeHandle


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
        self._tick()

    def _tick(self) -> None:
        t = self.node.now()
        r = self.trajectory.state(t)
        self.pub.publish(odometry_msg(t, r.pose, r.v(), r.omega(self.trajectory.b), frame_id="world",
                                      child_frame_id="reference"))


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
        def floats(a: Any) -> tuple[float, ...]:
            return tuple(float(v) for v in a)

        return cls(name=tr.name, dt=float(tr.dt), b=float(tr.b), t=floats(tr.t), x=floats(tr.pose[:, 0]),
                   y=floats(tr.pose[:, 1]), theta=floats(tr.pose[:, 2]), v_r=floats(tr.tracks[:, 0]),
                   v_l=floats(tr.tracks[:, 1]), segment_index=tuple(int(k) for k in tr.segment_index),
                   segments=tuple((s.v_r, s.v_l, s.length_m, s.angle_deg) for s in tr.segments))

    def trajectory(self) -> Trajectory:
        return Trajectory(dt=self.dt, t=np.asarray(self.t, dtype=float),
                          pose=np.column_stack([self.x, self.y, self.theta]).astype(float),
                          tracks=np.column_stack([self.v_r, self.v_l]).astype(float), b=self.b, name=self.name,
                          segment_index=np.asarray(self.segment_index, dtype=int),
                          segments=tuple(Segment(*s) for s in self.segments))


@dataclass(frozen=True)
class PlannerInputs:
    """The planner's run-level inputs (beside its own section), filled in by the run plan."""

    robot: RobotParams = field(default_factory=RobotParams)
    reference: TrajectoryInputs = field(default_factory=TrajectoryInputs)


def make_node(node: NodeHandle) -> PlannerNode:
    """Factory: the node's own section and its :class:`PlannerInputs`."""
    params, inputs = node_inputs(node, PlannerNodeParams, PlannerInputs)
    return PlannerNode(node, params, inputs.reference.trajectory())
