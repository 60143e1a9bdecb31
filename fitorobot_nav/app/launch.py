"""The launcher: loads and validates the configuration, turns a run into a node graph
(each node: name, kind, ROS 2 parameters; see :func:`build_graph`), runs it on a
transport (in this process, or one process per node through
:mod:`fitorobot_nav.app.launcher`), and turns what the evaluation node received
on topics into summary.json.

Node creation order (which fixes the in-process firing order at equal times):
plant, localiser, planner, controller, track loops, evaluation.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fitorobot_nav.app.config_checks import check_consistency, check_duration, check_layout
from fitorobot_nav.app.versions import numerical_versions
from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.base import Controller
from fitorobot_nav.core.control.registry import (
    ControllerConfig,
    ControllerSection,
    controller_names,
)
from fitorobot_nav.core.estimation.slip import SLIP_SOURCES
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.planning import Scenario, Trajectory, plan, scenario_from_mapping
from fitorobot_nav.core.sim.camera_rig import normalise_spans
from fitorobot_nav.core.sim.terrain import TerrainParams
from fitorobot_nav.nodes.controller_node import ControllerNodeParams
from fitorobot_nav.nodes.evaluation_node import EvaluationParams
from fitorobot_nav.nodes.localiser_node import (
    LOCALIZATION_METHODS,
    VISION_METHODS,
    LocaliserNodeParams,
    resolve_slip_source,
)
from fitorobot_nav.nodes.planner_node import PlannerNodeParams, scenario_parameters
from fitorobot_nav.nodes.plant_node import PlantNodeParams
from fitorobot_nav.nodes.track_loops_node import TrackLoopsNodeParams
from fitorobot_nav.params import ConfigError, from_mapping, load_yaml, to_mapping
from fitorobot_nav.reporting.health import run_status
from fitorobot_nav.runtime.api import make_transport, transport_names

SCENARIOS = ("circle", "u-shape", "square", "s-shape", "loc-circle", "calibration", "field", "bogged")
TERRAINS = ("sand", "gravel", "grass", "pavement")

# node section name in the YAML -> its parameter dataclass
NODE_PARAMS: Mapping[str, type] = {
    "robot": RobotParams,
    "plant": PlantNodeParams,
    "planner": PlannerNodeParams,
    "controller": ControllerNodeParams,
    "track_loops": TrackLoopsNodeParams,
    "localiser": LocaliserNodeParams,
    "evaluation": EvaluationParams,
}


def config_dir() -> Path:
    """The defaults: the package's config/ folder (in a source tree a symlink to the
    top-level config/; in a wheel, package data); override with FITOROBOT_NAV_CONFIG_DIR."""
    env = os.environ.get("FITOROBOT_NAV_CONFIG_DIR")
    d = Path(env) if env else Path(__file__).resolve().parents[1] / "config"
    if not (d / "default.yaml").is_file():
        raise FileNotFoundError(f"config directory {d} has no default.yaml; set FITOROBOT_NAV_CONFIG_DIR")
    return d


@dataclass(frozen=True)
class StackConfig:
    robot: RobotParams = field(default_factory=RobotParams)
    plant: PlantNodeParams = field(default_factory=PlantNodeParams)
    planner: PlannerNodeParams = field(default_factory=PlannerNodeParams)
    controller: ControllerNodeParams = field(default_factory=ControllerNodeParams)
    track_loops: TrackLoopsNodeParams = field(default_factory=TrackLoopsNodeParams)
    localiser: LocaliserNodeParams = field(default_factory=LocaliserNodeParams)
    evaluation: EvaluationParams = field(default_factory=EvaluationParams)
    # the controllers' own sections (registry: ControllerSpec.section), validated
    controllers: Mapping[str, ControllerSection] = field(default_factory=dict)
    raw: Mapping[str, object] = field(default_factory=dict)  # the merged YAML
    profile: str | None = None  # the config/profiles/<name>.yaml overlaid (--profile)

    def controller_config(self, name: str) -> ControllerConfig:
        """Controller ``name``'s validated configuration, its period field synchronised."""
        sec = registry.spec(name).section
        return registry.resolve_config(name, self.robot, self.controller.period_s,
                                       self.controllers.get(sec) if sec is not None else None,
                                       dataclasses.asdict(self.controller.gains))


