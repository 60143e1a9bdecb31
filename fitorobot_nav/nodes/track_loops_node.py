"""Layer 3 track-loops node: one PI velocity loop per track, faster than the controller.

Subscribes /cmd_vel (Twist: v, omega -> track set-points v +- b/2 omega, clipped to
the track speed limit) and /joint_states (measured sprocket velocities). Publishes
/track_effort (sensor_msgs/JointState, effort = [right, left] in [-1, 1]) and
/track_loops/status. Command safety: when no set-point has arrived for
``timeout_s`` the set-points go to zero (braking) and the event is counted;
non-finite messages are dropped and counted, so they never reach the tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fitorobot_msgs_py import JointState, TrackLoopStatus, Twist
from fitorobot_nav.core.models import RobotParams, track_speeds
from fitorobot_nav.core.tracks import PIController, PIParams
from fitorobot_nav.nodes.common import (
    NodeParameters,
    RejectCounter,
    StatusReporter,
    has_listener,
    header,
    joint_state_msg,
    node_inputs,
    subscribe_finite,
)
from fitorobot_nav.runtime.api import QOS_SENSOR_DATA, NodeHandle


@dataclass(frozen=True)
class TrackLoopsNodeParams:
    rate_hz: float = field(default=50.0, metadata={"range": (1.0, 2000.0), "doc": "PI loop rate [Hz]"})
    timeout_s: float = field(default=1.0, metadata={"range": (0.01, 60.0), "doc": "brake if no /cmd_vel for this long [s]"})
    pi: PIParams = field(default_factory=PIParams)


class TrackLoopsNode:
    def __init__(self, node: NodeHandle, params: TrackLoopsNodeParams, robot: RobotParams) -> None:
        self.node, self.params, self.robot = node, params, robot
        self.loops = (PIController(params.pi), PIController(params.pi))
        self.rejected = RejectCounter()
        self.status = StatusReporter(node, self.rejected)
        self.setpoint = np.zeros(2)
        self.measured = np.zeros(2)
        self._cmd_t: float | None = None
        self.braking = False
        self.timeouts = 0
        self.saturated_steps = 0
        self.pub_effort = node.create_publisher(JointState, "/track_effort")
        self.pub_status = node.create_publisher(TrackLoopStatus, "/track_loops/status")
        subscribe_finite(node, Twist, "/cmd_vel", self._on_cmd, self.rejected)
        subscribe_finite(node, JointState, "/joint_states", self._on_js, self.rejected, QOS_SENSOR_DATA)
        self._dt = 1.0 / params.rate_hz
        node.create_timer(self._dt, self._tick)

    def _on_cmd(self, msg: Twist) -> None:
        vr, vl = track_speeds(msg.linear.x, msg.angular.z, self.robot.b)
        vm = self.robot.v_max
        self.setpoint = np.clip([vr, vl], -vm, vm)
        self._cmd_t = self.node.now()
        self.braking = False

    def _on_js(self, msg: JointState) -> None:
        if len(msg.velocity) != 2:
            self.rejected.add()
            return
        self.measured = self.robot.rho * np.asarray(msg.velocity, dtype=float)

    def _tick(self) -> None:
        t = self.node.now()
        if self._cmd_t is not None and not self.braking and t - self._cmd_t > self.params.timeout_s:
            self.braking = True
            self.timeouts += 1
            self.status.set("command_timeouts", self.timeouts)
            self.node.log("warn", f"no /cmd_vel for {t - self._cmd_t:.2f} s: braking to zero")
        sp = np.zeros(2) if (self.braking or self._cmd_t is None) else self.setpoint
        effort = np.empty(2)
        for j in range(2):
            effort[j], sat = self.loops[j].step(float(sp[j]), float(self.measured[j]), self._dt)
            self.saturated_steps += int(sat)
        if self.status.counters.get("saturated_steps") != self.saturated_steps:
            self.status.set("saturated_steps", self.saturated_steps)
        self.pub_effort.publish(joint_state_msg(t, None, None, effort))
        if not has_listener(self.pub_status):  # a recorder, the launcher: nothing else reads it
            return
        self.pub_status.publish(TrackLoopStatus(
            header=header(t, "base_link"), setpoint_right=float(sp[0]), setpoint_left=float(sp[1]),
            effort_right=float(effort[0]), effort_left=float(effort[1]), braking=self.braking,
            command_timeouts=self.timeouts, rejected_messages=self.rejected.count))


@dataclass(frozen=True)
class TrackLoopsInputs:
    """The track loops' run-level inputs (beside their own section), filled in by the run plan."""

    robot: RobotParams = field(default_factory=RobotParams)


def make_node(node: NodeHandle, parameters: NodeParameters = None) -> TrackLoopsNode:
    """Factory: the node's own section and its :class:`TrackLoopsInputs`."""
    params, x = node_inputs(node, TrackLoopsNodeParams, TrackLoopsInputs, parameters)
    return TrackLoopsNode(node, params, x.robot)
