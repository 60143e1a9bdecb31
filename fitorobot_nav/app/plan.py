"""The run plan: one typed, frozen description of a run, resolved and validated once.

:func:`make_plan` takes the run's options (:class:`RunOptions`), what travels beside them
(the recording, the launch settings, the output folder; the profile sits in the options and
the configuration) and the experiments' overrides, and resolves everything exactly once:
the configuration (profile and overlay), the trajectory (planned once), the controller's
configuration (its period field synchronised once) and every node's parameters (its own
section and its typed ``Inputs``, the same dataclass the node reads back). What runs the
plan (:mod:`fitorobot_nav.app.launch` in this process, :mod:`fitorobot_nav.app.launcher`
one process per node) only reads it. As in Nav2's Regulated Pure Pursuit, where one
parameter struct is shared by pointer with every part of the controller, each part here
is handed the plan (or its own piece of it) instead of rebuilding its configuration.

Node creation order (which fixes the in-process firing order at equal times): plant,
localiser, extra localisers, planner, controller, track loops, evaluation.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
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
    load_config,
    load_scenario,
    load_terrain,
    resolve_terrain_map,
)
from fitorobot_nav.app.config_checks import check_duration
from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.registry import DEFAULT_CONTROLLER, ControllerConfig, controller_names
from fitorobot_nav.core.estimation.slip import SLIP_SOURCES
from fitorobot_nav.core.path_planner import PathPlan, plan_scenario
from fitorobot_nav.core.planning import Scenario, Trajectory, plan
from fitorobot_nav.core.sim.camera_rig import normalise_spans
from fitorobot_nav.core.sim.terrain import TerrainParams
from fitorobot_nav.nodes.common import parameter_file
from fitorobot_nav.nodes.controller_node import ControllerInputs
from fitorobot_nav.nodes.evaluation_node import EvaluationInputs
from fitorobot_nav.nodes.localiser_node import (
    LOCALIZATION_METHODS,
    VISION_METHODS,
    LocaliserInputs,
    LocaliserNodeParams,
    resolve_slip_source,
)
from fitorobot_nav.nodes.planner_node import PathInputs, PlannerInputs, TrajectoryInputs
from fitorobot_nav.nodes.plant_node import PlantInputs, PlantNodeParams
from fitorobot_nav.nodes.track_loops_node import TrackLoopsInputs
from fitorobot_nav.params import ConfigError, to_mapping
from fitorobot_nav.runtime.api import transport_names
from fitorobot_nav.runtime.supervision import DEFAULT_LEASE_S


@dataclass(frozen=True)
class RunOptions:
    scenario: str = "circle"
    controller: str = DEFAULT_CONTROLLER  # the book's best (Chapter 5): the command line's and the node's default too
    terrain: str = "gravel"
    localization: str = ""  # "": the configuration's localiser.method (fused; vo-vc with --profile book)
    transport: str = "inproc"
    duration: float | None = None  # default: the plan's duration + 2 s
    seed: int = 0
    config: str | None = None
    initial_error: tuple[float, float, float] = (0.0, 0.0, 0.0)  # robot start offset in the reference frame
    slip_source: str = "auto"  # vision (vo/vo-vc), radar, oracle; auto: vision with vo/vo-vc, radar otherwise
    profile: str | None = None  # config/profiles/<name>.yaml under --config (None: the stack's defaults)
    # [start_s, end_s] spans blanking the ground camera (--ground-camera-outage): replace
    # plant.cameras.ground_outages; () keeps the configuration's
    ground_camera_outages: tuple[tuple[float, float], ...] = ()
    path: str = ""  # --path FILE: waypoints (YAML, CSV) or BAG.mcap:TOPIC instead of the scenario's segments

    def resolved(self, cfg: StackConfig) -> RunOptions:
        """These options with the localisation method filled in from the configuration."""
        return self if self.localization else dataclasses.replace(self, localization=cfg.localiser.method)

    def validate(self) -> None:
        checks = [
            ("scenario", self.scenario, SCENARIOS),
            ("controller", self.controller, controller_names()),
            ("terrain", self.terrain, TERRAINS),
            ("localization", self.localization, ("", *LOCALIZATION_METHODS)),
            ("transport", self.transport, transport_names()),
            ("slip-source", self.slip_source, ("auto", *SLIP_SOURCES)),
        ]
        for key, value, allowed in checks:
            if value not in allowed:
                raise ConfigError(f"--{key} {value!r} is not one of: {', '.join(allowed)}")
        if self.duration is not None and not (0 < self.duration <= 36000):
            raise ConfigError(f"--duration {self.duration} out of range (0, 36000] s")
        try:
            if self.localization:
                resolve_slip_source(self.slip_source, self.localization)
        except ValueError as exc:
            raise ConfigError(f"--slip-source {self.slip_source}: {exc}") from None
        if not (0 <= self.seed < 2**32):
            raise ConfigError(f"--seed {self.seed} out of range [0, 2^32)")
        lim = (1.0, 1.0, math.pi / 2)
        if any(not (abs(e) <= m) for e, m in zip(self.initial_error, lim)):
            ex, ey, eth = self.initial_error
            raise ConfigError(f"--initial-error {ex:g} {ey:g} {math.degrees(eth):g} out of range: "
                              "|e_x|, |e_y| <= 1 m, |e_th| <= 90 deg")
        self.outage_spans()

    def outage_spans(self) -> tuple[tuple[float, float], ...]:
        """``ground_camera_outages`` checked, sorted and merged (:func:`normalise_spans`)."""
        try:
            return normalise_spans(self.ground_camera_outages, key="--ground-camera-outage")
        except (TypeError, ValueError) as exc:
            raise ConfigError(str(exc)) from None


@dataclass(frozen=True)
class LaunchSettings:
    """How a multi-process launch runs and what it tolerates. ``rate``: sim time per wall
    second; ``lease_s``: a node silent this long (sim s) is hung; ``on_hang``: "fail" (stop
    the run) or "wait" (report it, keep going)."""

    rate: float = 1.0
    lease_s: float = DEFAULT_LEASE_S
    on_hang: str = "fail"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and 1e-3 <= self.rate <= 1000.0):
            raise ConfigError(f"--rate {self.rate} out of range [0.001, 1000]")
        if not (math.isfinite(self.lease_s) and 0.1 <= self.lease_s <= 60.0):
            raise ConfigError(f"--lease {self.lease_s} out of range [0.1, 60] s")
        if self.on_hang not in ("fail", "wait"):
            raise ConfigError(f"--on-hang {self.on_hang!r} is not one of: fail, wait")


@dataclass(frozen=True)
class Overrides:
    """Objects in place of the options' names (experiments, tests): ``terrain`` becomes the
    plant's terrain, ``scenario`` the planned reference, each extra localiser one more
    localiser node (same sensors, remapped outputs, not used for control)."""

    terrain: TerrainParams | None = None
    scenario: Scenario | None = None
    extra_localisers: Mapping[str, LocaliserNodeParams] = field(default_factory=dict)


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: its name, its kind (factory / executable) and its
    ros__parameters; everything a process needs to start it."""

    name: str
    kind: str
    parameters: dict[str, Any]

    def parameter_file(self) -> dict[str, Any]:
        """The ROS 2 parameter-file form: {name: {ros__parameters: {...}}}."""
        return {self.name: {"ros__parameters": self.parameters}}


