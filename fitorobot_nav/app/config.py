"""The stack's configuration: config/default.yaml, a profile (config/profiles/NAME.yaml)
and the user's overlay merged, every key validated (:func:`load_config`), and the named
terrains and scenarios. The profile is an argument (``--profile``), carried by the run
plan (:mod:`fitorobot_nav.app.plan`), an experiment's tasks and a sweep's jobs: never
through the environment.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fitorobot_nav.app.config_checks import check_consistency, check_layout
from fitorobot_nav.core.control import registry
from fitorobot_nav.core.control.registry import ControllerConfig, ControllerSection
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.planning import Scenario, scenario_from_mapping
from fitorobot_nav.core.sim.terrain import TerrainParams
from fitorobot_nav.nodes.controller_node import ControllerNodeParams
from fitorobot_nav.nodes.evaluation_node import EvaluationParams
from fitorobot_nav.nodes.localiser_node import LocaliserNodeParams
from fitorobot_nav.nodes.planner_node import PlannerNodeParams
from fitorobot_nav.nodes.plant_node import PlantNodeParams
from fitorobot_nav.nodes.track_loops_node import TrackLoopsNodeParams
from fitorobot_nav.params import ConfigError, from_mapping, load_yaml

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


def profile_names() -> tuple[str, ...]:
    """The profiles in config/profiles/ (``--profile NAME``)."""
    d = config_dir() / "profiles"
    return tuple(sorted(f.stem for f in d.glob("*.yaml"))) if d.is_dir() else ()


def resolve_profile(profile: str | None) -> str | None:
    """``profile`` checked against :func:`profile_names` (None: the stack's defaults). The
    profile travels as a value (the run options, the run plan, an experiment's and a sweep's
    tasks, into worker processes), never through the environment."""
    if profile is not None and profile not in profile_names():
        raise ConfigError(f"--profile {profile!r} is not one of: {', '.join(profile_names()) or '(none)'} "
                          f"(files in {config_dir() / 'profiles'})")
    return profile


def load_config(path: Path | str | None = None, profile: str | None = None) -> StackConfig:
    """Defaults from config/default.yaml, overlaid with the profile (config/profiles/NAME.yaml,
    checked by :func:`resolve_profile`), then with ``path``; every key validated."""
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


def load_terrain(name: str) -> TerrainParams:
    if name not in TERRAINS:
        raise ConfigError(f"unknown terrain {name!r} (allowed: {', '.join(TERRAINS)})")
    return from_mapping(TerrainParams, _read_yaml(config_dir() / "terrains" / f"{name}.yaml"), where=f"terrain {name}")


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
