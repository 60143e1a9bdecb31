"""The console scripts of the ROS 2 package (``ros2/fitorobot_nav/setup.py``):
``ros2 run fitorobot_nav <kind>`` runs one node on the rclpy backend. Here, not in the
backend: it builds nodes, which sit above the transports."""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence


def ros_main(kind: str, argv: Sequence[str] | None = None) -> int:
    """``ros2 run fitorobot_nav KIND --ros-args [-r __node:=NAME] --params-file FILE``."""
    import signal

    from fitorobot_nav.nodes.registry import node_factory
    from fitorobot_nav.runtime.rclpy_backend import RclpyTransport

    transport = RclpyTransport(use_sim_time=None, args=list(argv if argv is not None else sys.argv))
    node = transport.create_node(kind)
    for sig in (signal.SIGINT, signal.SIGTERM):  # the spin returns between callbacks (rclpy's handlers are off)
        signal.signal(sig, lambda s, f: transport.stop())
    obj = node_factory(kind)(node)
    try:
        transport.spin()
    finally:
        close = getattr(obj, "close", None)
        if close is not None:
            close()
        transport.shutdown()
    return 0


def _entry(kind: str) -> Callable[[], int]:
    return lambda: ros_main(kind)


# console_scripts of the ROS 2 package (ros2/fitorobot_nav/setup.py): ros2 run fitorobot_nav <kind>
plant = _entry("plant")
localiser = _entry("localiser")
planner = _entry("planner")
controller = _entry("controller")
track_loops = _entry("track_loops")
evaluation = _entry("evaluation")
sim_clock = _entry("sim_clock")