@dataclass(frozen=True)
class GraphPlan:
    nodes: tuple[NodeSpec, ...]
    trajectory: Trajectory
    duration: float
    parameters: dict[str, Any]  # every validated parameter of the run, for summary.json
    vision_localisers: frozenset[str]
    profile: str | None = None  # config/profiles/<name>.yaml of the run's configuration (--profile)
    path_info: dict[str, Any] = field(default_factory=dict)  # a path scenario's source and smoothed corners


@dataclass(frozen=True)
class RunPlan:
    """A run, resolved: read by the runners, never rebuilt. ``options`` are resolved (the
    localisation method filled in); ``graph`` holds every node's parameters."""

    options: RunOptions
    config: StackConfig
    trajectory: Trajectory  # planned once: the duration, the start pose and every node's reference
    path: PathPlan | None  # a path or goal scenario's geometric path (None: a scripted scenario)
    controller: ControllerConfig  # resolved once: its period field synchronised
    graph: GraphPlan
    launch: LaunchSettings = field(default_factory=LaunchSettings)
    record: Path | None = None  # the MCAP bag to write (checked by the caller: bags.paths)
    out_dir: Path = Path("out") / "run"  # the run's output folder (multi-process runs keep nodes/ there)

    @property
    def profile(self) -> str | None:
        return self.config.profile

    @property
    def duration(self) -> float:
        return self.graph.duration

    @property
    def work_dir(self) -> Path:
        """Where a multi-process run's node logs, parameter files and results go."""
        return (self.out_dir / "nodes").resolve()

    def run_info(self) -> dict[str, Any]:
        """What replay needs from a bag's metadata (the run's options and parameters)."""
        return {"options": dataclasses.asdict(self.options), "duration_s": float(self.duration),
                "parameters": self.graph.parameters}


