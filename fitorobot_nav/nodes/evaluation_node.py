"""Evaluation node: samples every topic of interest at a fixed rate into rows, and
builds the measured part of summary.json from topics only.

It is a node like the others (subscriptions only), so the same evaluation works on
any backend and in its own process: the rows become trajectory.csv and the metrics;
/controller/diagnostics, the localisers' diagnostics and /node_status (every node's
counters) give the compute times, statuses, vision and fault counts. Nothing reads
another node's attributes. With ``output_path`` set (multi-process runs) it writes
everything to that JSON file when it is shut down.
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_msgs_py import (
    ControllerDiagnostics,
    JointState,
    LocalizerDiagnostics,
    NodeStatus,
    Odometry,
    SlipEstimate,
    Twist,
    nanoseconds_from_time,
    yaw_from_quaternion,
)
from fitorobot_msgs_py import Path as NavPath
from fitorobot_nav.core.metrics import COV_COLUMNS, NEES_COLUMNS, nees, run_metrics
from fitorobot_nav.core.models import RobotParams, track_speeds, tracking_error
from fitorobot_nav.nodes.common import (
    DETAIL_PREFIX,
    STATUS_TOPIC,
    NodeParameters,
    RejectCounter,
    StatusReporter,
    node_inputs,
    pose_of,
    subscribe_finite,
)
from fitorobot_nav.runtime.api import QOS_LATCHED_READER, QOS_SENSOR_DATA, NodeHandle

#: the nodes whose rejected messages add up to faults.rejected_messages
FAULT_NODES = ("plant", "localiser", "controller", "track_loops")

# the sampled columns; then /odom's pose covariance (xy block, yaw variance) and its NEES
# against the true pose (computed from the columns by core.metrics.nees)
SAMPLED_COLUMNS = (
    "t", "x_ref", "y_ref", "th_ref", "x_true", "y_true", "th_true", "x_est", "y_est", "th_est",
    "e_x", "e_y", "e_th", "slip_r_true", "slip_l_true", "slip_r_est", "slip_l_est",
    "v_r_ref", "v_l_ref", "v_r_cmd", "v_l_cmd", "v_r_meas", "v_l_meas",
    "v_x_true", "v_y_true", "omega_true", *COV_COLUMNS,
)
COLUMNS = (*SAMPLED_COLUMNS, *NEES_COLUMNS)
# the 6x6 row-major pose covariance of nav_msgs/Odometry: xx, xy, yy, yaw-yaw
_COV_INDEX = (0, 1, 7, 35)


#: columns trajectory.csv carries when the run has them (a terrain map)
OPTIONAL_COLUMNS = ("soil_r", "soil_l", "soil_share_r", "soil_share_l")


@dataclass(frozen=True)
class NavigationInputs:
    """What the navigation metrics need besides topics: the planner's path topic and the
    terrain map (the evaluation, like the plant, may read it; nothing else does)."""

    path_topic: str = "/planner/path"
    terrain_map: str = ""
    terrains_dir: str = ""
    contact_length_m: float = 0.8


@dataclass(frozen=True)
class EvaluationParams:
    rate_hz: float = field(default=20.0, metadata={"range": (0.1, 1000.0), "doc": "sampling rate of trajectory.csv [Hz]"})


class _Series:
    """Values by stamp (integer ns); messages may arrive late or out of order."""

    def __init__(self) -> None:
        self.ns: list[int] = []
        self.vals: list[Any] = []

    def add(self, t_ns: int, value: Any) -> None:
        if not self.ns or t_ns >= self.ns[-1]:
            self.ns.append(t_ns)
            self.vals.append(value)
        else:
            k = bisect.bisect_right(self.ns, t_ns)
            self.ns.insert(k, t_ns)
            self.vals.insert(k, value)

    def at(self, t_ns: int, default: Any = None) -> Any:
        """The latest value stamped <= t_ns."""
        k = bisect.bisect_right(self.ns, t_ns)
        return self.vals[k - 1] if k else default

    def age_ns(self, t_ns: int) -> int | None:
        """How old the latest value stamped <= t_ns is (None: no value yet)."""
        k = bisect.bisect_right(self.ns, t_ns)
        return t_ns - self.ns[k - 1] if k else None

    def frozen_after_ns(self, floor_ns: int) -> int:
        """Older than this, the series has stopped (its source is stopped or dead): 3 of its
        median intervals, at least ``floor_ns``."""
        if len(self.ns) < 3:
            return floor_ns
        return max(floor_ns, 3 * int(np.median(np.diff(self.ns))))


class _LocaliserStats:
    def __init__(self) -> None:
        self.frames = 0
        self.lost_frames = 0
        self.outliers = 0
        self.frame_ms: list[float] = []
        self.flagged_frames = 0  # frames whose ground or pan match was not (fully) used (issue 11)
        self.rejected_by_reason: dict[str, int] = {}  # cumulative per reason, as last published

    def on_diag(self, m: LocalizerDiagnostics) -> None:
        self.frames += 1
        self.lost_frames = int(m.lost_frames)
        self.outliers = int(m.rejected_outliers)
        self.frame_ms.append(float(m.frame_time_ms))
        self.flagged_frames += int(bool(m.ground_reject or m.pan_reject))
        self.rejected_by_reason = {str(k): int(n) for k, n in zip(m.reject_reasons, m.reject_counts)}

    def counts(self) -> dict[str, Any]:
        return {"frames": self.frames, "lost_frames": self.lost_frames, "outliers": self.outliers,
                "flagged_frames": self.flagged_frames, "rejected_by_reason": dict(self.rejected_by_reason)}


class EvaluationNode:
    def __init__(self, node: NodeHandle, params: EvaluationParams, robot: RobotParams,
                 extra_odom_topics: tuple[str, ...] = (), *, plan_duration_s: float = math.inf,
                 localiser_vision: bool = False, diagnostics_topic: str = "/localiser/diagnostics",
                 extra_localisers: dict[str, str] | None = None, output_path: str = "",
                 navigation: NavigationInputs | None = None) -> None:
        self.node, self.robot = node, robot
        self.rate_hz = params.rate_hz
        self.frozen_truth_rows = 0  # ticks left out of the table: the ground truth had stopped
        self._setup_navigation(navigation or NavigationInputs())
        self.plan_duration_s, self.localiser_vision, self.output_path = plan_duration_s, localiser_vision, output_path
        # controller diagnostics (non-stale ticks) and node counters, from topics
        self.compute_ms: list[float] = []
        self.saturations = 0
        self.statuses: dict[str, int] = {}
        self.cert = {"controller_steps": 0, "mismatch_checked_steps": 0, "mismatch_outside_W_steps": 0,
                     "params_clipped_steps": 0, "speed_clipped_steps": 0, "slip_clipped_steps": 0,
                     "range_checked_steps": 0}
        self.diag_max: dict[str, float] = {}
        self._exceedances: list[dict[str, Any]] = []  # steps whose mismatch left W (issue 25)
        self._w_coverage: float | None = None
        self._loc_cov: dict[str, Any] = {"steps": 0, "inside": 0, "inside_x": 0, "inside_y": 0, "inside_theta": 0,
                                         "confidence": float("nan")}
        self.node_status: dict[str, NodeStatus] = {}
        self.localiser = _LocaliserStats()
        self.localisers = {name: _LocaliserStats() for name in (extra_localisers or {})}
        # like every node, the evaluation drops (and counts) messages with NaN/inf fields
        self.rejected = RejectCounter()
        # input health as the controller reports it on /controller/diagnostics (age_*, stale_*)
        self.controller_ticks = 0
        self.idle_ticks = 0  # ticks the controller commanded a stop for stale/missing inputs
        self.stale_ticks: dict[str, int] = {}
        self.max_input_age_s: dict[str, float] = {}
        # (diagnostics are counted, not filtered: a NaN margin must not hide a tick)
        node.create_subscription(ControllerDiagnostics, "/controller/diagnostics", self._on_ctrl_diag)
        node.create_subscription(LocalizerDiagnostics, diagnostics_topic, self.localiser.on_diag)
        for name, topic in (extra_localisers or {}).items():
            node.create_subscription(LocalizerDiagnostics, topic, self.localisers[name].on_diag)
        node.create_subscription(NodeStatus, STATUS_TOPIC, self._on_status, QOS_LATCHED_READER)
        self.status = StatusReporter(node, RejectCounter())
        # every sampled topic is kept as a series by stamp; a row at tick t takes, from each,
        # the latest value stamped <= t. In process that is the latest received (identical to
        # sampling on arrival); across processes it does not depend on arrival order or lag.
        self._ticks: list[int] = []
        self._extra = {tp: _Series() for tp in extra_odom_topics}  # side-by-side localisers
        for tp in extra_odom_topics:
            subscribe_finite(node, Odometry, tp, self._pose_into(self._extra[tp]), self.rejected)
        self._ref, self._gt, self._odom = _Series(), _Series(), _Series()
        self._slip_true, self._slip_est, self._cmd, self._meas = _Series(), _Series(), _Series(), _Series()
        subscribe_finite(node, Odometry, "/reference", self._on_ref, self.rejected)
        self._gt_twist = _Series()  # true body-frame v_x, v_y, omega (the lateral skid)
        subscribe_finite(node, Odometry, "/ground_truth/odom", self._on_gt, self.rejected)
        subscribe_finite(node, Odometry, "/odom", self._pose_into(self._odom), self.rejected)
        subscribe_finite(node, SlipEstimate, "/ground_truth/slip", self._slip_into(self._slip_true), self.rejected)
        self.slip_counts = {"messages": 0, "held": 0, "invalid": 0}
        subscribe_finite(node, SlipEstimate, "/slip", self._on_slip, self.rejected)
        subscribe_finite(node, Twist, "/cmd_vel", self._on_cmd, self.rejected)
        subscribe_finite(node, JointState, "/joint_states", self._on_js, self.rejected, QOS_SENSOR_DATA)
        node.create_timer(1.0 / params.rate_hz, self._tick)

    @staticmethod
    def _pose_into(series: _Series) -> Callable[[Odometry], None]:
        """Store the pose and its covariance (COV_COLUMNS) by stamp."""
        def store(m: Odometry) -> None:
            cov = m.pose.covariance
            series.add(nanoseconds_from_time(m.header.stamp),
                       np.concatenate([pose_of(m), [float(cov[k]) for k in _COV_INDEX]]))
        return store

    def _on_gt(self, m: Odometry) -> None:
        t_ns = nanoseconds_from_time(m.header.stamp)
        self._gt.add(t_ns, pose_of(m))
        tw = m.twist.twist
        self._gt_twist.add(t_ns, (tw.linear.x, tw.linear.y, tw.angular.z))

    @staticmethod
    def _slip_into(series: _Series) -> Callable[[SlipEstimate], None]:
        def store(m: SlipEstimate) -> None:
            series.add(nanoseconds_from_time(m.header.stamp), np.array([m.slip_right, m.slip_left]))
        return store

    def _on_slip(self, m: SlipEstimate) -> None:
        self._slip_est.add(nanoseconds_from_time(m.header.stamp), np.array([m.slip_right, m.slip_left]))
        c = self.slip_counts
        c["messages"] += 1
        c["held"] += int(m.held)
        c["invalid"] += int(not m.valid)

    def _on_ref(self, m: Odometry) -> None:
        b = self.robot.b
        v, w = m.twist.twist.linear.x, m.twist.twist.angular.z
        self._ref.add(nanoseconds_from_time(m.header.stamp), (pose_of(m), v + 0.5 * b * w, v - 0.5 * b * w))

    def _on_ctrl_diag(self, m: ControllerDiagnostics) -> None:
        self._count_input_health(m)
        if m.status in ("inputs_stale", "inputs_waiting"):  # no controller step was taken on this tick
            return
        self.compute_ms.append(float(m.compute_time_ms))
        self.saturations += int(m.saturated)
        self.statuses[m.status] = self.statuses.get(m.status, 0) + 1
        self._count_certificate(m)
        for k, val in zip(m.keys, m.values):
            if not k.startswith((DETAIL_PREFIX, "age_", "stale_")):  # detail (LMI weights), input ages: not summarised
                self.diag_max[k] = max(self.diag_max.get(k, -float("inf")), float(val))

    def _count_certificate(self, m: ControllerDiagnostics) -> None:
        """The tube certificate (the one-step mismatch inside W, docs/mpc.md) and the steps whose
        parameters left the certified ranges, counted per controller step from the topic."""
        cert = self.cert
        cert["controller_steps"] += 1
        cert["params_clipped_steps"] += int(bool(m.params_clipped))
        self._record_exceedance(m)
        self._count_localisation_coverage(m)
        for k, v in zip(m.keys, m.values):
            if k == "mismatch_margin":
                cert["mismatch_checked_steps"] += 1
                cert["mismatch_outside_W_steps"] += int(float(v) < -1e-9)  # as the controller counts it
            elif k in ("speed_clipped", "slip_clipped"):
                cert[f"{k}_steps"] += int(float(v) > 0.5)
                # a controller with certified parameter ranges (LMI, MPC) reports both keys
                cert["range_checked_steps"] += int(k == "slip_clipped")

    def _record_exceedance(self, m: ControllerDiagnostics) -> None:
        """Each step whose one-step mismatch left W: when (stamp), which component and by how much
        (|w| / W_j), kept for the summary (issue 25); and what W is (w_coverage: 1 = a bound)."""
        d = dict(zip(m.keys, m.values))
        if "w_coverage" in d:
            self._w_coverage = float(d["w_coverage"])
        if float(d.get("mismatch_margin", 0.0)) >= -1e-9:
            return
        ratios = {name: float(d.get(f"mismatch_ratio_{c}", 0.0)) for c, name in (("x", "x"), ("y", "y"), ("t", "theta"))}
        comp = max(ratios, key=lambda c: ratios[c])
        self._exceedances.append({"t_s": round(nanoseconds_from_time(m.header.stamp) * 1e-9, 3),
                                  "step": self.cert["controller_steps"], "component": comp,
                                  "ratio_to_W": round(ratios[comp], 3),
                                  "stop_mode": bool(d.get("stop_mode", 0.0) > 0.5)})

    def _count_localisation_coverage(self, m: ControllerDiagnostics) -> None:
        """ORACLE (evaluation only): is the true localisation error inside the box L_k the tube MPC
        took from the filter's covariance (loc_box_*, at loc_confidence)? The estimate the step
        used (latest /odom stamped <= the step) against the ground truth at the estimate's stamp,
        in the error frame of (2.9): delta = R(theta_est) (p_true - p_est), theta_true - theta_est."""
        d = dict(zip(m.keys, m.values))
        if "loc_box_x" not in d:
            return
        t_ns = nanoseconds_from_time(m.header.stamp)
        k = bisect.bisect_right(self._odom.ns, t_ns)
        if not k:
            return
        est_ns, est = self._odom.ns[k - 1], self._odom.vals[k - 1]
        gt = self._gt.at(est_ns)
        if gt is None:
            return
        c, s_ = math.cos(est[2]), math.sin(est[2])
        dx, dy = gt[0] - est[0], gt[1] - est[1]
        delta = np.array([c * dx + s_ * dy, -s_ * dx + c * dy, math.remainder(gt[2] - est[2], math.tau)])
        box = np.array([d["loc_box_x"], d["loc_box_y"], d["loc_box_t"]])
        cov = self._loc_cov
        cov["steps"] += 1
        in_box = bool(np.all(np.abs(delta) <= box))
        if "loc_radius" in d:  # the stated set is the ellipsoid the box bounds (tube_mpc.localisation_box)
            sig = np.array([[d["loc_var_x"], d["loc_cov_xy"], 0.0], [d["loc_cov_xy"], d["loc_var_y"], 0.0],
                            [0.0, 0.0, d["loc_var_t"]]])
            try:
                inside = float(delta @ np.linalg.solve(sig, delta)) <= d["loc_radius"] ** 2
            except np.linalg.LinAlgError:
                inside = in_box
        else:
            inside = in_box
        cov["inside"] += int(inside)
        cov["inside_box"] = cov.get("inside_box", 0) + int(in_box)
        for j, name in enumerate(("x", "y", "theta")):
            cov[f"inside_{name}"] += int(abs(delta[j]) <= box[j])
        cov["confidence"] = float(d.get("loc_confidence", float("nan")))

    def localisation_coverage(self) -> dict[str, Any] | None:
        """The online W's localisation part: its stated confidence and the measured coverage (oracle)."""
        c = self._loc_cov
        if not c["steps"]:
            return None
        n = c["steps"]
        return {"confidence": c["confidence"], "steps": n, "coverage": c["inside"] / n,
                "coverage_bounding_box": c.get("inside_box", 0) / n,
                **{f"coverage_{k}": c[f"inside_{k}"] / n for k in ("x", "y", "theta")},
                "oracle": "ground truth, evaluation only"}

    def certificate(self) -> dict[str, Any]:
        c: dict[str, Any] = dict(self.cert)
        n = c["mismatch_checked_steps"]
        c["mismatch_inside_W_steps"] = n - c["mismatch_outside_W_steps"]
        c["mismatch_inside_W_fraction"] = (c["mismatch_inside_W_steps"] / n) if n else None
        ex = self._exceedances
        c["W_coverage_level"] = self._w_coverage  # 1.0: W is a bound
        c["exceedances"] = ex[:50]
        c["worst_exceedance"] = max(ex, key=lambda r: r["ratio_to_W"]) if ex else None
        c["localisation_part"] = self.localisation_coverage()
        return c

    def _count_input_health(self, m: ControllerDiagnostics) -> None:
        self.controller_ticks += 1
        self.idle_ticks += int(m.status in ("inputs_stale", "inputs_waiting"))
        for k, v in zip(m.keys, m.values):
            if k.startswith("stale_"):
                name = k[len("stale_"):]
                self.stale_ticks[name] = self.stale_ticks.get(name, 0) + int(v > 0.5)
            elif k.startswith("age_") and k.endswith("_s"):
                name = k[len("age_"):-len("_s")]
                self.max_input_age_s[name] = max(self.max_input_age_s.get(name, 0.0), float(v))

    def input_health(self) -> dict[str, Any]:
        """Stale-input counts for summary.json (from /controller/diagnostics)."""
        n = max(self.controller_ticks, 1)
        return {
            "controller_ticks": self.controller_ticks,
            "idle_ticks": self.idle_ticks,
            "idle_fraction": self.idle_ticks / n,
            "stale_ticks": dict(sorted(self.stale_ticks.items())),
            "stale_fraction": {k: v / n for k, v in sorted(self.stale_ticks.items())},
            "max_age_s": dict(sorted(self.max_input_age_s.items())),
        }

    def _on_status(self, m: NodeStatus) -> None:
        self.node_status[m.node] = m

    def counter(self, node: str, key: str) -> float:
        m = self.node_status.get(node)
        if m is None:
            return 0.0
        return float(dict(zip(m.keys, m.values)).get(key, 0.0))

    def _track_energy(self) -> float | None:
        m = self.node_status.get("plant")
        got = dict(zip(m.keys, m.values)) if m is not None else {}
        return float(got["track_energy_j"]) if "track_energy_j" in got else None

    def _now_ns(self) -> int:
        return round(self.node.now() * 1e9)

    def _on_cmd(self, m: Twist) -> None:
        # Twist has no stamp: its arrival time
        self._cmd.add(self._now_ns(), np.array(track_speeds(m.linear.x, m.angular.z, self.robot.b)))

    def _on_js(self, m: JointState) -> None:
        if len(m.velocity) == 2:
            self._meas.add(nanoseconds_from_time(m.header.stamp), self.robot.rho * np.asarray(m.velocity, dtype=float))

    def _tick(self) -> None:
        self._ticks.append(self._now_ns())

    # -- navigation: the followed path, the outcome, the soil under each track (issue 23)
    def _setup_navigation(self, nav: NavigationInputs) -> None:
        self.nav = nav
        self._paths: list[tuple[float, np.ndarray]] = []
        self._path_times: list[np.ndarray] = []
        self.terrain_map = None
        if nav.terrain_map:
            from fitorobot_nav.core.sim.terrain_map import load_terrain_map

            self.terrain_map, _ = load_terrain_map(nav.terrain_map, nav.terrains_dir)
        self.node.create_subscription(NavPath, nav.path_topic, self._on_path, QOS_LATCHED_READER)

    def _on_path(self, m: NavPath) -> None:
        geo = np.asarray([[p.pose.position.x, p.pose.position.y, yaw_from_quaternion(p.pose.orientation)]
                          for p in m.poses], dtype=float).reshape(-1, 3)
        t = nanoseconds_from_time(m.header.stamp) / 1e9
        times = np.asarray([nanoseconds_from_time(p.header.stamp) / 1e9 for p in m.poses], dtype=float)
        keep = [k for k, p in enumerate(self._paths) if p[0] < t]
        self._paths = [self._paths[k] for k in keep] + [(t, geo)]
        self._path_times = [self._path_times[k] for k in keep] + [times]

    def followed_path(self) -> np.ndarray:
        """(m, 3) x, y, theta: the planner's paths in force, each until the next re-plan."""
        parts = []
        for k, (_t0, geo) in enumerate(self._paths):
            if k + 1 < len(self._paths):
                # the poses' stamps are their reference times: keep those before the re-plan
                geo = geo[self._path_times[k] < self._paths[k + 1][0]]
            parts.append(geo)
        return np.concatenate(parts) if parts else np.zeros((0, 3))

    def soil_columns(self, table: dict[str, np.ndarray]) -> dict[str, Any]:
        """soil_r, soil_l (the soil with the largest share under each track) and each track's
        share of it, from the true pose and the terrain map (none without a map)."""
        tm = self.terrain_map
        if tm is None or len(table["t"]) == 0:
            return {}
        pose = np.column_stack([table["x_true"], table["y_true"], table["th_true"]])
        shares = np.stack([tm.track_shares(p, self.robot.b, self.nav.contact_length_m) for p in pose])
        dom = np.argmax(shares, axis=-1)
        names = np.asarray(tm.soil_names, dtype=object)
        return {"soil_r": names[dom[:, 0]], "soil_l": names[dom[:, 1]],
                "soil_share_r": shares[:, 0].max(-1), "soil_share_l": shares[:, 1].max(-1)}

    def navigation(self, table: dict[str, np.ndarray]) -> dict[str, Any]:
        """The run's navigation outcome (the planner's checkers on /node_status), the path
        metrics from the true pose, the track energy and (with a terrain map) the slip
        estimate per soil and its settling after each transition."""
        from fitorobot_nav.core.navigation import OUTCOME_BY_CODE, OUTCOMES
        from fitorobot_nav.core.path_metrics import slip_by_soil

        code = self.counter("planner", "outcome")
        outcome = OUTCOME_BY_CODE.get(code, "running")
        if outcome == "running":
            outcome = "timed_out"
        t_out = self.counter("planner", "outcome_t")
        goal = (self.counter("planner", "goal_x"), self.counter("planner", "goal_y"), self.counter("planner", "goal_theta"))
        err, name = OUTCOMES[outcome]
        out: dict[str, Any] = {"outcome": outcome, "nav2_error_code": err, "nav2_error_name": name,
                               "outcome_time_s": t_out if outcome != "timed_out" else None,
                               "time_to_goal_s": t_out if outcome == "goal_reached" else None,
                               "goal": list(goal), "replans": int(self.counter("planner", "replans")),
                               "refused_plans": int(self.counter("planner", "refused_plans"))}
        n = len(table["t"])
        if n:
            xt, yt, tht = table["x_true"][-1], table["y_true"][-1], table["th_true"][-1]
            out["final_position_error_m"] = float(math.hypot(xt - goal[0], yt - goal[1]))
            out["final_heading_error_deg"] = float(abs(math.degrees(math.remainder(tht - goal[2], 2 * math.pi))))
        # the path followed, re-plans included: each published path up to the next one's start
        out["followed_path"] = self.followed_path().tolist()
        out["track_energy_j"] = self._track_energy()
        if "soil_r" in table:
            full = np.column_stack([table["soil_share_r"] > 0.999, table["soil_share_l"] > 0.999])
            soils = [[str(a), str(b)] for a, b in zip(table["soil_r"], table["soil_l"])]
            true = np.column_stack([table["slip_r_true"], table["slip_l_true"]])
            est = np.column_stack([table["slip_r_est"], table["slip_l_est"]])
            out["terrain"] = {"map": self.nav.terrain_map,
                              **slip_by_soil(table["t"], soils, full, true, est)}
        return out

    def results(self) -> dict[str, Any]:
        """The measured blocks of summary.json (same keys and order as the summary)."""
        table = self.table()
        metrics = run_metrics(table, self.plan_duration_s)
        cm = np.asarray(self.compute_ms) if self.compute_ms else np.zeros(1)
        compute = {"controller_ms_median": float(np.median(cm)), "controller_ms_p99": float(np.percentile(cm, 99))}
        if self.localiser_vision:
            ms = np.asarray(self.localiser.frame_ms) if self.localiser.frame_ms else np.zeros(1)
            compute.update(localiser_frame_ms_median=float(np.median(ms)), localiser_frame_ms_p99=float(np.percentile(ms, 99)))
        rejected = sum(int(m.rejected_messages) for n, m in self.node_status.items() if n in FAULT_NODES)
        return {
            "distance_m": metrics["distance_m"],
            "tracking": metrics["tracking"],
            "localization": metrics["localization"],
            # /slip messages held (no measurement: the value kept, its variance growing) or invalid
            "slip": {**metrics["slip"], "messages": self.slip_counts["messages"],
                     "held_messages": self.slip_counts["held"], "invalid_messages": self.slip_counts["invalid"]},
            "plant": metrics["plant"],
            # the dynamic plant's track energy (None on the kinematic plant), for the path block
            "track_energy_j": self._track_energy(),
            "compute": compute,
            "constraints": {"state_violations": metrics["state_violations"], "input_violations": int(self.saturations)},
            "faults": {"rejected_messages": int(rejected),
                       "command_timeouts": int(self.counter("track_loops", "command_timeouts")),
                       "evaluation_rejected_messages": int(self.rejected.count),
                       "frozen_truth_samples": int(self.frozen_truth_rows)},
            # input ages as the controller saw them (stale: older than controller.input_timeout_s)
            "inputs": self.input_health(),
            "vision": self.localiser.counts() if self.localiser_vision else {},
            "controller_status": dict(sorted(self.statuses.items())),
            "certificate": self.certificate(),
            "controller_diagnostics_max": dict(sorted(self.diag_max.items())),
            "track_saturated_steps": int(self.counter("track_loops", "saturated_steps")),
            "nodes_reporting": sorted(self.node_status),
            "localisers": {"main": self.localiser.counts(), **{n: s.counts() for n, s in self.localisers.items()}},
            "navigation": self.navigation(table),
        }

    def close(self) -> None:
        """At shutdown: write the table and the results to ``output_path`` (if set)."""
        if not self.output_path:
            return
        table = self.table()
        # stopped before two samples (Ctrl-C while the nodes start): nothing to evaluate, no results
        results = self.results() if len(table["t"]) >= 2 else None
        data = {"results": results, "table": {k: np.asarray(v).tolist() for k, v in table.items()}}
        path = Path(self.output_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data), encoding="utf-8")
        tmp.replace(path)

    def table(self) -> dict[str, np.ndarray]:
        """The rows sampled at the ticks (SAMPLED_COLUMNS) and the NEES columns; per
        side-by-side localiser on topic T: ``pose@T`` (n x 3), ``cov@T`` (n x 4, COV_COLUMNS)
        and ``nees_position@T``, ``nees_heading@T``, ``position_sigma_m@T``."""
        rows: list[list[float]] = []
        extra: dict[str, list[np.ndarray]] = {tp: [] for tp in self._extra}
        zero, nan7 = np.zeros(2), np.full(7, np.nan)
        # a frozen truth (the plant stopped, issue 27 row 8) is no sample: its rows are left out
        frozen = self._gt.frozen_after_ns(round(1.5e9 / self.rate_hz))
        self.frozen_truth_rows = 0
        for t_ns in self._ticks:
            r, gt = self._ref.at(t_ns), self._gt.at(t_ns)
            if r is None or gt is None:
                continue
            if (self._gt.age_ns(t_ns) or 0) > frozen:
                self.frozen_truth_rows += 1
                continue
            ref, v_r_ref, v_l_ref = r
            est = self._odom.at(t_ns, nan7)
            e = tracking_error(ref, gt)
            rows.append([t_ns / 1e9, *ref, *gt, *est[:3], *e, *self._slip_true.at(t_ns, zero),
                         *self._slip_est.at(t_ns, zero), v_r_ref, v_l_ref, *self._cmd.at(t_ns, zero),
                         *self._meas.at(t_ns, zero), *self._gt_twist.at(t_ns, (0.0, 0.0, 0.0)), *est[3:]])
            for tp, series in self._extra.items():
                extra[tp].append(series.at(t_ns, nan7))
        a = np.asarray(rows, dtype=float).reshape(-1, len(SAMPLED_COLUMNS))
        out = {c: a[:, k] for k, c in enumerate(SAMPLED_COLUMNS)}
        true = a[:, 4:7]
        out.update(nees(true, a[:, 7:10], np.column_stack([out[c] for c in COV_COLUMNS])))
        out.update(self.soil_columns(out))
        for tp, prow in extra.items():
            pc = np.asarray(prow, dtype=float).reshape(-1, 7)
            out[f"pose@{tp}"], out[f"cov@{tp}"] = pc[:, :3], pc[:, 3:]
            out.update({f"{k}@{tp}": v for k, v in nees(true, pc[:, :3], pc[:, 3:]).items()})
        return out


