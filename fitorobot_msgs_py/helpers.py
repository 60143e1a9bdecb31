"""Conversions between ROS message fields and plain numbers."""

import math

from .builtin_interfaces import Time
from .geometry_msgs import Quaternion

_NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


def time_from_nanoseconds(ns: int) -> Time:
    """Exact conversion from integer nanoseconds (nanosec always in [0, 1e9))."""
    sec, nanosec = divmod(int(ns), _NS_PER_S)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise ValueError(f"{ns} ns is outside the int32 seconds range of builtin_interfaces/Time")
    return Time(sec=sec, nanosec=nanosec)


def nanoseconds_from_time(t: Time) -> int:
    return t.sec * _NS_PER_S + t.nanosec


def time_from_sec(t: float) -> Time:
    """Seconds (float) -> Time, rounded to the nearest nanosecond.

    A float64 near the current epoch (~1.7e9 s) resolves only ~0.2 us; use
    time_from_nanoseconds where exact stamps matter.
    """
    if not math.isfinite(t):
        raise ValueError(f"cannot convert non-finite time {t!r}")
    sec = math.floor(t)
    return time_from_nanoseconds(sec * _NS_PER_S + round((t - sec) * _NS_PER_S))


def sec_from_time(t: Time) -> float:
    return t.sec + t.nanosec * 1e-9


def quaternion_from_yaw(yaw: float) -> Quaternion:
    """Unit quaternion for a rotation of yaw radians about +z."""
    half = 0.5 * yaw
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def yaw_from_quaternion(q: Quaternion) -> float:
    """Yaw (rotation about z, ZYX convention) in (-pi, pi]; q need not be normalised."""
    # Scale-invariant form of atan2(2(wz + xy), 1 - 2(y^2 + z^2)).
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z)