def make_plan(opts: RunOptions, cfg: StackConfig | None = None, *, overrides: Overrides = Overrides(),
              record: str | Path | None = None, launch: LaunchSettings = LaunchSettings(),
              out_dir: str | Path | None = None) -> RunPlan:
    """The run plan: the options validated, the configuration loaded (``cfg``, else from the
    options' ``config`` and ``profile``), the trajectory planned, the controller resolved and
    the node graph written; multi-process transports get ``use_sim_time`` and the
    evaluation's output file under ``out_dir``/nodes."""
    cfg = cfg if cfg is not None else load_config(opts.config, opts.profile)
    opts = opts.resolved(cfg)
    opts.validate()  # once, with the localisation method filled in
    _check_applicable(opts, launch)
    scenario = overrides.scenario if overrides.scenario is not None else load_scenario(opts.scenario, opts.path or None)
    path_plan = None
    try:
        if scenario.waypoints or scenario.goal is not None:  # a path or a goal: the path planner, once
            scenario = dataclasses.replace(scenario, limits=cfg.planner.path)
            path_plan = plan_scenario(scenario, cfg.robot.b, cfg.planner.grid_dt)
            trajectory = path_plan.trajectory
        else:
            trajectory = plan(scenario, cfg.robot.b, cfg.planner.grid_dt)
    except ValueError as exc:
        where = f"path {scenario.path_source}: " if scenario.path_source else f"scenario {scenario.name}: "
        raise ConfigError(f"{where}{exc}") from None
    # a path or goal gets the progress checker's allowance after the plan's end to reach its goal
    tail = 2.0 if path_plan is None else cfg.planner.progress_checker.movement_time_allowance
    duration = opts.duration if opts.duration is not None else trajectory.duration + tail
    check_duration(duration, cfg)
    out = Path(out_dir) if out_dir is not None else Path("out") / "run"
    partial = RunPlan(opts, cfg, trajectory, path_plan, cfg.controller_config(opts.controller),
                      GraphPlan((), trajectory, float(duration), {}, frozenset(), cfg.profile, _path_info(scenario, path_plan)),
                      launch, None if record is None else Path(record), out)
    return dataclasses.replace(partial, graph=_graph(partial, overrides, scenario))


def _check_applicable(opts: RunOptions, launch: LaunchSettings) -> None:
    """Options that cannot apply are refused (exit 2) rather than silently ignored: --rate
    paces the multi-process transports only; an outage that starts after the run ends."""
    if opts.transport == "inproc" and launch.rate != 1.0:
        raise ConfigError(f"--rate {launch.rate:g}: applies to --transport dds|rclpy only (an in-process run "
                          "is not paced: it runs as fast as it can)")
    if opts.duration is not None:
        for a, b in opts.ground_camera_outages:
            if a >= opts.duration:
                raise ConfigError(f"--ground-camera-outage {a:g}:{b:g}: starts after the run ends "
                                  f"(--duration {opts.duration:g} s): it would have no effect")
            if b > opts.duration:
                print(f"fitorobot-nav: warning: --ground-camera-outage {a:g}:{b:g}: the run ends at "
                      f"{opts.duration:g} s, before the outage does", file=sys.stderr)


def _path_info(scenario: Scenario, p: PathPlan | None) -> dict[str, Any]:
    """A path scenario's source, length and the corners the planner smoothed (where, how much)."""
    if p is None:
        return {}
    return {"path_source": scenario.path_source or None, "path_length_m": p.length_m,
            "smoothed_corners": [{"point": c.index, "x": c.x, "y": c.y, "deviation_m": c.deviation_m,
                                  "problem": c.problem} for c in p.smoothed]}


def _start_pose(trajectory: Trajectory, err: tuple[float, float, float]) -> tuple[float, float, float]:
    """Place the robot so that its tracking error (2.9) at t = 0 equals ``err``."""
    xr, yr, thr = trajectory.pose[0]
    th = thr - err[2]
    c, s = np.cos(th), np.sin(th)
    # e = R(th) (p_ref - p)  =>  p = p_ref - R(th)^T e
    x = xr - (c * err[0] - s * err[1])
    y = yr - (s * err[0] + c * err[1])
    return float(x), float(y), float(th)


