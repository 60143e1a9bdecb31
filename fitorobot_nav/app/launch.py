"""Running a run plan (:mod:`fitorobot_nav.app.plan`): in this process, or one process per
node through :mod:`fitorobot_nav.app.launcher`; and turning what the evaluation node
received on topics into summary.json.

:func:`execute` runs a :class:`~fitorobot_nav.app.plan.RunPlan`; :func:`run` is the short
form ``execute(make_plan(opts, cfg, ...))`` that experiments and tests use. The names of
:mod:`fitorobot_nav.app.config` and :mod:`fitorobot_nav.app.plan` are importable from here
too (where they lived before the plan).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.app.config import (
    NODE_PARAMS,
    SCENARIOS,
    TERRAINS,
    StackConfig,
    cache_dir,
    config_dir,
    deep_merge,
    load_config,
    load_scenario,
    load_terrain,
    parameter_sections,
    profile_names,
    resolve_profile,
)
from fitorobot_nav.app.plan import (
    GraphPlan,
    LaunchSettings,
    NodeSpec,
    Overrides,
    RunOptions,
    RunPlan,
    make_plan,
)
from fitorobot_nav.app.versions import numerical_versions
from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.base import Controller
from fitorobot_nav.core.path_planner import plan_trajectory
from fitorobot_nav.core.planning import Scenario, Trajectory
from fitorobot_nav.core.sim.terrain import TerrainParams
from fitorobot_nav.nodes.localiser_node import LocaliserNodeParams
from fitorobot_nav.params import ConfigError
from fitorobot_nav.reporting.health import run_status
from fitorobot_nav.runtime.api import make_transport

__all__ = [
    "NODE_PARAMS", "SCENARIOS", "TERRAINS", "GraphPlan", "LaunchSettings", "NodeSpec", "Overrides", "RunFailed",
    "RunOptions", "RunPlan", "RunResult", "StackConfig", "build_controller", "build_graph", "cache_dir",
    "config_dir", "deep_merge", "execute", "load_config", "load_scenario", "load_terrain", "load_trajectory",
    "make_plan", "parameter_sections", "profile_names", "resolve_profile", "run", "run_processes",
]


def build_controller(name: str, cfg: StackConfig, trajectory: Trajectory,
                     extras: Mapping[str, Any] | None = None) -> Controller:
    """Controller ``name`` outside a run (replay, bench, tests): its offline step cached under
    :func:`cache_dir`, as the controller node builds its own from the plan."""
    return registry.build_controller(name, cfg.controller_config(name), trajectory, cache_dir(), extras)


def load_trajectory(name: str, robot: Any, grid_dt: float = 0.01) -> Trajectory:
    try:
        return plan_trajectory(load_scenario(name), robot.b, grid_dt)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


@dataclass(frozen=True)
class RunResult:
    summary: dict[str, Any]
    table: dict[str, np.ndarray]
    trajectory: Trajectory
    # name -> {frames, lost_frames, outliers} of each vision localiser ({} otherwise), from its diagnostics topic
    localisers: dict[str, dict[str, int]] = field(default_factory=dict)


def navigation_status(nav: Mapping[str, Any], status: str, reasons: list[str]) -> tuple[str, list[str]]:
    """A run that did not reach its goal is never "ok": its status is the outcome
    (failed_to_make_progress, timed_out; exit code 4), the reason first."""
    outcome = nav.get("outcome")
    if outcome in (None, "goal_reached") or status == "failed":
        return status, reasons
    if outcome == "timed_out" and nav.get("cut_short"):
        # --duration ended the run before its plan: the goal was not asked for (a partial run)
        return status, reasons
    why = {"failed_to_make_progress": "the robot did not move {r} m within {a} s (Nav2 FAILED_TO_MAKE_PROGRESS)",
           "timed_out": "the run ended before the goal checker saw the goal reached"}[outcome]
    pc = nav.get("progress_checker", {})
    text = why.format(r=pc.get("required_movement_radius", 0.5), a=pc.get("movement_time_allowance", 10.0))
    t = nav.get("outcome_time_s")
    where = f" at t = {t:.1f} s" if t is not None else ""
    fin = nav.get("final_position_error_m")
    tail = f"; final position error {fin:.2f} m" if fin is not None else ""
    return outcome, [f"{outcome}{where}: {text}{tail}", *reasons]


def build_graph(opts: RunOptions, cfg: StackConfig, terrain_override: TerrainParams | None = None,
                scenario_override: Scenario | None = None,
                extra_localisers: Mapping[str, LocaliserNodeParams] | None = None,
                use_sim_time: bool | None = None) -> GraphPlan:
    """The node graph of a run (:func:`make_plan`'s ``graph``): every node's name, kind and
    parameters; the multi-process form (``use_sim_time``, the evaluation's output file) for a
    multi-process ``opts.transport``, which ``use_sim_time``, if given, must agree with."""
    if use_sim_time is not None and use_sim_time != (opts.transport != "inproc"):
        raise ValueError(f"use_sim_time={use_sim_time} on transport {opts.transport!r}: the multi-process "
                         "transports run on sim time, the in-process one on its own clock")
    return make_plan(opts, cfg, overrides=Overrides(terrain_override, scenario_override,
                                                    dict(extra_localisers or {}))).graph


def run(opts: RunOptions, cfg: StackConfig | None = None, progress: Callable[..., None] | None = None, *,
        terrain_override: TerrainParams | None = None, scenario_override: Scenario | None = None,
        extra_localisers: Mapping[str, LocaliserNodeParams] | None = None,
        record: str | Path | None = None, bus_hooks: Sequence[Callable[[Any], Any]] = (),
        extra_nodes: Mapping[str, Callable[[Any], Any]] | None = None,
        nodes_out: dict[str, Any] | None = None) -> RunResult:
    """``execute(make_plan(opts, cfg, ...))``: the whole stack once (experiments, tests)."""
    p = make_plan(opts, cfg, overrides=Overrides(terrain_override, scenario_override, dict(extra_localisers or {})),
                  record=record)
    return execute(p, progress, bus_hooks, extra_nodes, nodes_out)


def execute(plan: RunPlan, progress: Callable[..., None] | None = None,
            bus_hooks: Sequence[Callable[[Any], Any]] = (),
            extra_nodes: Mapping[str, Callable[[Any], Any]] | None = None,
            nodes_out: dict[str, Any] | None = None) -> RunResult:
    """Run the plan once; deterministic for a given seed on the in-process backend. On
    ``dds``/``rclpy`` every node runs in its own process (:mod:`fitorobot_nav.app.launcher`)
    and the same summary comes back; a failed multi-process run raises :class:`RunFailed`.
    ``bus_hooks`` are called with the transport once the nodes are built (test taps, the
    Foxglove view); in-process only: ``extra_nodes`` (name -> factory(node_handle), created
    last) and ``nodes_out`` (filled with the node objects by name)."""
    if plan.options.transport == "inproc":
        results, table, wall, recording = _run_inproc(plan, progress, extra_nodes, bus_hooks, nodes_out)
        result = _result(plan, results, table, wall)
        if recording is not None:
            result.summary["recording"] = recording
        return result
    if extra_nodes or nodes_out is not None:
        raise ConfigError("extra_nodes and nodes_out work on the in-process backend only")
    outcome, got = run_processes(plan, progress=progress, bus_hooks=bus_hooks)
    if got is None or outcome.status != "ok":
        raise RunFailed(plan.options, outcome, got)
    return got


class RunFailed(RuntimeError):
    """A multi-process run that failed or was interrupted: its outcome (status, reasons, the
    clock's last time) and whatever result the evaluation wrote (marked failed/interrupted)."""

    def __init__(self, opts: RunOptions, outcome: Any, result: RunResult | None) -> None:
        super().__init__(f"{opts.transport} run {outcome.status}: {outcome.message}")
        self.opts, self.outcome, self.result = opts, outcome, result

    def summary(self) -> dict[str, Any]:
        """The result's summary, or (no results) the run's identity, status and times alone."""
        if self.result is not None:
            return self.result.summary
        o = self.outcome
        return {"status": o.status, "status_reasons": list(o.reasons), "scenario": self.opts.scenario,
                "controller": self.opts.controller, "terrain": self.opts.terrain, "transport": self.opts.transport,
                "seed": self.opts.seed, "sim_time_s": o.sim_time_s, "wall_time_s": o.wall_time_s,
                **({"recording": o.recording} if o.recording is not None else {})}


def run_processes(plan: RunPlan, progress: Callable[..., None] | None = None,
                  echo: Callable[[str], None] | None = None,
                  bus_hooks: Sequence[Callable[[Any], Any]] = ()) -> tuple[Any, RunResult | None]:
    """Every node in its own process on the plan's transport (dds, rclpy), sim time from the
    launcher's /clock at the plan's rate; ``bus_hooks`` get the launcher's transport once
    the nodes are up (the Foxglove view). Returns the supervisor's outcome and, if the
    evaluation node wrote its results, the run result (same summary as in-process; a failed
    or interrupted run's status and reasons, and the clock's true last time)."""
    from fitorobot_nav.app.launcher import run_graph

    if plan.options.transport == "inproc":
        raise ConfigError("run_processes needs a multi-process transport (dds, rclpy)")
    outcome = run_graph(plan, progress=progress, echo=echo, bus_hooks=bus_hooks)
    if outcome.results is None or outcome.table is None:
        return outcome, None
    try:
        result = _result(plan, outcome.results, outcome.table, outcome.wall_time_s, outcome.sim_time_s)
    except ConfigError:
        if outcome.status == "ok":
            raise
        return outcome, None  # failed too early to evaluate: the outcome says why
    if outcome.status != "ok":
        s = result.summary
        s["status"], s["status_reasons"] = outcome.status, [*outcome.reasons, *s["status_reasons"]]
    if outcome.recording is not None:
        result.summary["recording"] = outcome.recording
    if outcome.hangs:  # --on-hang wait: the hangs the run went on through
        result.summary["hangs"] = outcome.hangs
    return outcome, result


def _run_inproc(plan: RunPlan, progress: Callable[..., None] | None,
                extra_nodes: Mapping[str, Callable[[Any], Any]] | None,
                bus_hooks: Sequence[Callable[[Any], Any]], nodes_out: dict[str, Any] | None = None,
                ) -> tuple[dict[str, Any], dict[str, np.ndarray], float, dict[str, Any] | None]:
    from fitorobot_nav.nodes.registry import node_factory

    graph = plan.graph
    bus = make_transport("inproc")
    # each node is handed its piece of the plan directly: the bus carries messages, not the configuration
    built = {spec.name: node_factory(spec.kind)(bus.create_node(spec.name), spec.parameters) for spec in graph.nodes}
    if nodes_out is not None:
        nodes_out.update(built)
    for name, factory in (extra_nodes or {}).items():
        factory(bus.create_node(name))
    for hook in bus_hooks:
        hook(bus)
    recorder = None
    if plan.record is not None:
        from fitorobot_nav.bags import start_recording

        recorder = start_recording(bus, plan.record, run_info=plan.run_info())
    ev = built["evaluation"]
    duration = graph.duration
    spin_progress = None
    if progress is not None:  # while recording, the bar also shows the bag's messages and size
        spin_progress = ((lambda t: progress(t, duration)) if recorder is None else
                         (lambda t: progress(t, duration, recorder.status())))  # type: ignore[call-arg]
    wall0 = time.perf_counter()
    try:
        bus.spin_until(duration, spin_progress)
    except BaseException as exc:
        if recorder is not None:
            recorder.abort(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
        raise
    wall = time.perf_counter() - wall0
    bus.shutdown()
    recording = None
    if recorder is not None:
        bag = recorder.close()
        recording = recorder.entry(bag)
    return ev.results(), ev.table(), wall, recording


def _outages(graph: GraphPlan) -> dict[str, Any]:
    """The ground camera's outages as the plant ran them (spans [s], kind, whether the
    cameras were rendered at all: without a vision localiser they are not)."""
    rig = graph.parameters["plant"]["cameras"]
    plant = next(n for n in graph.nodes if n.kind == "plant")
    return {"ground_camera_outages": [list(s) for s in rig["ground_outages"]],
            "ground_outage_kind": rig["ground_outage_kind"], "cameras_rendered": bool(plant.parameters["cameras_on"])}


def _path_block(graph: GraphPlan, table: Mapping[str, np.ndarray], res: Mapping[str, Any]) -> dict[str, Any]:
    """Cross-track and heading error to the geometric path, time to the goal, outcome and the
    track energy (core.metrics.path_following_stats; docs/nav2.md)."""
    from fitorobot_nav.core.control.path_follow import path_from_poses
    from fitorobot_nav.core.metrics import path_following_stats

    true_pose = np.column_stack([table["x_true"], table["y_true"], table["th_true"]])
    nav = res.get("navigation") or {}
    # the path followed (the planner's publications, re-plans included), else the plan's poses
    followed = np.asarray(nav.get("followed_path") or [], dtype=float).reshape(-1, 3)
    path = followed if len(followed) >= 2 else path_from_poses(graph.trajectory.pose)
    stats = path_following_stats(table["t"], true_pose, path)
    if nav.get("outcome"):
        # one outcome: Nav2's goal and progress checkers in the planner (docs/planning.md)
        stats.update(outcome=nav["outcome"], goal_reached=nav["outcome"] == "goal_reached",
                     time_to_goal_s=nav.get("time_to_goal_s"))
        for k in ("final_position_error_m", "final_heading_error_deg"):
            if nav.get(k) is not None:
                stats[k] = nav[k]  # to the goal the checkers used (a /goal_pose's, after a re-plan)
    return {**stats, "track_energy_j": res.get("track_energy_j")}


def _result(plan: RunPlan, res: Mapping[str, Any], table: dict[str, np.ndarray],
            wall: float, sim_time: float | None = None) -> RunResult:
    opts, graph = plan.options, plan.graph
    if len(table["t"]) < 2:
        dropped = res.get("faults", {}).get("evaluation_rejected_messages", 0)
        raise ConfigError(f"the evaluation received no usable /reference and /ground_truth/odom in {graph.duration:g} s "
                          f"({dropped} non-finite messages dropped): nothing to evaluate")
    inputs = res.get("inputs", {})
    status, reasons = run_status(inputs, res.get("certificate"))
    nav = dict(res.get("navigation") or {})
    nav.pop("followed_path", None)  # in the path block's figures, not in summary.json
    nav.update(graph.path_info)
    # a run whose duration ends before its plan does (--duration shorter than the plan) is
    # "cut short": its outcome is still timed_out, its status is not changed for it
    nav["cut_short"] = bool(graph.duration < graph.trajectory.duration)
    status, reasons = navigation_status(nav, status, reasons)
    summary: dict[str, Any] = {
        # "degraded": finished, but not a measurement of the stack (reasons in status_reasons)
        "status": status, "status_reasons": reasons,
        "scenario": graph.trajectory.name if opts.path else opts.scenario, "controller": opts.controller,
        "terrain": opts.terrain, "path_file": opts.path or None, "transport": opts.transport, "seed": opts.seed,
        # the clock's last time: the planned duration, or less when a multi-process run stopped early
        "sim_time_s": float(graph.duration if sim_time is None else sim_time), "wall_time_s": float(wall),
        "distance_m": res["distance_m"],
        "reference_length_m": graph.trajectory.length_m,
        "tracking": res["tracking"],
        # path following from the true pose (what Nav2's followers are judged on; every controller)
        "path": _path_block(graph, table, res),
        # the method name sits inside the block (and as localization_method): the
        # issue's schema names both the method and the metrics block "localization"
        "localization_method": opts.localization,
        "localization": {"method": opts.localization, **res["localization"]},
        "plant": {"model": graph.parameters["plant"]["model"], **res["plant"], **_outages(graph)},
        # "oracle" marks a run whose controller was given the true slip (plus noise)
        "slip": {"source": graph.parameters["localiser"]["slip_source"], **res["slip"]},
        "compute": res["compute"],
        "constraints": res["constraints"],
        "faults": res["faults"],
        # input ages as the controller saw them (stale: older than controller.input_timeout_s)
        "inputs": inputs,
        "vision": res["vision"],
        "controller_status": res["controller_status"],
        # the tube certificate (mismatch inside W) and steps outside the certified parameter ranges
        "certificate": res.get("certificate", {}),
        "controller_diagnostics_max": res["controller_diagnostics_max"],
        # the navigation outcome (Nav2's goal and progress checkers), the path metrics, the track
        # energy and, on a terrain map, the slip estimate per soil (docs/planning.md)
        "navigation": nav,
        "track_saturated_steps": res["track_saturated_steps"],
        "config_file": opts.config,
        "profile": graph.profile,  # config/profiles/<name>.yaml (--profile); None: the stack's defaults
        "versions": numerical_versions(),  # app/versions.py: the numerical packages (requirements.lock)
        # every validated parameter of the run (defaults included), for reproducing it
        "parameters": graph.parameters,
    }
    locs: dict[str, dict[str, int]] = {name: (counts if name in graph.vision_localisers else {})
                                       for name, counts in res["localisers"].items()}
    return RunResult(summary=summary, table=table, trajectory=graph.trajectory, localisers=locs)
