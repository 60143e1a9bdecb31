"""What the tests against the real rclpy (ROS 2 Jazzy from PyPI, `pip install -e '.[ros2]'`) share.

- :func:`need_rclpy`: skip where rclpy is not installed, but FAIL on CI (CI=true), which
  installs the ros2 extra: there an rclpy test never skips for a missing rclpy.
- :func:`localhost_only`: Jazzy's ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST for tests that run
  rclpy (Fast DDS) in the test process, on the host's network: measured in a namespace with
  a veth "eth0" (tests/test_jazzy_discovery.py), neither Fast DDS nor our Cyclone sends a
  packet out of a non-loopback interface with it, while a default Fast DDS node multicasts.
"""

from __future__ import annotations

import importlib.util
import os

import pytest

HAS_RCLPY = importlib.util.find_spec("rclpy") is not None
ON_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def need_rclpy() -> None:
    if HAS_RCLPY:
        return
    if ON_CI:
        pytest.fail("rclpy is not installed, but CI installs the ros2 extra (pip install -e '.[ros2]'): "
                    "an rclpy test must not skip there")
    pytest.skip("rclpy is not installed (pip install -e '.[ros2]')")


def rclpy_param(kind: str = "rclpy") -> object:
    """A parametrize value that skips without rclpy, except on CI (where it runs and fails)."""
    return pytest.param(kind, marks=pytest.mark.skipif(not HAS_RCLPY and not ON_CI,
                                                       reason="rclpy is not installed (pip install -e '.[ros2]')"))


@pytest.fixture
def localhost_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