def _graph(p: RunPlan, overrides: Overrides, scenario: Scenario) -> GraphPlan:
    """Every node's name, kind and parameters (its own section and its ``Inputs``)."""
    opts, cfg = p.options, p.config
    multi = opts.transport != "inproc"
    start = _start_pose(p.trajectory, opts.initial_error)
    slip_source = resolve_slip_source(opts.slip_source, opts.localization)
    rig = cfg.plant.cameras
    if opts.ground_camera_outages:
        rig = dataclasses.replace(rig, ground_outages=opts.outage_spans())
    plant = dataclasses.replace(cfg.plant, plant=dataclasses.replace(cfg.plant.plant, initial_pose=start),
                                publish_oracle_slip=slip_source == "oracle", cameras=rig,
                                terrain_map=resolve_terrain_map(cfg.plant.terrain_map or scenario.terrain_map))
    loc = dataclasses.replace(cfg.localiser, method=opts.localization, initial_pose=start, slip_source=slip_source)
    extras = {name: dataclasses.replace(q, initial_pose=start) for name, q in overrides.extra_localisers.items()}
    reference = TrajectoryInputs.of(p.trajectory)
    output = str(p.work_dir / "evaluation.json") if multi else ""

    def spec(name: str, kind: str, params: Any, inputs: Any) -> NodeSpec:
        return NodeSpec(name, kind, parameter_file(params, inputs, use_sim_time=multi))

    nodes = [spec("plant", "plant", plant, _plant_inputs(p, overrides, plant)),
             spec("localiser", "localiser", loc, LocaliserInputs(cfg.robot))]
    nodes += [spec(f"localiser_{name}", "localiser", q, LocaliserInputs(cfg.robot)) for name, q in extras.items()]
    nodes += [
        spec("planner", "planner", cfg.planner, PlannerInputs(cfg.robot, reference, PathInputs.of(p.path))),
        spec("controller", "controller", cfg.controller, ControllerInputs(
            cfg.robot, opts.controller, {} if p.controller.params is None else to_mapping(p.controller.params),
            reference, str(cache_dir()))),
        spec("track_loops", "track_loops", cfg.track_loops, TrackLoopsInputs(cfg.robot)),
        spec("evaluation", "evaluation", cfg.evaluation, EvaluationInputs(
            cfg.robot, float(p.trajectory.duration), opts.localization in VISION_METHODS, loc.diagnostics_topic,
            tuple(extras), tuple(q.odom_topic for q in extras.values()),
            tuple(q.diagnostics_topic for q in extras.values()), output, plant.terrain_map,
            str(config_dir() / "terrains"), float(cfg.plant.vehicle.contact_length_m), cfg.planner.path_topic)),
    ]
    vision = frozenset({"main"} if opts.localization in VISION_METHODS else set()) | frozenset(
        name for name, q in extras.items() if q.method in VISION_METHODS)
    return dataclasses.replace(p.graph, nodes=tuple(nodes), parameters=_run_parameters(p, plant, loc),
                               vision_localisers=vision)


def _plant_inputs(p: RunPlan, overrides: Overrides, plant: PlantNodeParams) -> PlantInputs:
    rig = plant.cameras
    cameras_on = rig.enabled == "on" or (rig.enabled == "auto" and p.options.localization in VISION_METHODS)
    terrain = overrides.terrain if overrides.terrain is not None else load_terrain(p.options.terrain)
    vo = p.config.localiser.vo
    return PlantInputs(robot=p.config.robot, terrain=terrain, seed=int(p.options.seed), cameras_on=bool(cameras_on),
                       ground_camera=vo.ground_camera, pan_camera=vo.pan_camera,
                       texture_cache_dir=str(cache_dir() / "textures"),
                       effort_timeout_s=float(p.config.track_loops.timeout_s),
                       terrains_dir=str(config_dir() / "terrains"))


def _run_parameters(p: RunPlan, plant: PlantNodeParams, loc: LocaliserNodeParams) -> dict[str, Any]:
    """Every validated parameter of the run, for summary.json and the bag's metadata."""
    cfg = p.config
    sections: dict[str, Any] = {**{n: getattr(cfg, n) for n in NODE_PARAMS},
                                **{sec: s.params for sec, s in cfg.controllers.items()}}
    used = registry.spec(p.options.controller).section
    if used is not None:
        sections[used] = p.controller.params  # the section in use, as it ran (period field synchronised)
    sections.update(plant=plant, localiser=loc)
    return {name: to_mapping(v) for name, v in sections.items() if v is not None}