def deep_merge(base: dict, over: Mapping) -> dict:
    """``base`` with ``over`` merged in, section by section (a copy; neither is changed)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _read_yaml(path: Path) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            data = load_yaml(f) or {}
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path} is a directory, not a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {path} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of node names")
    return data


def parameter_sections() -> dict[str, type]:
    """Every YAML section and its dataclass: the nodes' and the registered controllers'."""
    return {**NODE_PARAMS, **registry.section_classes()}


PROFILE_ENV = "FITOROBOT_NAV_PROFILE"


def profile_names() -> tuple[str, ...]:
    """The profiles in config/profiles/ (``--profile NAME``)."""
    d = config_dir() / "profiles"
    return tuple(sorted(f.stem for f in d.glob("*.yaml"))) if d.is_dir() else ()


def resolve_profile(profile: str | None) -> str | None:
    """``profile``, else the ``FITOROBOT_NAV_PROFILE`` environment variable (how
    ``experiment --profile`` reaches every run and worker process); checked against
    :func:`profile_names`."""
    name = profile if profile is not None else (os.environ.get(PROFILE_ENV) or None)
    if name is not None and name not in profile_names():
        raise ConfigError(f"--profile {name!r} is not one of: {', '.join(profile_names()) or '(none)'} "
                          f"(files in {config_dir() / 'profiles'})")
    return name


def load_config(path: Path | str | None = None, profile: str | None = None) -> StackConfig:
    """Defaults from config/default.yaml, overlaid with the profile (config/profiles/NAME.yaml,
    :func:`resolve_profile`), then with ``path``; every key validated."""
    merged = check_layout(_read_yaml(config_dir() / "default.yaml"), "config/default.yaml")
    profile = resolve_profile(profile)
    if profile is not None:
        merged = deep_merge(merged, check_layout(_read_yaml(config_dir() / "profiles" / f"{profile}.yaml"),
                                                  f"config/profiles/{profile}.yaml"))
    overlay = check_layout(_read_yaml(Path(path)), str(path)) if path is not None else {}
    merged = deep_merge(merged, overlay)
    sections = parameter_sections()
    ctrl_sections = registry.sections()
    kwargs: dict[str, Any] = {}
    controllers: dict[str, ControllerSection] = {}
    for node, section in merged.items():
        if node not in sections:
            raise ConfigError(f"unknown node section '{node}' (allowed: {', '.join(sorted(sections))})")
        if not isinstance(section, Mapping) or set(section) - {"ros__parameters"}:
            raise ConfigError(f"section '{node}' must be {{ros__parameters: {{...}}}}")
        values = section.get("ros__parameters")
        params: Any = from_mapping(sections[node], values, where=node)
        if node in ctrl_sections:
            controllers[node] = ControllerSection(params, frozenset(values or {}))
        else:
            kwargs[node] = params
    cfg = StackConfig(**kwargs, controllers=controllers, raw=merged, profile=profile)
    check_consistency(cfg)
    return cfg


def cache_dir() -> Path:
    """Where offline designs are cached (FITOROBOT_NAV_CACHE, else ~/.cache/fitorobot-nav)."""
    env = os.environ.get("FITOROBOT_NAV_CACHE")
    return Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "fitorobot-nav"


def build_controller(name: str, cfg: StackConfig, trajectory: Trajectory,
                     extras: Mapping[str, Any] | None = None) -> Controller:
    """Controller ``name`` for a run: its offline step cached under :func:`cache_dir`
    (the controller node builds its own the same way from its parameters)."""
    return registry.build_controller(name, cfg.controller_config(name), trajectory, cache_dir(), extras)


def _used_section(name: str, cfg: StackConfig) -> dict[str, Any]:
    """The section of the controller in use, as it ran (period field synchronised)."""
    sec = registry.spec(name).section
    return {} if sec is None else {sec: cfg.controller_config(name).params}


def load_terrain(name: str) -> TerrainParams:
    if name not in TERRAINS:
        raise ConfigError(f"unknown terrain {name!r} (allowed: {', '.join(TERRAINS)})")
    return from_mapping(TerrainParams, _read_yaml(config_dir() / "terrains" / f"{name}.yaml"), where=f"terrain {name}")


def load_trajectory(name: str, robot: RobotParams, grid_dt: float = 0.01) -> Trajectory:
    try:
        return plan(load_scenario(name), robot.b, grid_dt)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


@dataclass(frozen=True)
class RunOptions:
    scenario: str = "circle"
    controller: str = "mpc"  # the book's best (Chapter 5), the command line's default too
    terrain: str = "gravel"
    localization: str = ""  # "": the configuration's localiser.method (fused; vo-vc with --profile book)
    transport: str = "inproc"
    duration: float | None = None  # default: the plan's duration + 2 s
    seed: int = 0
    config: str | None = None
    initial_error: tuple[float, float, float] = (0.0, 0.0, 0.0)  # robot start offset in the reference frame
    slip_source: str = "auto"  # vision (vo/vo-vc), radar, oracle; auto: vision with vo/vo-vc, radar otherwise
    profile: str | None = None  # config/profiles/<name>.yaml under --config (None: FITOROBOT_NAV_PROFILE)
    # [start_s, end_s] spans blanking the ground camera (--ground-camera-outage): replace
    # plant.cameras.ground_outages; () keeps the configuration's
    ground_camera_outages: tuple[tuple[float, float], ...] = ()
    path: str = ""  # --path FILE: waypoints (YAML, CSV) or BAG.mcap:TOPIC instead of the scenario's segments

    def resolved(self, cfg: StackConfig) -> RunOptions:
        """These options with the localisation method filled in from the configuration."""
        if self.localization:
            return self
        opts = dataclasses.replace(self, localization=cfg.localiser.method)
        opts.validate()
        return opts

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
class RunResult:
    summary: dict[str, Any]
    table: dict[str, np.ndarray]
    trajectory: Trajectory
    # name -> {frames, lost_frames, outliers} of each vision localiser ({} otherwise), from its diagnostics topic
    localisers: dict[str, dict[str, int]] = field(default_factory=dict)


def _start_pose(trajectory: Trajectory, err: tuple[float, float, float]) -> tuple[float, float, float]:
    """Place the robot so that its tracking error (2.9) at t = 0 equals ``err``."""
    xr, yr, thr = trajectory.pose[0]
    th = thr - err[2]
    c, s = np.cos(th), np.sin(th)
    # e = R(th) (p_ref - p)  =>  p = p_ref - R(th)^T e
    x = xr - (c * err[0] - s * err[1])
    y = yr - (s * err[0] + c * err[1])
    return float(x), float(y), float(th)


def load_scenario(name: str, path: str | None = None) -> Scenario:
    """config/scenarios/NAME.yaml; ``path`` (``--path FILE``) instead: a path scenario of
    that file's waypoints (app.paths). A scenario file's ``path`` key is read relative to
    the config directory."""
    if path:
        from fitorobot_nav.app.paths import load_waypoints, split_bag_spec

        data: dict[str, Any] = {"waypoints": load_waypoints(path).tolist(), "path_source": path}
        name = split_bag_spec(path)[0].stem
    else:
        if name not in SCENARIOS:
            raise ConfigError(f"unknown scenario {name!r} (allowed: {', '.join(SCENARIOS)})")
        data = _read_yaml(config_dir() / "scenarios" / f"{name}.yaml")
        if isinstance(data, dict) and "path" in data:
            from fitorobot_nav.app.paths import load_waypoints

            data = dict(data)
            src = str(data.pop("path"))
            full = src if Path(src).is_absolute() else str(config_dir() / src)
            data["waypoints"], data["path_source"] = load_waypoints(full).tolist(), src
    try:
        return scenario_from_mapping(name, data)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def resolve_terrain_map(name: str) -> str:
    """A terrain map's file: config/terrain_maps/NAME.yaml, or NAME as a path ("" stays "")."""
    if not name:
        return ""
    p = config_dir() / "terrain_maps" / f"{name}.yaml"
    if p.is_file():
        return str(p)
    if Path(name).is_file():
        return str(Path(name).resolve())
    known = sorted(f.stem for f in (config_dir() / "terrain_maps").glob("*.yaml"))
    raise ConfigError(f"parameter 'plant.terrain_map' {name!r}: no such map (config/terrain_maps/: {', '.join(known)}) or file")


