"""ROS 2 launch file: the fitorobot-nav graph, one node per process, on sim time.

    ros2 launch fitorobot_nav fitorobot_nav.launch.py scenario:=circle controller:=fl \
        terrain:=gravel localization:=vo-vc seed:=0 config:=/path/overlay.yaml rate:=1.0

The node parameters are those `fitorobot-nav launch` gives its processes (built by
fitorobot_nav.app.plan.make_plan, written as ROS 2 parameter files); a sim_clock node
publishes /clock. Not verified on the project's machines (no ROS 2 there).
"""

import tempfile
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGS = {"scenario": "circle", "controller": "fl", "terrain": "gravel", "localization": "vo-vc", "seed": "0",
        "config": "", "rate": "1.0", "duration": ""}


def _nodes(context, *args, **kwargs):
    from fitorobot_nav.app.launcher import write_parameter_file
    from fitorobot_nav.app.plan import RunOptions, make_plan

    a = {k: LaunchConfiguration(k).perform(context) for k in ARGS}
    opts = RunOptions(scenario=a["scenario"], controller=a["controller"], terrain=a["terrain"],
                      localization=a["localization"], seed=int(a["seed"]), config=a["config"] or None,
                      duration=float(a["duration"]) if a["duration"] else None, transport="rclpy")
    work = Path(tempfile.mkdtemp(prefix="fitorobot_nav_params_"))
    graph = make_plan(opts, out_dir=work).graph  # rclpy: use_sim_time, the evaluation's file in work/nodes/
    actions = []
    clock = write_parameter_file(work / "sim_clock.yaml", "sim_clock",
                                 {"use_sim_time": False, "rate": float(a["rate"]), "duration_s": graph.duration}, ros=True)
    actions.append(Node(package="fitorobot_nav", executable="sim_clock", name="sim_clock", parameters=[str(clock)], output="screen"))
    for spec in graph.nodes:
        f = write_parameter_file(work / f"{spec.name}.yaml", spec.name, spec.parameters, ros=True)
        actions.append(Node(package="fitorobot_nav", executable=spec.kind, name=spec.name, parameters=[str(f)],
                            output="screen"))
    return actions


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(k, default_value=v) for k, v in ARGS.items()]
                             + [OpaqueFunction(function=_nodes)])