@dataclass(frozen=True)
class EvaluationInputs:
    """The evaluation's run-level inputs (beside its own section), filled in by the run plan:
    what it listens to (the main localiser's diagnostics, the side-by-side localisers'
    topics as parallel lists, the planner's path topic), the terrain map it may read and
    where it writes its results."""

    robot: RobotParams = field(default_factory=RobotParams)
    plan_duration_s: float = math.inf
    localiser_vision: bool = False  # the main localiser is a vision one (its frame counts are reported)
    diagnostics_topic: str = "/localiser/diagnostics"
    extra_localisers: tuple[str, ...] = ()
    extra_odom_topics: tuple[str, ...] = ()
    extra_diagnostics_topics: tuple[str, ...] = ()
    output_path: str = ""
    terrain_map: str = ""
    terrains_dir: str = ""
    contact_length_m: float = 0.8
    path_topic: str = "/planner/path"

    def __post_init__(self) -> None:
        if not len(self.extra_localisers) == len(self.extra_odom_topics) == len(self.extra_diagnostics_topics):
            raise ValueError("extra_localisers, extra_odom_topics and extra_diagnostics_topics differ in length")


def make_node(node: NodeHandle, parameters: NodeParameters = None) -> EvaluationNode:
    """Factory: the node's own section and its :class:`EvaluationInputs`."""
    params, x = node_inputs(node, EvaluationParams, EvaluationInputs, parameters)
    return EvaluationNode(node, params, x.robot, x.extra_odom_topics, plan_duration_s=x.plan_duration_s,
                          localiser_vision=x.localiser_vision, diagnostics_topic=x.diagnostics_topic,
                          extra_localisers=dict(zip(x.extra_localisers, x.extra_diagnostics_topics)),
                          output_path=x.output_path,
                          navigation=NavigationInputs(path_topic=x.path_topic, terrain_map=x.terrain_map,
                                                      terrains_dir=x.terrains_dir, contact_length_m=x.contact_length_m))