def _plant_spec(cfg: StackConfig, opts: RunOptions, plant_params: PlantNodeParams, terrain: TerrainParams,
                common: Mapping[str, Any], cameras_on: bool) -> NodeSpec:
    return NodeSpec("plant", "plant", {**common, **to_mapping(plant_params), "terrain": to_mapping(terrain),
                                       "terrains_dir": str(config_dir() / "terrains"),
                                       "seed": int(opts.seed), "cameras_on": bool(cameras_on),
                                       "texture_cache_dir": str(cache_dir() / "textures"),
                                       "effort_timeout_s": float(cfg.track_loops.timeout_s),
                                       "ground_camera": to_mapping(cfg.localiser.vo.ground_camera),
                                       "pan_camera": to_mapping(cfg.localiser.vo.pan_camera)})


def _run_parameters(opts: RunOptions, cfg: StackConfig, plant_params: PlantNodeParams,
                    loc_params: LocaliserNodeParams) -> dict[str, Any]:
    """Every validated parameter of the run, for summary.json and the bag's metadata."""
    return {name: to_mapping(p) for name, p in
            {**{n: getattr(cfg, n) for n in NODE_PARAMS},
             **{sec: s.params for sec, s in cfg.controllers.items()},
             **_used_section(opts.controller, cfg),
             "plant": plant_params, "localiser": loc_params}.items() if p is not None}


