"""The interface packages rclpy gets our types from (runtime/ros2_msgs.py): their sources are the
project's own definitions, and the first-use build's cache key follows them. (The build itself
runs, and its types are used by the real rclpy, in tests/test_rclpy_*.py and test_jazzy_discovery.py.)"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

import fitorobot_msgs_py as fm
from fitorobot_msgs_py._schema import msg_definition
from fitorobot_nav.runtime import ros2_msgs


def test_cmake_lists_every_msg_file_of_the_python_package() -> None:
    listed = set(re.findall(r":msg/(\w+)\.msg", (ros2_msgs.SOURCES / "fitorobot_msgs" / "CMakeLists.txt").read_text()))
    assert listed == {p.stem for p in ros2_msgs.MSG_DIR.glob("*.msg")}


def test_tf2_msgs_definition_is_our_tfmessage() -> None:
    text = (ros2_msgs.SOURCES / "tf2_msgs" / "msg" / "TFMessage.msg").read_text().strip()
    assert text == msg_definition(fm.TFMessage).split("\n" + "=" * 80)[0].strip()  # the top-level definition


def test_build_key_follows_the_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src, msg = tmp_path / "ros2", tmp_path / "msg"
    shutil.copytree(ros2_msgs.SOURCES, src)
    shutil.copytree(ros2_msgs.MSG_DIR, msg)
    monkeypatch.setattr(ros2_msgs, "SOURCES", src)
    monkeypatch.setattr(ros2_msgs, "MSG_DIR", msg)
    k0 = ros2_msgs.build_key()
    assert ros2_msgs.build_key() == k0
    (msg / "NodeStatus.msg").write_text((msg / "NodeStatus.msg").read_text() + "\nint32 added\n")
    k1 = ros2_msgs.build_key()
    (src / "tf2_msgs" / "package.xml").write_text("changed")
    assert len({k0, k1, ros2_msgs.build_key()}) == 3
