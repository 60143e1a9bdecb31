"""Layer 2 motion-controller node.

Every Ts (default 0.35 s, the book's period) it takes the latest /reference,
/odom and /slip, forms the tracking error (2.9), calls the configured controller
and publishes /cmd_vel (geometry_msgs/Twist: theoretical v and omega of the
commanded track speeds) and /controller/diagnostics.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fitorobot_msgs_py import (
    ControllerDiagnostics,
    Odometry,
    SlipEstimate,
    Twist,
    nanoseconds_from_time,
    yaw_from_quaternion,
)
from fitorobot_msgs_py import Path as NavPath
from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.base import Controller, ReferenceState
from fitorobot_nav.core.control.base import SlipEstimate as CoreSlip
from fitorobot_nav.core.control.linear import LinearGains
from fitorobot_nav.core.control.registry import ControllerSection
from fitorobot_nav.core.models import RobotParams, tracking_error
from fitorobot_nav.core.path_planner import SampledPreview
from fitorobot_nav.nodes.common import (
    DETAIL_PREFIX,
    RejectCounter,
    StatusReporter,
    header,
    node_parameters,
    pose_of,
    subscribe_finite,
    twist_of,
)
from fitorobot_nav.nodes.planner_node import trajectory_from_parameters
from fitorobot_nav.params import from_mapping
from fitorobot_nav.runtime.api import QOS_LATCHED_READER, NodeHandle


@dataclass(frozen=True)
class ControllerNodeParams:
    period_s: float = field(default=0.35, metadata={"range": (0.005, 5.0), "doc": "motion-control period Ts [s]"})
    gains: LinearGains = field(default_factory=LinearGains)
    input_timeout_s: float = field(default=1.0, metadata={"range": (0.01, 60.0), "doc": "stop commanding (zero twist) if /odom or /reference is older than this [s]; a /slip older than this is passed on as invalid. Ages count from the start of the run"})


#: the inputs whose age the controller checks every tick (diagnostics keys age_<name>_s, stale_<name>)
INPUTS = ("reference", "estimate", "slip")


class ControllerNode:
    def __init__(self, node: NodeHandle, params: ControllerNodeParams, robot: RobotParams, controller: Controller,
                 path_topic: str = "/planner/path") -> None:
        self.node, self.params, self.robot, self.controller = node, params, robot, controller
        self.rejected = RejectCounter()
        self.status = StatusReporter(node, self.rejected)
        self.ref: ReferenceState | None = None
        self.odom: Odometry | None = None
        self.slip = CoreSlip()
        # ages count from the node's start (sim time 0 in a run; the wall clock for a node on its own)
        self._ref_t = self._odom_t = self._slip_t = node.now()
        self._stale: dict[str, bool] = dict.fromkeys(INPUTS, False)
        self.compute_ms: list[float] = []
        self.saturations = 0
        self.statuses: dict[str, int] = {}
        self.diag_max: dict[str, float] = {}  # largest value of each scalar diagnostic (e.g. e'Pe)
        self.pub_cmd = node.create_publisher(Twist, "/cmd_vel")
        self.pub_diag = node.create_publisher(ControllerDiagnostics, "/controller/diagnostics")
        subscribe_finite(node, Odometry, "/reference", self._on_reference, self.rejected)
        subscribe_finite(node, Odometry, "/odom", self._on_odom, self.rejected)
        subscribe_finite(node, SlipEstimate, "/slip", self._on_slip, self.rejected)
        # a re-plan (/plan, /goal_pose): the predictive controller's preview follows the new path
        node.create_subscription(NavPath, path_topic, self._on_path, QOS_LATCHED_READER)
        self.timer = node.create_timer(params.period_s, self._tick)

    def _on_reference(self, msg: Odometry) -> None:
        v, w = twist_of(msg)
        p = pose_of(msg)
        b = self.robot.b
        self.ref = ReferenceState(self.node.now(), float(p[0]), float(p[1]), float(p[2]), v + 0.5 * b * w, v - 0.5 * b * w)
        self._ref_t = self.node.now()

    def _on_path(self, msg: NavPath) -> None:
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

    def _on_slip(self, msg: SlipEstimate) -> None:
        self.slip = CoreSlip(msg.slip_right, msg.slip_left, bool(msg.valid))
        self._slip_t = self.node.now()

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
        e = tracking_error(ref.pose, pose_of(odom))
        t0 = time.perf_counter_ns()
        out = self.controller.step(e, ref, slip)
        ms = (time.perf_counter_ns() - t0) / 1e6
        self.compute_ms.append(ms)
        self.saturations += int(out.saturated)
        self.statuses[out.status] = self.statuses.get(out.status, 0) + 1
        for k, val in out.diagnostics.items():  # ControlOutput.detail is published, not summarised
            self.diag_max[k] = max(self.diag_max.get(k, -float("inf")), float(val))
        v, w = out.twist(self.robot.b)
        cmd = Twist()
        cmd.linear.x, cmd.angular.z = float(v), float(w)
        self.pub_cmd.publish(cmd)
        self._diag(t, e, ms, out.status, out.v_r, out.v_l, out.saturated, {**out.diagnostics, **ages}, out.detail)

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


def make_node(node: NodeHandle) -> ControllerNode:
    """Factory: the node's own section plus ``robot``, ``controller`` (registry name),
    ``controller_params`` (its registry section, validated and period-synchronised by the
    launcher), ``scenario`` (for the preview and offline designs), ``grid_dt`` and
    ``cache_dir`` (where offline designs are cached). The controller instance, and its
    offline prepare step (cached), are built here."""
    params, x = node_parameters(node, ControllerNodeParams, {
        "robot": RobotParams, "controller": None, "controller_params": None, "scenario": None, "grid_dt": None,
        "cache_dir": None, "path_topic": None})
    robot = x["robot"]
    name = str(x["controller"] or "fl")
    trajectory = trajectory_from_parameters(x["scenario"], robot.b, float(x["grid_dt"] or 0.01))
    spec = registry.spec(name)
    cls = spec.params_class()
    section = None
    if cls is not None:
        section = ControllerSection(from_mapping(cls, x["controller_params"] or {}, where=spec.section or name),
                                    frozenset((x["controller_params"] or {}).keys()))
    config = registry.resolve_config(name, robot, params.period_s, section, dataclasses.asdict(params.gains))
    cache = Path(x["cache_dir"]) if x["cache_dir"] else None
    return ControllerNode(node, params, robot, registry.build_controller(name, config, trajectory, cache),
                          str(x["path_topic"] or "/planner/path"))
