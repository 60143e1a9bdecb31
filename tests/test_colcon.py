"""`colcon build` of ros2/fitorobot_nav with colcon-core and colcon-ros from PyPI (the ros2 extra)
into a temporary install: the layout a ROS 2 user's `ros2 run` / `ros2 launch` read (the seven
executables in lib/fitorobot_nav, the ament index marker, package.xml, the launch file) and every
console-script entry point loads; the interface packages (ros2/fitorobot_msgs, ros2/tf2_msgs:
links into fitorobot_msgs_py/ros2) are built with it, and their Python messages import from the
install.
"""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from rclpy_support import ON_CI

ROOT = Path(__file__).resolve().parents[1]
NODES = ("plant", "localiser", "planner", "controller", "track_loops", "evaluation", "sim_clock")


def _colcon() -> Path:
    exe = Path(sys.executable).parent / "colcon"
    if not exe.exists():
        if ON_CI:
            pytest.fail("colcon is not installed, but CI installs the ros2 extra (pip install -e '.[ros2]')")
        pytest.skip("colcon is not installed (pip install -e '.[ros2]')")
    return exe


def test_package_xml_dependencies_name_what_the_nodes_use() -> None:
    deps = {e.text for e in ET.parse(ROOT / "ros2" / "fitorobot_nav" / "package.xml").getroot().iter("exec_depend")}
    assert {"rclpy", "std_msgs", "geometry_msgs", "nav_msgs", "sensor_msgs", "rosgraph_msgs", "tf2_msgs",
            "fitorobot_msgs"} <= deps
    for pkg in ("fitorobot_msgs", "tf2_msgs"):
        root = ET.parse(ROOT / "ros2" / pkg / "package.xml").getroot()
        assert root.findtext("name") == pkg and root.findtext("export/build_type") == "ament_cmake"


def test_colcon_builds_the_package_and_every_entry_point_loads(tmp_path: Path) -> None:
    colcon = _colcon()
    # what `source /opt/ros/jazzy/setup.bash` sets: here the venv's prefix holds the ament packages
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, CMAKE_PREFIX_PATH=sys.prefix)
    r = subprocess.run([str(colcon), "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(ROOT / "ros2"),
                        "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
                        "--event-handlers", "console_direct-", "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}",
                        "-DBUILD_TESTING=OFF"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=900, env=env)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    prefix = tmp_path / "install" / "fitorobot_nav"
    for n in NODES:
        exe = prefix / "lib" / "fitorobot_nav" / n
        assert exe.is_file() and os.access(exe, os.X_OK), exe
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "fitorobot_nav").is_file()
    assert (prefix / "share" / "fitorobot_nav" / "package.xml").read_text() == (ROOT / "ros2" / "fitorobot_nav" / "package.xml").read_text()
    assert (prefix / "share" / "fitorobot_nav" / "launch" / "fitorobot_nav.launch.py").is_file()
    site = next(prefix.glob("lib/python3*/site-packages"))
    check = ("import importlib.metadata as m, sys\n"
             "eps = m.distribution('fitorobot_nav_ros').entry_points\n"
             "loaded = sorted(e.name for e in eps if e.group == 'console_scripts' and callable(e.load()))\n"
             "print(' '.join(loaded))\n")
    for pkg in ("fitorobot_msgs", "tf2_msgs"):
        assert (tmp_path / "install" / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
        assert next((tmp_path / "install" / pkg).glob(f"lib/python3*/site-packages/{pkg}/msg/__init__.py")).is_file()
    r = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT)])))
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split() == sorted(NODES)
