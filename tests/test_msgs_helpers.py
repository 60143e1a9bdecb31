"""is_finite and the time / quaternion helpers of fitorobot_msgs_py."""

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fitorobot_msgs_py as fm
from fitorobot_msgs_py import message_fields

BAD = [math.nan, math.inf, -math.inf]


def float_leaves(msg: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Paths (attribute names and list indices) to every float slot of msg."""
    out: list[tuple[Any, ...]] = []
    for f in message_fields(msg):
        v = getattr(msg, f.name)
        if f.msg_type is not None:
            items = enumerate(v) if f.container else [(None, v)]
            for i, sub in items:
                out += float_leaves(sub, path + ((f.name,) if i is None else (f.name, i)))
        elif f.is_float:
            out += [path + (f.name, i) for i in range(len(v))] if f.container else [path + (f.name,)]
    return out


def set_leaf(msg: Any, path: tuple[Any, ...], value: float) -> None:
    obj = msg
    for step in path[:-1]:
        obj = obj[step] if isinstance(step, int) else getattr(obj, step)
    if isinstance(path[-1], int):
        obj[path[-1]] = value
    else:
        setattr(obj, path[-1], value)


def populated(cls: type) -> Any:
    """A default message with every float sequence given a few elements."""
    msg = cls()
    if cls is fm.JointState:
        msg.name, msg.position, msg.velocity, msg.effort = ["l", "r"], [0.1, 0.2], [1.0, 2.0], [3.0, 4.0]
    if cls in (fm.ControllerDiagnostics, fm.NodeStatus):
        msg.keys, msg.values = ["lyapunov", "w1"], [0.5, 2.0]
    return msg


WITH_FLOATS = [c for c in fm.ALL_TYPES if float_leaves(populated(c))]


def test_leaf_enumeration_reaches_the_deep_fields() -> None:
    leaves = float_leaves(fm.Odometry())
    assert len(leaves) == 3 + 4 + 36 + 6 + 36
    assert ("pose", "covariance", 35) in leaves
    assert ("twist", "twist", "angular", "z") in leaves
    # Types without floats: nothing to check, always finite.
    # (TFMessage's floats sit in its transforms sequence, empty by default: test_tf_message_nan_is_caught)
    # (nav_msgs/Path's likewise in its poses)
    assert {c.__name__ for c in fm.ALL_TYPES if c not in WITH_FLOATS} == {"Time", "Header", "Clock", "Image", "TFMessage",
                                                                         "Path"}


def test_tf_message_nan_is_caught() -> None:
    msg = fm.TFMessage(transforms=[fm.TransformStamped(), fm.TransformStamped()])
    assert fm.is_finite(msg)
    msg.transforms[1].transform.rotation.z = float("nan")
    assert not fm.is_finite(msg)


@pytest.mark.parametrize("cls", fm.ALL_TYPES, ids=lambda c: c.__name__)
def test_defaults_are_finite(cls: type) -> None:
    assert fm.is_finite(populated(cls))


@pytest.mark.parametrize("cls", WITH_FLOATS, ids=lambda c: c.__name__)
def test_any_single_bad_float_is_caught(cls: type) -> None:
    leaves = float_leaves(populated(cls))

    @settings(max_examples=60, deadline=None)
    @given(st.sampled_from(leaves), st.sampled_from(BAD))
    def check(path: tuple[Any, ...], bad: float) -> None:
        msg = populated(cls)
        set_leaf(msg, path, bad)
        assert not fm.is_finite(msg)

    check()


def test_is_finite_at_depth_examples() -> None:
    odom = fm.Odometry()
    odom.pose.covariance[20] = math.nan
    assert not fm.is_finite(odom)
    odom = fm.Odometry()
    odom.twist.twist.angular.z = -math.inf
    assert not fm.is_finite(odom)
    odom = fm.Odometry()
    odom.pose.pose.orientation.w = math.inf
    assert not fm.is_finite(odom)
    odom.pose.pose.orientation.w = 1e308  # huge but finite
    assert fm.is_finite(odom)
    # the generated checker sums x * 0.0 over the scalars: huge finite values never overflow it
    odom.pose.pose.position.x = odom.pose.pose.position.y = odom.pose.pose.orientation.z = -1e308
    assert fm.is_finite(odom)


def test_is_finite_with_numpy_arrays() -> None:
    cov = np.zeros(36)
    odom = fm.Odometry(twist=fm.TwistWithCovariance(covariance=cov))
    assert fm.is_finite(odom)
    cov[13] = np.nan
    assert not fm.is_finite(odom)
    # Sum of finite values overflows to inf; each value is still finite.
    js = fm.JointState(position=[1e308, 1e308])
    assert fm.is_finite(js)


def test_is_finite_ignores_integer_and_string_fields() -> None:
    assert fm.is_finite(fm.TrackLoopStatus(command_timeouts=2**32 - 1))
    assert fm.is_finite(fm.ControllerDiagnostics(status="nan", keys=["inf"], values=[0.0]))
    assert not fm.is_finite(fm.ControllerDiagnostics(values=[0.0, math.nan]))


# --- quaternions ------------------------------------------------------------------------

def q_mul(a: fm.Quaternion, b: fm.Quaternion) -> fm.Quaternion:
    return fm.Quaternion(
        x=a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
        y=a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
        z=a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
        w=a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
    )


def rotate(q: fm.Quaternion, v: tuple[float, float, float]) -> tuple[float, float, float]:
    p = q_mul(q_mul(q, fm.Quaternion(v[0], v[1], v[2], 0.0)), fm.Quaternion(-q.x, -q.y, -q.z, q.w))
    return p.x, p.y, p.z


def angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def test_quaternion_known_values() -> None:
    assert fm.quaternion_from_yaw(0.0) == fm.Quaternion(0.0, 0.0, 0.0, 1.0)
    q = fm.quaternion_from_yaw(math.pi / 2)
    assert (q.x, q.y) == (0.0, 0.0)
    assert math.isclose(q.z, math.sqrt(0.5)) and math.isclose(q.w, math.sqrt(0.5))
    assert math.isclose(fm.yaw_from_quaternion(fm.Quaternion(0.0, 0.0, 1.0, 0.0)), math.pi)
    assert fm.yaw_from_quaternion(fm.Quaternion()) == 0.0


@given(st.floats(-50.0, 50.0))
def test_yaw_round_trip_and_rotation(yaw: float) -> None:
    q = fm.quaternion_from_yaw(yaw)
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-12)
    assert angle_diff(fm.yaw_from_quaternion(q), yaw) < 1e-9
    # Independent check: the quaternion turns the x axis by yaw in the xy plane.
    x, y, z = rotate(q, (1.0, 0.0, 0.0))
    assert abs(z) < 1e-12
    assert angle_diff(math.atan2(y, x), yaw) < 1e-9


@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi), st.floats(0.1, 10.0))
def test_yaw_extraction_with_roll_pitch_and_scale(yaw: float, pitch: float, roll: float, scale: float) -> None:
    qy = fm.Quaternion(0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2))
    qx = fm.Quaternion(math.sin(roll / 2), 0.0, 0.0, math.cos(roll / 2))
    q = q_mul(q_mul(fm.quaternion_from_yaw(yaw), qy), qx)  # ZYX: yaw, then pitch, then roll
    q = fm.Quaternion(q.x * scale, q.y * scale, q.z * scale, q.w * scale)
    assert angle_diff(fm.yaw_from_quaternion(q), yaw) < 1e-7
    # Sign of q does not change the rotation.
    neg = fm.Quaternion(-q.x, -q.y, -q.z, -q.w)
    assert angle_diff(fm.yaw_from_quaternion(neg), yaw) < 1e-7


# --- time -------------------------------------------------------------------------------

def test_time_from_sec_known_values() -> None:
    assert fm.time_from_sec(1.5) == fm.Time(sec=1, nanosec=500_000_000)
    assert fm.time_from_sec(0.0) == fm.Time(0, 0)
    assert fm.time_from_sec(-0.25) == fm.Time(sec=-1, nanosec=750_000_000)
    assert fm.time_from_sec(2.9999999999) == fm.Time(3, 0)  # rounds up into the next second
    assert fm.sec_from_time(fm.Time(sec=-1, nanosec=750_000_000)) == -0.25
    assert fm.time_from_nanoseconds(1_700_000_000_123_456_789) == fm.Time(1_700_000_000, 123_456_789)
    assert fm.nanoseconds_from_time(fm.Time(1_700_000_000, 123_456_789)) == 1_700_000_000_123_456_789


@given(st.floats(-1e6, 1e6))
def test_time_round_trip(t: float) -> None:
    stamp = fm.time_from_sec(t)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert abs(fm.sec_from_time(stamp) - t) <= 1e-9


@given(st.integers(-(2**31) * 10**9, (2**31 - 1) * 10**9 + 999_999_999))
def test_nanoseconds_round_trip_exact(ns: int) -> None:
    stamp = fm.time_from_nanoseconds(ns)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert fm.nanoseconds_from_time(stamp) == ns
    fm.serialize(stamp)  # always within the wire ranges


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 2.0**31, -(2.0**31) - 1])
def test_time_from_sec_rejects_unrepresentable(bad: float) -> None:
    with pytest.raises(ValueError):
        fm.time_from_sec(bad)
