"""Layer 2 motion-controller node.

Every Ts (default 0.35 s, the book's period) it takes the latest /reference,
/odom and /slip, forms the tracking error (2.9), calls the configured controller
and publishes /cmd_vel (geometry_msgs/Twist: theoretical v and omega of the
commanded track speeds) and /controller/diagnostics.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_msgs_py import (
    ControllerDiagnostics,
    Odometry,
    SlipEstimate,
    Twist,
    nanoseconds_from_time,
    yaw_from_quaternion,
)
from fitorobot_msgs_py import Path as PathMsg
from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.base import Controller, ControlOutput, ReferenceState
from fitorobot_nav.core.control.base import SlipEstimate as CoreSlip
from fitorobot_nav.core.control.linear import LinearGains
from fitorobot_nav.core.control.path_follow import PathFollower
from fitorobot_nav.core.control.registry import ControllerConfig
from fitorobot_nav.core.models import RobotParams, tracking_error, unicycle_step
from fitorobot_nav.core.path_planner import SampledPreview
from fitorobot_nav.nodes.common import (
    DETAIL_PREFIX,
    NodeParameters,
    RejectCounter,
    StatusReporter,
    header,
    node_inputs,
    pose_of,
    subscribe_finite,
    twist_of,
)
from fitorobot_nav.nodes.planner_node import PATH_TOPIC, TrajectoryInputs
from fitorobot_nav.params import from_mapping
from fitorobot_nav.runtime.api import QOS_LATCHED_READER, NodeHandle


@dataclass(frozen=True)
class ControllerNodeParams:
    period_s: float = field(default=0.35, metadata={"range": (0.005, 5.0), "doc": "motion-control period Ts [s]"})
    gains: LinearGains = field(default_factory=LinearGains)
    input_timeout_s: float = field(default=1.0, metadata={"range": (0.01, 60.0), "doc": "stop commanding (zero twist) if /odom or /reference is older than this [s]; a /slip older than this is passed on as invalid. Ages count from the start of the run"})


@dataclass(frozen=True)
class ControllerInputs:
    """The controller node's run-level inputs (beside its own section), filled in by the run plan."""

    robot: RobotParams = field(default_factory=RobotParams)
    controller: str = field(default=registry.DEFAULT_CONTROLLER, metadata={"choices": registry.controller_names()})
    # the controller's registry section as the run plan resolved it (its period field synchronised)
    controller_params: Mapping[str, Any] = field(default_factory=dict)
    reference: TrajectoryInputs = field(default_factory=TrajectoryInputs)  # for the preview and offline designs
    cache_dir: str = ""  # where offline designs are cached ("": not cached)
    path_topic: str = PATH_TOPIC  # the path the planner follows (Nav2's path followers take it)


#: the inputs whose age the controller checks every tick (diagnostics keys age_<name>_s, stale_<name>)
INPUTS = ("reference", "estimate", "slip")
#: an input is aging (it stopped arriving, not yet stale) when older than this many of its
#: typical arrival intervals (the median of the last ones), and at least AGING_MIN_S
AGING_INTERVALS = 3.0
AGING_MIN_S = 0.1


def pose_at(msg: Odometry, t: float, max_age_s: float) -> tuple[np.ndarray, float]:
    """Latency compensation (issue 25): the pose of ``msg`` propagated from its stamp to the control
    instant ``t`` along its own twist (body v and omega: the filter's velocity estimate, the
    plan's for /reference), an exact arc (2.7); and the stamp's age. Over DDS the estimate is a
    transport older than in process (+0.015 m of e_x lag bias, issue 16): the tube's prediction
    starts from the error at t. Ages outside [0, max_age_s] are not extrapolated."""
    from fitorobot_msgs_py import sec_from_time

    age = t - sec_from_time(msg.header.stamp)
    q = pose_of(msg)
    if not 0.0 < age <= max_age_s:
        return q, float(age)
    v, w = twist_of(msg)
    return unicycle_step(q, float(v), float(w), float(age)), float(age)


