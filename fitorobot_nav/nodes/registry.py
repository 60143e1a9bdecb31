"""Node factories: node kind -> ``factory(node_handle, parameters=None) -> node``.

A factory reads everything from its node's ros__parameters: ``parameters`` when given (the
in-process runner hands each node its piece of the run plan directly), else
``node_handle.parameters`` (from its parameter file), so any process can start any one node
by name: ``fitorobot-nav node KIND --name NAME --params-file FILE`` (or ``ros2 run
fitorobot_nav KIND --ros-args --params-file FILE`` with ROS 2). A new node is one module and
one line.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

NODES: Mapping[str, str] = {
    "plant": "fitorobot_nav.nodes.plant_node:make_node",
    "localiser": "fitorobot_nav.nodes.localiser_node:make_node",
    "planner": "fitorobot_nav.nodes.planner_node:make_node",
    "controller": "fitorobot_nav.nodes.controller_node:make_node",
    "track_loops": "fitorobot_nav.nodes.track_loops_node:make_node",
    "evaluation": "fitorobot_nav.nodes.evaluation_node:make_node",
    "sim_clock": "fitorobot_nav.nodes.sim_clock_node:make_node",
}


def node_kinds() -> tuple[str, ...]:
    return tuple(NODES)


def node_factory(kind: str) -> Callable[..., Any]:
    try:
        mod, attr = NODES[kind].split(":")
    except KeyError:
        raise ValueError(f"unknown node {kind!r} (allowed: {', '.join(NODES)})") from None
    return getattr(importlib.import_module(mod), attr)
