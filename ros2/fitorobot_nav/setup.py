"""ROS 2 (ament_python) wrapper of fitorobot-nav: executables for `ros2 run fitorobot_nav <node>`
and the launch file. The nodes' code is the `fitorobot_nav` Python package of the project
(`pip install -e <repo>` into the Python that ROS 2 uses); this package adds no code."""

from setuptools import setup

NODES = ("plant", "localiser", "planner", "controller", "track_loops", "evaluation", "sim_clock")

setup(
    name="fitorobot_nav_ros",
    version="0.1.0",
    packages=[],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/fitorobot_nav"]),
        ("share/fitorobot_nav", ["package.xml"]),
        ("share/fitorobot_nav/launch", ["launch/fitorobot_nav.launch.py"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    entry_points={"console_scripts": [f"{n} = fitorobot_nav.app.ros2_nodes:{n}" for n in NODES]},
)