class ControllerNode:
    def __init__(self, node: NodeHandle, params: ControllerNodeParams, robot: RobotParams, controller: Controller,
                 path_topic: str = PATH_TOPIC) -> None:
        self.node, self.params, self.robot, self.controller = node, params, robot, controller
        self.rejected = RejectCounter()
        self.status = StatusReporter(node, self.rejected)
        self.ref: ReferenceState | None = None
        self._ref_msg: Odometry | None = None
        self.odom: Odometry | None = None
        self.slip = CoreSlip()
        # ages count from the node's start (sim time 0 in a run; the wall clock for a node on its own)
        self._ref_t = self._odom_t = self._slip_t = node.now()
        self._stale: dict[str, bool] = dict.fromkeys(INPUTS, False)
        self._arrival: dict[str, float] = {}
        self._gaps: dict[str, deque[float]] = {n: deque(maxlen=16) for n in INPUTS}
        self._last_fresh = (0.0, 0.0)  # the last command computed on inputs that were all arriving
        self.held_ticks = 0
        self.compute_ms: list[float] = []
        self.saturations = 0
        self.statuses: dict[str, int] = {}
        self.diag_max: dict[str, float] = {}  # largest value of each scalar diagnostic (e.g. e'Pe)
        self.pub_cmd = node.create_publisher(Twist, "/cmd_vel")
        self.pub_diag = node.create_publisher(ControllerDiagnostics, "/controller/diagnostics")
        subscribe_finite(node, Odometry, "/reference", self._on_reference, self.rejected)
        subscribe_finite(node, Odometry, "/odom", self._on_odom, self.rejected)
        subscribe_finite(node, SlipEstimate, "/slip", self._on_slip, self.rejected)
        self.path_topic = path_topic
        self.follower = controller if isinstance(controller, PathFollower) else None
        period = params.period_s
        if self.follower is not None:
            period = self._setup_path_follower(self.follower)
        # a re-plan (/plan, /goal_pose): the predictive controller's preview follows the new path
        node.create_subscription(PathMsg, path_topic, self._on_path, QOS_LATCHED_READER)
        self.timer = node.create_timer(period, self._tick)

    # ----------------------------------------------------------------- path followers (docs/nav2.md)

    def _setup_path_follower(self, follower: PathFollower) -> float:
        """A Nav2 path follower takes the whole path the planner follows (planner_node.PATH_TOPIC by default,
        transient local: a late subscriber still gets it) and runs at its own period (Nav2's
        controller_frequency)."""
        self.plan_poses = 0
        subscribe_finite(self.node, PathMsg, self.path_topic, self._on_plan, self.rejected, QOS_LATCHED_READER)
        return float(follower.period_s)

    def _on_plan(self, msg: PathMsg) -> None:
        if self.follower is None or len(msg.poses) < 2:
            return
        path = np.array([[p.pose.position.x, p.pose.position.y, yaw_from_quaternion(p.pose.orientation)]
                         for p in msg.poses], dtype=float)
        self.follower.set_plan(path)
        self.plan_poses = len(path)
        self.status.set("plan_poses", float(len(path)))

    def _tick_path_follower(self, follower: PathFollower, t: float, ages: dict[str, float]) -> None:
        """Nav2's controller server: pose and twist from /odom, the command from the path."""
        odom = self.odom
        if odom is None or ages["stale_estimate"] or not self.plan_poses:
            status = "inputs_stale" if odom is not None and ages["stale_estimate"] else "inputs_waiting"
            self.pub_cmd.publish(Twist())
            self._diag(t, None, 0.0, status, 0.0, 0.0, False, ages)
            return
        pose = pose_of(odom)
        v, w = twist_of(odom)
        t0 = time.perf_counter_ns()
        out = follower.follow(pose, v, w)
        ms = (time.perf_counter_ns() - t0) / 1e6
        # the tracking error (2.9) to the reference robot, for the diagnostics only
        e = tracking_error(self.ref.pose, pose) if self.ref is not None else None
        self._publish(t, e, ms, out, ages)

    def _on_reference(self, msg: Odometry) -> None:
        v, w = twist_of(msg)
        p = pose_of(msg)
        b = self.robot.b
        self.ref = ReferenceState(self.node.now(), float(p[0]), float(p[1]), float(p[2]), v + 0.5 * b * w, v - 0.5 * b * w)
        self._ref_msg = msg  # its stamp, for the latency compensation
        self._ref_t = self.node.now()
        self._arrived("reference", self._ref_t)

    def _on_path(self, msg: PathMsg) -> None:
        """The planner's followed path; a re-plan's (stamped after t = 0) becomes the
        preview of a controller that has one (the tube MPC's A_v(k+i))."""
        if nanoseconds_from_time(msg.header.stamp) == 0 or len(msg.poses) < 2 or not hasattr(self.controller, "preview"):
            return
        a = np.asarray([[nanoseconds_from_time(p.header.stamp) / 1e9, p.pose.position.x, p.pose.position.y,
                         yaw_from_quaternion(p.pose.orientation)] for p in msg.poses], dtype=float)
        self.controller.preview = SampledPreview(a[:, 0], a[:, 1], a[:, 2], a[:, 3], self.robot.b)

    def _on_odom(self, msg: Odometry) -> None:
        self.odom = msg
        self._odom_t = self.node.now()
        self._arrived("estimate", self._odom_t)

    def _on_slip(self, msg: SlipEstimate) -> None:
        self.slip = CoreSlip(msg.slip_right, msg.slip_left, bool(msg.valid))
        self._slip_t = self.node.now()
        self._arrived("slip", self._slip_t)

    def _compensated_error(self, t: float, odom: Odometry, ages: dict[str, float]) -> np.ndarray:
        """The tracking error (2.9) at the control instant: the reference and the estimate each
        propagated from its stamp to t (:func:`pose_at`); their stamp ages go to the diagnostics."""
        ref_msg = self._ref_msg
        ref_pose = self.ref.pose if self.ref is not None else np.zeros(3)
        if ref_msg is not None:
            ref_pose, ages["stamp_age_reference_s"] = pose_at(ref_msg, t, self.params.input_timeout_s)
        est, ages["stamp_age_estimate_s"] = pose_at(odom, t, self.params.input_timeout_s)
        feed = getattr(self.controller, "set_localisation_covariance", None)
        if feed is not None:  # the tube MPC's online W (issue 25): the filter's pose covariance
            cov = odom.pose.covariance
            feed(np.array([[cov[0], cov[1]], [cov[6], cov[7]]], dtype=float), float(cov[35]), float(est[2]))
        return tracking_error(ref_pose, est)

    def _input_ages(self, t: float) -> dict[str, float]:
        """Age of each input [s] and whether it is stale (older than input_timeout_s); warns
        when an input goes stale and says when it is back."""
        ages = {"reference": t - self._ref_t, "estimate": t - self._odom_t, "slip": t - self._slip_t}
        out: dict[str, float] = {}
        for name, age in ages.items():
            stale = age > self.params.input_timeout_s
            if stale != self._stale[name]:
                self._stale[name] = stale
                if stale:
                    self.node.log("warn", f"input {name} is stale: {age:.2f} s old, older than "
                                          f"controller.input_timeout_s = {self.params.input_timeout_s:g} s")
                else:
                    self.node.log("info", f"input {name} is fresh again")
            out[f"age_{name}_s"] = float(age)
            out[f"stale_{name}"] = 1.0 if stale else 0.0
        return out

    def _tick(self) -> None:
        t = self.node.now()
        ages = self._input_ages(t)
        if self.follower is not None:
            self._tick_path_follower(self.follower, t, ages)
            return
        ref, odom = self.ref, self.odom
        if ref is None or odom is None or ages["stale_reference"] or ages["stale_estimate"]:
            # nothing (fresh) to track: command a stop rather than act on an old error
            status = "inputs_waiting" if ref is None or odom is None else "inputs_stale"
            if ages["stale_reference"] or ages["stale_estimate"]:
                status = "inputs_stale"
            self.pub_cmd.publish(Twist())
            self._diag(t, None, 0.0, status, 0.0, 0.0, False, ages)
            return
        slip = self.slip if not ages["stale_slip"] else CoreSlip(self.slip.i_r, self.slip.i_l, False)
        e = self._compensated_error(t, odom, ages)
        t0 = time.perf_counter_ns()
        out = self.controller.step(e, ref, slip)
        ms = (time.perf_counter_ns() - t0) / 1e6
        self._publish(t, e, ms, out, ages)

    def _publish(self, t: float, e: np.ndarray | None, ms: float, out: ControlOutput, ages: dict[str, float]) -> None:
        self.compute_ms.append(ms)
        self.saturations += int(out.saturated)
        self.statuses[out.status] = self.statuses.get(out.status, 0) + 1
        for k, val in out.diagnostics.items():  # ControlOutput.detail is published, not summarised
            self.diag_max[k] = max(self.diag_max.get(k, -float("inf")), float(val))
        v, w = out.twist(self.robot.b)
        v, w, held = self._hold_on_aging_inputs(ages, float(v), float(w))
        if held:
            ages = {**ages, "held_for_aging_input": 1.0}
        cmd = Twist()
        cmd.linear.x, cmd.angular.z = float(v), float(w)
        self.pub_cmd.publish(cmd)
        self._diag(t, e, ms, out.status, out.v_r, out.v_l, out.saturated, {**out.diagnostics, **ages}, out.detail)

    # ------------------------------------------------------------------ inputs that stop arriving

    def _arrived(self, name: str, t: float) -> None:
        """An input's arrival: its intervals give the age past which it counts as aging."""
        last = self._arrival.get(name)
        if last is not None and t > last:
            self._gaps[name].append(t - last)
        self._arrival[name] = t

    def _aging_after_s(self, name: str) -> float | None:
        gaps = self._gaps[name]
        if len(gaps) < 3:  # not known yet (the first messages): not judged
            return None
        return max(AGING_INTERVALS * float(np.median(gaps)), AGING_MIN_S)

    def _hold_on_aging_inputs(self, ages: Mapping[str, float], v: float, w: float) -> tuple[float, float, bool]:
        """A command never extrapolated up on an input that stopped arriving (issue 27: a killed
        localiser's last /odom, held for the 1 s input timeout, let the tracking error (2.9) grow
        with the moving reference and the command rose 0.65 -> 1.09 m/s). While the estimate or
        the reference is aging (older than AGING_INTERVALS of its intervals, not yet stale), the
        last command computed on fresh inputs is held and ramped down linearly to zero at
        input_timeout_s, where the stale-input stop takes over (never above the speed of the last
        estimate); while only the slip is aging the command is capped at the held one (a stale
        slip is then passed on as invalid). Returns (v, w, held)."""
        timeout = self.params.input_timeout_s
        scale, aging = 1.0, []
        for name in INPUTS:
            after = self._aging_after_s(name)
            age = float(ages[f"age_{name}_s"])
            if after is None or age <= after or (name == "slip" and age > timeout):
                continue
            aging.append(name)
            if name != "slip":
                scale = min(scale, max(0.0, 1.0 - (age - after) / max(timeout - after, 1e-9)))
        if not aging:
            self._last_fresh = (v, w)
            return v, w, False
        self.held_ticks += 1
        lv, lw = self._last_fresh
        if aging == ["slip"]:  # the pose is fresh: the controller's own command, never above the held one
            cap = min(1.0, abs(lv) / abs(v)) if abs(v) > 1e-12 else 1.0
            return v * cap, w * cap, True
        if self.odom is not None:  # from the speed the robot had when last seen, not above it
            seen = abs(twist_of(self.odom)[0])
            scale *= min(1.0, seen / abs(lv)) if abs(lv) > 1e-12 else 1.0
        return lv * scale, lw * scale, True

    def _diag(self, t: float, e: np.ndarray | None, ms: float, status: str, vr: float, vl: float, sat: bool,
              extras: Mapping[str, float], detail: Mapping[str, float] | None = None) -> None:
        # summarised diagnostics first (params_clipped included, so the evaluation can take
        # their maxima from the topic), then the published-only detail as "detail/<key>"
        extras = {**extras, **{f"{DETAIL_PREFIX}{k}": v for k, v in (detail or {}).items()}}
        keys = list(extras)
        self.pub_diag.publish(ControllerDiagnostics(
            header=header(t, "base_link"), controller=self.controller.name, status=status,
            e_x=float(e[0]) if e is not None else 0.0, e_y=float(e[1]) if e is not None else 0.0,
            e_theta=float(e[2]) if e is not None else 0.0, v_r_cmd=float(vr), v_l_cmd=float(vl),
            compute_time_ms=float(ms), saturated=bool(sat), params_clipped=bool(extras.get("params_clipped", False)),
            rejected_messages=self.rejected.count, keys=keys, values=[float(extras[k]) for k in keys]))


def make_node(node: NodeHandle, parameters: NodeParameters = None) -> ControllerNode:
    """Factory: the node's own section and its :class:`ControllerInputs`. The controller
    instance, and its offline prepare step (cached), are built here from the configuration
    the run plan resolved (no second resolution: the period field is already synchronised)."""
    params, x = node_inputs(node, ControllerNodeParams, ControllerInputs, parameters)
    spec = registry.spec(x.controller)
    cls = spec.params_class()
    section = None if cls is None else from_mapping(cls, x.controller_params, where=spec.section or x.controller)
    config = ControllerConfig(robot=x.robot, ts=params.period_s, params=section, gains=dataclasses.asdict(params.gains))
    cache = Path(x.cache_dir) if x.cache_dir else None
    return ControllerNode(node, params, x.robot, registry.build_controller(x.controller, config,
                                                                           x.reference.trajectory(), cache),
                          x.path_topic)