def build_graph(
    opts: RunOptions,
    cfg: StackConfig,
    terrain_override: TerrainParams | None = None,
    scenario_override: Scenario | None = None,
    extra_localisers: Mapping[str, LocaliserNodeParams] | None = None,
    use_sim_time: bool = False,
    output_path: str = "",
) -> GraphPlan:
    """The node graph of a run: every node's name, kind and parameters (nothing else).

    Node creation order (the in-process firing order at equal times): plant, localiser,
    extra localisers, planner, controller, track loops, evaluation.
    """
    terrain = terrain_override if terrain_override is not None else load_terrain(opts.terrain)
    scenario = scenario_override if scenario_override is not None else load_scenario(opts.scenario, opts.path or None)
    if scenario.waypoints or scenario.goal is not None:
        scenario = dataclasses.replace(scenario, limits=cfg.planner.path)
    try:
        trajectory = plan(scenario, cfg.robot.b, cfg.planner.grid_dt)
    except ValueError as exc:
        where = f"path {scenario.path_source}: " if scenario.path_source else f"scenario {scenario.name}: "
        raise ConfigError(f"{where}{exc}") from None
    # a path or goal gets the progress checker's allowance after the plan's end to reach its goal
    tail = 2.0 if not (scenario.waypoints or scenario.goal is not None) else cfg.planner.progress_checker.movement_time_allowance
    duration = opts.duration if opts.duration is not None else trajectory.duration + tail
    check_duration(duration, cfg)
    start = _start_pose(trajectory, opts.initial_error)
    slip_source = resolve_slip_source(opts.slip_source, opts.localization)
    rig = cfg.plant.cameras
    if opts.ground_camera_outages:
        rig = dataclasses.replace(rig, ground_outages=opts.outage_spans())
    plant_params = dataclasses.replace(cfg.plant, plant=dataclasses.replace(cfg.plant.plant, initial_pose=start),
                                       publish_oracle_slip=slip_source == "oracle", cameras=rig,
                                       terrain_map=resolve_terrain_map(cfg.plant.terrain_map or scenario.terrain_map))
    loc_params = dataclasses.replace(cfg.localiser, method=opts.localization, initial_pose=start, slip_source=slip_source)
    cameras_on = rig.enabled == "on" or (rig.enabled == "auto" and opts.localization in VISION_METHODS)
    robot = to_mapping(cfg.robot)
    scen = scenario_parameters(scenario)
    common = {"use_sim_time": use_sim_time, "robot": robot}
    extras = {name: dataclasses.replace(p, initial_pose=start) for name, p in (extra_localisers or {}).items()}
    nodes = [_plant_spec(cfg, opts, plant_params, terrain, common, cameras_on),
             NodeSpec("localiser", "localiser", {**common, **to_mapping(loc_params)})]
    # extra localisers (experiments): same sensors, remapped outputs, not used for control
    nodes += [NodeSpec(f"localiser_{name}", "localiser", {**common, **to_mapping(p)}) for name, p in extras.items()]
    cc = cfg.controller_config(opts.controller)  # validated, period field synchronised
    ctrl = {**common, **to_mapping(cfg.controller), "controller": opts.controller, "scenario": scen,
            "grid_dt": cfg.planner.grid_dt, "cache_dir": str(cache_dir()), "path_topic": cfg.planner.path_topic}
    if cc.params is not None:
        ctrl["controller_params"] = to_mapping(cc.params)
    nodes += [
        NodeSpec("planner", "planner", {**common, **to_mapping(cfg.planner), "scenario": scen}),
        NodeSpec("controller", "controller", ctrl),
        NodeSpec("track_loops", "track_loops", {**common, **to_mapping(cfg.track_loops)}),
        NodeSpec("evaluation", "evaluation", {
            **common, **to_mapping(cfg.evaluation), "plan_duration_s": float(trajectory.duration),
            "localiser_vision": opts.localization in VISION_METHODS, "diagnostics_topic": loc_params.diagnostics_topic,
            "extra_localisers": list(extras), "extra_odom_topics": [p.odom_topic for p in extras.values()],
            "extra_diagnostics_topics": [p.diagnostics_topic for p in extras.values()], "output_path": output_path,
            "terrain_map": plant_params.terrain_map, "terrains_dir": str(config_dir() / "terrains"),
            "contact_length_m": float(cfg.plant.vehicle.contact_length_m), "path_topic": cfg.planner.path_topic}),
    ]
    parameters = _run_parameters(opts, cfg, plant_params, loc_params)
    vision = frozenset({"main"} if opts.localization in VISION_METHODS else set()) | frozenset(
        name for name, p in extras.items() if p.method in VISION_METHODS)
    return GraphPlan(tuple(nodes), trajectory, float(duration), parameters, vision, cfg.profile,
                     _path_info(scenario, cfg))


