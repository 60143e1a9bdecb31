"""Simulated-time source for multi-process runs without the project's launcher (e.g. the
ROS 2 launch file): publishes rosgraph_msgs/Clock on /clock, ``rate`` x wall time, in
steps of ``step_s``, until ``duration_s`` (0: for ever). The node itself runs on wall
time (``use_sim_time: false``); every other node sets ``use_sim_time: true``.
``fitorobot-nav launch`` publishes /clock itself (it also supervises), so it does not
start this node.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from fitorobot_msgs_py import Clock, time_from_nanoseconds
from fitorobot_nav.nodes.common import NodeParameters, RejectCounter, StatusReporter, node_inputs
from fitorobot_nav.runtime.api import NodeHandle, QoS


@dataclass(frozen=True)
class SimClockParams:
    rate: float = field(default=1.0, metadata={"range": (0.01, 100.0), "doc": "sim seconds per wall second"})
    step_s: float = field(default=0.01, metadata={"range": (1e-4, 1.0), "doc": "sim time step of /clock [s]"})
    duration_s: float = field(default=0.0, metadata={"range": (0.0, 1e6), "doc": "stop advancing at this sim time (0: never)"})


@dataclass(frozen=True)
class SimClockInputs:
    """The clock needs nothing beyond its own section."""


class SimClockNode:
    def __init__(self, node: NodeHandle, params: SimClockParams) -> None:
        self.node, self.params = node, params
        self.pub = node.create_publisher(Clock, "/clock", QoS(depth=1))
        self.status = StatusReporter(node, RejectCounter())
        self._step_ns = round(params.step_s * 1e9)
        self._t_ns = 0
        self._wall0 = time.monotonic()
        self.timer = node.create_timer(params.step_s / params.rate, self._tick)

    def _tick(self) -> None:
        target = round((time.monotonic() - self._wall0) * self.params.rate * 1e9)
        end = round(self.params.duration_s * 1e9) if self.params.duration_s > 0 else None
        while self._t_ns + self._step_ns <= target and (end is None or self._t_ns < end):
            self._t_ns += self._step_ns
            self.pub.publish(Clock(clock=time_from_nanoseconds(self._t_ns)))


def make_node(node: NodeHandle, parameters: NodeParameters = None) -> SimClockNode:
    params, _ = node_inputs(node, SimClockParams, SimClockInputs, parameters)
    return SimClockNode(node, params)