def _path_info(scenario: Scenario, cfg: StackConfig) -> dict[str, Any]:
    """A path scenario's source, length and the corners the planner smoothed (where, how much)."""
    if not (scenario.waypoints or scenario.goal is not None):
        return {}
    from fitorobot_nav.core.path_planner import plan_scenario

    p = plan_scenario(scenario, cfg.robot.b, cfg.planner.grid_dt)
    return {"path_source": scenario.path_source or None, "path_length_m": p.length_m,
            "smoothed_corners": [{"point": c.index, "x": c.x, "y": c.y, "deviation_m": c.deviation_m,
                                  "problem": c.problem} for c in p.smoothed]}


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


def run(
    opts: RunOptions,
    cfg: StackConfig | None = None,
    progress: Callable[[float, float], None] | None = None,
    terrain_override: TerrainParams | None = None,
    scenario_override: Scenario | None = None,
    extra_localisers: Mapping[str, LocaliserNodeParams] | None = None,
    extra_nodes: Mapping[str, Callable[[Any], Any]] | None = None,
    out_dir: Path | str | None = None,
    record: str | Path | None = None,
    rate: float = 1.0,
    bus_hooks: Sequence[Callable[[Any], Any]] = (),
    nodes_out: dict[str, Any] | None = None,
) -> RunResult:
    """Run the whole stack once; deterministic for a given seed on the in-process backend.

    Overrides are parameters: ``terrain_override`` becomes the plant's ``terrain``,
    ``scenario_override`` the planner's and controller's ``scenario``, each extra localiser
    one more localiser node. On ``dds``/``rclpy`` every node runs in its own process
    (:mod:`fitorobot_nav.app.launcher`) and the same summary comes back.
    ``extra_nodes`` (in-process only, tests): name -> factory(node_handle), created last.
    ``record``: write every topic to this MCAP bag (``bags.start_recording``); the bag gets
    its final name only if the run completes. ``bus_hooks`` (in-process only) are called
    with the transport after the nodes are built and before it spins (test taps).
    ``nodes_out`` (in-process only): filled with the node objects by name (e.g. the
    localiser's learnt slip model, for ``experiment calibrate``).
    """
    opts.validate()
    cfg = cfg if cfg is not None else load_config(opts.config, opts.profile)
    opts = opts.resolved(cfg)
    if opts.transport == "inproc":
        graph = build_graph(opts, cfg, terrain_override, scenario_override, extra_localisers)
        results, table, wall, recording = _run_inproc(opts, graph, progress, extra_nodes, record, bus_hooks,
                                                      nodes_out)
        result = _result(opts, graph, results, table, wall)
        if recording is not None:
            result.summary["recording"] = recording
        return result
    else:
        if extra_nodes or nodes_out is not None:
            raise ConfigError("extra_nodes and nodes_out work on the in-process backend only")
        outcome, got = run_processes(opts, cfg, out_dir, record=record, rate=rate, progress=progress,
                                     terrain_override=terrain_override, scenario_override=scenario_override,
                                     extra_localisers=extra_localisers, bus_hooks=bus_hooks)
        if got is None or outcome.status != "ok":
            raise RunFailed(opts, outcome, got)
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


def run_processes(opts: RunOptions, cfg: StackConfig, out_dir: Path | str | None = None,
                  record: str | Path | None = None,
                  rate: float = 1.0, progress: Callable[[float, float], None] | None = None,
                  echo: Callable[[str], None] | None = None, lease_s: float | None = None,
                  on_hang: str = "fail", bus_hooks: Sequence[Callable[[Any], Any]] = (),
                  **overrides: Any) -> tuple[Any, RunResult | None]:
    """Every node in its own process on opts.transport (dds, rclpy), sim time from the
    launcher's /clock at ``rate`` x real time; ``bus_hooks`` get the launcher's transport once
    the nodes are up (the Foxglove view). Returns the supervisor's outcome and, if the
    evaluation node wrote its results, the run result (same summary as in-process; a failed
    or interrupted run's status and reasons, and the clock's true last time)."""
    from fitorobot_nav.app.launcher import run_graph
    from fitorobot_nav.runtime.supervision import DEFAULT_LEASE_S

    if opts.transport == "inproc":
        raise ConfigError("run_processes needs a multi-process transport (dds, rclpy)")
    opts = opts.resolved(cfg)
    out = Path(out_dir) if out_dir is not None else Path("out") / "run"
    work = (out / "nodes").resolve()
    graph = build_graph(opts, cfg, use_sim_time=True, output_path=str(work / "evaluation.json"), **overrides)
    run_info = _run_info(opts, graph)
    outcome = run_graph(graph, opts.transport, work, record=record, progress=progress, rate=rate, echo=echo,
                        run_info=run_info, lease_s=DEFAULT_LEASE_S if lease_s is None else lease_s, on_hang=on_hang,
                        bus_hooks=bus_hooks)
    if outcome.results is None or outcome.table is None:
        return outcome, None
    try:
        result = _result(opts, graph, outcome.results, outcome.table, outcome.wall_time_s, outcome.sim_time_s)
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


def _run_info(opts: RunOptions, graph: GraphPlan) -> dict[str, Any]:
    """What replay needs from a bag's metadata (the run's options and parameters)."""
    return {"options": dataclasses.asdict(opts), "duration_s": float(graph.duration), "parameters": graph.parameters}


def _run_inproc(opts: RunOptions, graph: GraphPlan, progress: Callable[[float, float], None] | None,
                extra_nodes: Mapping[str, Callable[[Any], Any]] | None, record: str | Path | None,
                bus_hooks: Sequence[Callable[[Any], Any]], nodes_out: dict[str, Any] | None = None,
                ) -> tuple[dict[str, Any], dict[str, np.ndarray], float, dict[str, Any] | None]:
    from fitorobot_nav.nodes.registry import node_factory

    bus = make_transport("inproc")
    built = {spec.name: node_factory(spec.kind)(bus.create_node(spec.name, spec.parameters)) for spec in graph.nodes}
    if nodes_out is not None:
        nodes_out.update(built)
    for name, factory in (extra_nodes or {}).items():
        factory(bus.create_node(name))
    for hook in bus_hooks:
        hook(bus)
    recorder = None
    if record is not None:
        from fitorobot_nav.bags import start_recording

        recorder = start_recording(bus, record, run_info=_run_info(opts, graph))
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


def _result(opts: RunOptions, graph: GraphPlan, res: Mapping[str, Any], table: dict[str, np.ndarray],
            wall: float, sim_time: float | None = None) -> RunResult:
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
    locs = {name: (counts if name in graph.vision_localisers else {}) for name, counts in res["localisers"].items()}
    return RunResult(summary=summary, table=table, trajectory=graph.trajectory, localisers=locs)
