"""The sweep spec: a YAML file naming the factors, the listed cells and the seeds.

    name: controllers                    # optional (default: the file's name)
    run: {scenario: circle, duration: 20} # shared by every run: `run`'s options, and dotted keys
    factors:                              # the cross product of these lists
      controller: [mpc, fl]
      terrain: [gravel, sand]
      plant.vehicle.contact_length_m: [0.8, 1.0]   # any configuration key, dotted
    cells:                                # optional: listed cells, each crossed with `factors`
      - {initial_error: [0.2, 0.2, 8.0]}
    seeds: {first: 0, count: 20}          # or a list of seeds; every cell runs every seed
    figures: [tracking.mean_abs_ey_m]     # optional: the figures of the tables and plots
    compare: {factor: controller}         # optional: paired comparisons (default: controller)

Keys of ``run``, ``factors`` and ``cells``: the options of ``fitorobot-nav run``
(:data:`OPTION_KEYS`; ``initial_error`` in m, m, deg as on the command line; ``config`` a
YAML overlay, relative to the spec's folder), a dotted configuration key
``SECTION.KEY[.SUBKEY...]`` (``SECTION`` a node or controller section of
config/default.yaml, docs/parameters.md), or ``terrain.KEY`` (a key of the terrain file).
Everything is checked before anything runs: a bad key or value exits with status 2 and one
line naming the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fitorobot_nav.app.sweep.task import RunTask
from fitorobot_nav.params import ConfigError

if TYPE_CHECKING:
    from fitorobot_nav.app.launch import RunOptions, StackConfig
    from fitorobot_nav.core.planning import Scenario
    from fitorobot_nav.core.sim.terrain import TerrainParams

TOP_KEYS = ("name", "description", "run", "factors", "cells", "seeds", "figures", "compare")
OPTION_KEYS = ("scenario", "controller", "terrain", "localization", "slip_source", "duration", "initial_error",
               "profile", "config", "path")
# the summary's blocks of figures (task.flatten), for checking `figures` before running
FIGURE_BLOCKS = ("tracking", "path", "localization", "plant", "slip", "compute", "constraints", "faults", "inputs", "vision",
                 "controller_status", "controller_diagnostics_max", "certificate", "navigation")
#: the keys of the blocks whose keys do not depend on the run (a test checks them against the
#: summaries of fused, vo-vc and ground-truth runs); ``PREFIX.*``: any key under PREFIX
FIGURE_KEYS: dict[str, tuple[str, ...]] = {
    "tracking": ("max_abs_ey_m", "mean_abs_eth_deg", "mean_abs_ex_m", "mean_abs_ey_m", "mean_eth_deg", "mean_ex_m",
                 "mean_ey_m", "std_eth_deg", "std_ex_m", "std_ey_m"),
    "localization": ("final_position_error_m", "mean_abs_heading_error_deg", "mean_position_error_m",
                     "nees_heading_inside_95_pct", "nees_heading_mean", "nees_position_inside_95_pct",
                     "nees_position_mean", "nees_samples", "nees_skipped", "position_error_within_2sigma_pct",
                     "relative_error_pct", "nees_heading_anees_inside", "nees_heading_median",
                     "nees_heading_one_sided_95_pct", "nees_position_anees_inside", "nees_position_median",
                     "nees_position_one_sided_95_pct"),
    "plant": ("cameras_rendered", "max_abs_sideslip_deg", "mean_abs_lateral_velocity_mps"),
    "slip": ("estimated_mean_pct", "held_messages", "invalid_messages", "mae_left_pp", "mae_right_pp", "messages",
             "sign_ok_left", "sign_ok_right", "true_mean_left_pct", "true_mean_right_pct"),
    "compute": ("controller_ms_median", "controller_ms_p99", "localiser_frame_ms_median", "localiser_frame_ms_p99"),
    "constraints": ("input_violations", "state_violations"),
    "faults": ("command_timeouts", "evaluation_rejected_messages", "frozen_truth_samples", "rejected_messages"),
    "inputs": ("controller_ticks", "idle_fraction", "idle_ticks", "max_age_s.*", "stale_fraction.*", "stale_ticks.*"),
    "vision": ("flagged_frames", "frames", "lost_frames", "outliers", "rejected_by_reason.*"),
    "certificate": ("controller_steps", "mismatch_checked_steps", "mismatch_inside_W_fraction",
                    "mismatch_inside_W_steps", "mismatch_outside_W_steps", "params_clipped_steps",
                    "range_checked_steps", "slip_clipped_steps", "speed_clipped_steps", "W_coverage_level",
                    "localisation_part", "worst_exceedance"),
}
FIGURE_SCALARS = ("distance_m", "reference_length_m", "sim_time_s", "wall_time_s", "track_saturated_steps")
DEFAULT_FIGURES = ("tracking.mean_abs_ex_m", "tracking.mean_abs_ey_m", "tracking.mean_abs_eth_deg",
                   "tracking.max_abs_ey_m")
MAX_SEEDS = 100_000
MAX_RUNS = 1_000_000
HASH_FORMAT = 2  # bump when what a stored run holds changes: every key changes with it


@dataclass(frozen=True)
class Cell:
    index: int
    values: tuple[tuple[str, Any], ...]  # the factor values of the cell (spec order)
    options: Mapping[str, Any]           # RunOptions fields (config and profile aside)
    profile: str | None
    overlay: Mapping[str, Any]
    terrain: Mapping[str, Any]
    digest: str                          # hash of the cell's full configuration (seed aside)

    def label(self) -> str:
        return ", ".join(f"{k}={fmt_value(v)}" for k, v in self.values) or "(all runs)"


@dataclass(frozen=True)
class Compare:
    factor: str
    pairs: tuple[tuple[Any, Any], ...]
    figures: tuple[str, ...]


@dataclass(frozen=True)
class SweepSpec:
    name: str
    path: str
    description: str
    factor_keys: tuple[str, ...]
    cells: tuple[Cell, ...]
    seeds: tuple[int, ...]
    figures: tuple[str, ...]
    compare: Compare | None
    source: Mapping[str, Any]  # the spec as read

    def tasks(self) -> list[RunTask]:
        """One task per (cell, seed), cell-major; each keyed by its cell's hash and its seed."""
        out: list[RunTask] = []
        for c in self.cells:
            for s in self.seeds:
                out.append(RunTask(index=len(out), key=run_key(c.digest, s), cell=c.index, factors=c.values, seed=s,
                                   options=c.options, profile=c.profile, overlay=c.overlay, terrain=c.terrain))
        return out


def fmt_value(v: Any) -> str:
    if v is None:
        return "default"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(fmt_value(x) for x in v) + "]"
    return str(v)


def run_key(digest: str, seed: int) -> str:
    return hashlib.sha256(f"{digest}:{seed}".encode()).hexdigest()[:32]


class _Err:
    def __init__(self, where: str) -> None:
        self.where = where

    def __call__(self, path: str, value: Any, msg: str) -> ConfigError:
        return ConfigError(f"{self.where}: {path} = {value!r}: {msg}")


def _choices(key: str) -> tuple[str, ...]:
    from fitorobot_nav.app.launch import SCENARIOS, TERRAINS
    from fitorobot_nav.core.control.registry import controller_names
    from fitorobot_nav.core.estimation.slip import SLIP_SOURCES
    from fitorobot_nav.nodes.localiser_node import LOCALIZATION_METHODS

    return {"scenario": SCENARIOS, "controller": tuple(controller_names()), "terrain": TERRAINS,
            "localization": LOCALIZATION_METHODS, "slip_source": ("auto", *SLIP_SOURCES)}[key]


def _check_option(err: _Err, path: str, key: str, value: Any, spec_dir: Path) -> None:
    from fitorobot_nav.app.launch import profile_names

    if key in ("scenario", "controller", "terrain", "localization", "slip_source"):
        allowed = _choices(key)
        if value not in allowed:
            raise err(path, value, f"not one of: {', '.join(allowed)}")
    elif key == "duration":
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                  or not (0 < value <= 36000)):
            raise err(path, value, "must be a number of simulated seconds in (0, 36000], or null (the plan + 2 s)")
    elif key == "initial_error":
        lim = (1.0, 1.0, 90.0)
        if (not isinstance(value, (list, tuple)) or len(value) != 3
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not abs(x) <= m
                       for x, m in zip(value, lim))):
            raise err(path, value, "must be [e_x m, e_y m, e_th deg] with |e_x|, |e_y| <= 1 m, |e_th| <= 90 deg")
    elif key == "profile":
        if value is not None and value not in profile_names():
            raise err(path, value, f"not one of: {', '.join(profile_names()) or '(none)'}, or null")
    elif key == "config":
        if value is not None and (not isinstance(value, str) or not (spec_dir / value).is_file()):
            raise err(path, value, f"must name a YAML overlay file (relative to {spec_dir}), or null")
    elif key == "path":  # waypoints (docs/planning.md), relative to the spec's folder; checked like run --path
        from fitorobot_nav.app.paths import load_waypoints, split_bag_spec

        if value is not None:
            if not isinstance(value, str):
                raise err(path, value, "must name a path file (YAML, CSV or BAG.mcap:TOPIC), or null")
            f, topic = split_bag_spec(value)
            try:
                load_waypoints(str(spec_dir / f) + (f":{topic}" if topic else ""))
            except ConfigError as exc:
                raise err(path, value, str(exc)) from None


def _dotted(err: _Err, path: str, key: str) -> tuple[str, tuple[str, ...]]:
    from fitorobot_nav.app.launch import parameter_sections

    parts = tuple(key.split("."))
    sections = ("terrain", *sorted(parameter_sections()))
    if len(parts) < 2 or parts[0] not in sections or not all(parts):
        raise err(path, key, f"not an option ({', '.join(OPTION_KEYS)}) nor a dotted key SECTION.KEY with "
                             f"SECTION one of: {', '.join(sections)}")
    return parts[0], parts[1:]


def _check_key(err: _Err, path: str, key: Any) -> None:
    if not isinstance(key, str):
        raise err(path, key, "keys must be strings")
    if key.replace("-", "_") in OPTION_KEYS:
        return
    if key == "transport":
        raise err(path, key, "a sweep runs in-process (one run per task); transport is not a factor")
    _dotted(err, path, key)


def _norm(key: str) -> str:
    return key.replace("-", "_") if key.replace("-", "_") in OPTION_KEYS else key


def _nest(parts: Sequence[str], value: Any) -> dict[str, Any]:
    out: Any = value
    for p in reversed(parts):
        out = {p: out}
    return dict(out)


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    from fitorobot_nav.app.launch import deep_merge

    return deep_merge(base, over)


def _read(path: Path) -> Any:
    import yaml

    from fitorobot_nav.params import load_yaml

    try:
        return load_yaml(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"sweep spec {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"sweep spec {path} is a directory, not a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"sweep spec {path} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"sweep spec {path} is not valid YAML: {' '.join(str(exc).split())}") from None


def _seeds(err: _Err, raw: Any) -> tuple[int, ...]:
    def ok_int(x: Any) -> bool:
        return isinstance(x, int) and not isinstance(x, bool)

    if isinstance(raw, Mapping):
        unknown = sorted(set(raw) - {"first", "count"})
        if unknown:
            raise err(f"seeds.{unknown[0]}", raw[unknown[0]], "allowed keys: first, count")
        first: Any = raw.get("first", 0)
        count: Any = raw.get("count")
        if not ok_int(first) or not 0 <= first < 2**32:
            raise err("seeds.first", first, "must be an integer in [0, 2^32)")
        if not ok_int(count) or not 1 <= count <= MAX_SEEDS:
            raise err("seeds.count", count, f"must be an integer in [1, {MAX_SEEDS}]")
        if first + count > 2**32:
            raise err("seeds.count", count, f"first + count must be <= 2^32 (first is {first})")
        return tuple(range(first, first + count))
    if isinstance(raw, list) and raw:
        for k, s in enumerate(raw):
            if not ok_int(s) or not 0 <= s < 2**32:
                raise err(f"seeds[{k}]", s, "must be an integer in [0, 2^32)")
        if len(set(raw)) != len(raw):
            raise err("seeds", raw, "lists a seed twice")
        if len(raw) > MAX_SEEDS:
            raise err("seeds", f"{len(raw)} seeds", f"at most {MAX_SEEDS}")
        return tuple(raw)
    raise err("seeds", raw, "must be {first: N, count: M} or a non-empty list of integers in [0, 2^32)")


def _check_figure(err: _Err, path: str, name: Any) -> None:
    if not isinstance(name, str) or not (name in FIGURE_SCALARS or name.split(".")[0] in FIGURE_BLOCKS
                                         and "." in name):
        raise err(path, name, f"not a summary figure: BLOCK.KEY with BLOCK one of {', '.join(FIGURE_BLOCKS)}, "
                              f"or one of {', '.join(FIGURE_SCALARS)} (summary.json's figures)")
    block, _, key = name.partition(".")
    keys = FIGURE_KEYS.get(block)
    if keys is not None and not any(key == k or k.endswith(".*") and key.startswith(k[:-1]) and len(key) > len(k) - 1
                                    for k in keys):
        raise err(path, name, f"the summary's block '{block}' has no figure '{key}'; its figures: {', '.join(keys)}")


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec; every cell's configuration is loaded and checked."""
    p = Path(path)
    data = _read(p)
    where = str(path)
    err = _Err(where)
    _check_top_keys(err, where, data)
    spec_dir = p.parent
    name, description = _name_and_description(err, data, p.stem)
    run = _run_options(err, data)
    factors = _factors(err, data)
    listed = _listed_cells(err, data, factors)
    seeds = _seeds(err, data.get("seeds"))
    _check_option_values(err, run, factors, listed, spec_dir)
    factor_keys = tuple(dict.fromkeys([k for c in listed for k in c] + list(factors)))
    raw_cells = _cross_cells(err, factors, listed, len(seeds))
    cells = _build_cells(where, raw_cells, factor_keys, run, spec_dir)
    _check_distinct_cells(where, cells)
    figures = _figures(err, data)
    compare = _compare(err, data.get("compare"), factor_keys, cells, tuple(figures))
    return SweepSpec(name=name, path=where, description=description, factor_keys=factor_keys, cells=tuple(cells),
                     seeds=seeds, figures=tuple(figures), compare=compare, source=dict(data))


def _check_top_keys(err: _Err, where: str, data: Any) -> None:
    """The spec is a mapping whose keys are all of :data:`TOP_KEYS`."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: a sweep spec is a mapping with keys {', '.join(TOP_KEYS)}, got {type(data).__name__}")
    for k in data:
        if k not in TOP_KEYS:
            raise err(str(k), data[k], f"unknown key (allowed: {', '.join(TOP_KEYS)})")


def _name_and_description(err: _Err, data: Mapping[str, Any], default_name: str) -> tuple[str, str]:
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise err("name", name, "must be a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise err("description", description, "must be a string")
    return name, description


def _mapping(err: _Err, data: Mapping[str, Any], key: str) -> dict[str, Any]:
    """The spec's ``key`` as a mapping (absent or empty: an empty one)."""
    v = data.get(key) or {}
    if not isinstance(v, Mapping):
        raise err(key, v, "must be a mapping of keys to values")
    return dict(v)


def _run_options(err: _Err, data: Mapping[str, Any]) -> dict[str, Any]:
    """``run``: the settings shared by every run, keys checked and normalised."""
    run = _mapping(err, data, "run")
    for k in run:
        _check_key(err, f"run.{k}", k)
    return {_norm(k): v for k, v in run.items()}


def _factors(err: _Err, data: Mapping[str, Any]) -> dict[str, list[Any]]:
    """``factors``: each key's non-empty list of distinct values, keys normalised."""
    factors: dict[str, list[Any]] = {}
    for k, vals in _mapping(err, data, "factors").items():
        _check_key(err, f"factors.{k}", k)
        if not isinstance(vals, list) or not vals:
            raise err(f"factors.{k}", vals, "must be a non-empty list of values")
        if len({json.dumps(v, sort_keys=True) for v in vals}) != len(vals):
            raise err(f"factors.{k}", vals, "lists a value twice")
        factors[_norm(k)] = vals
    return factors


def _listed_cells(err: _Err, data: Mapping[str, Any], factors: Mapping[str, Any]) -> list[dict[str, Any]]:
    """``cells``: the listed cells, keys checked (none of them a factor) and normalised."""
    cells_raw = data.get("cells") or []
    if not isinstance(cells_raw, list) or not all(isinstance(c, Mapping) and c for c in cells_raw):
        raise err("cells", cells_raw, "must be a list of non-empty mappings (key: value)")
    listed: list[dict[str, Any]] = []
    for i, c in enumerate(cells_raw):
        for k in c:
            _check_key(err, f"cells[{i}].{k}", k)
            if _norm(k) in factors:
                raise err(f"cells[{i}].{k}", c[k], "is also a factor: a key is either listed per cell or a factor")
        listed.append({_norm(k): v for k, v in c.items()})
    return listed


def _check_option_values(err: _Err, run: Mapping[str, Any], factors: Mapping[str, list[Any]],
                         listed: Sequence[Mapping[str, Any]], spec_dir: Path) -> None:
    """Every value of every option key on its own, so that a message names where it is."""
    values_at: list[tuple[str, str, Any]] = [(f"run.{k}", k, v) for k, v in run.items()]
    values_at += [(f"factors.{k}[{j}]", k, v) for k, vals in factors.items() for j, v in enumerate(vals)]
    values_at += [(f"cells[{i}].{k}", k, v) for i, c in enumerate(listed) for k, v in c.items()]
    for at, k, v in values_at:
        if k in OPTION_KEYS:
            _check_option(err, at, k, v, spec_dir)


def _cross_cells(err: _Err, factors: Mapping[str, list[Any]], listed: Sequence[Mapping[str, Any]],
                 n_seeds: int) -> list[dict[str, Any]]:
    """Each listed cell (or a single empty one) crossed with the factors' cross product."""
    combos = [dict(zip(factors, vs)) for vs in itertools.product(*factors.values())] if factors else [{}]
    raw_cells = [{**lc, **combo} for lc in (listed or [{}]) for combo in combos]
    n_runs = len(raw_cells) * n_seeds
    if n_runs > MAX_RUNS:
        raise err("seeds", f"{n_runs} runs", f"a sweep holds at most {MAX_RUNS} runs")
    return raw_cells


def _build_cells(where: str, raw_cells: Sequence[Mapping[str, Any]], factor_keys: tuple[str, ...],
                 run: Mapping[str, Any], spec_dir: Path) -> list[Cell]:
    """Every cell built and checked; an error names the cell."""
    base_cfgs: dict[str | None, Any] = {}
    file_overlays: dict[str, dict[str, Any]] = {}
    plans: dict[tuple[Any, ...], float] = {}
    cells = []
    for idx, rc in enumerate(raw_cells):
        values = tuple((k, rc.get(k)) for k in factor_keys)
        every = {**run, **rc}
        label = ", ".join(f"{k}={fmt_value(v)}" for k, v in values) or "(all runs)"
        try:
            cells.append(_build_cell(idx, values, every, spec_dir, base_cfgs, file_overlays, plans))
        except ConfigError as exc:
            raise ConfigError(f"{where}: cell {label}: {exc}") from None
    return cells


def _check_distinct_cells(where: str, cells: Sequence[Cell]) -> None:
    """No two cells are the same configuration."""
    seen: dict[str, Cell] = {}
    for c in cells:
        if c.digest in seen:
            raise ConfigError(f"{where}: cells {seen[c.digest].label()} and {c.label()} are the same configuration "
                              "(they would run the same runs twice)")
        seen[c.digest] = c


def _figures(err: _Err, data: Mapping[str, Any]) -> list[Any]:
    """``figures``: a non-empty list of summary figures (default :data:`DEFAULT_FIGURES`)."""
    figures = data.get("figures", list(DEFAULT_FIGURES))
    if not isinstance(figures, list) or not figures:
        raise err("figures", figures, "must be a non-empty list of summary figures")
    for j, f in enumerate(figures):
        _check_figure(err, f"figures[{j}]", f)
    return figures


def _build_cell(idx: int, values: tuple[tuple[str, Any], ...], every: Mapping[str, Any], spec_dir: Path,
                base_cfgs: dict[str | None, Any], file_overlays: dict[str, dict[str, Any]],
                plans: dict[tuple[Any, ...], float]) -> Cell:
    from fitorobot_nav.app.launch import RunOptions, load_config, load_scenario, load_terrain
    from fitorobot_nav.app.sweep.task import apply_overlay
    from fitorobot_nav.params import from_mapping

    profile = every.get("profile")
    options, overlay, terrain = _split_settings(every, spec_dir, file_overlays)
    if profile not in base_cfgs:
        base_cfgs[profile] = load_config(None, profile)
    cfg = apply_overlay(base_cfgs[profile], overlay)
    opts = RunOptions(**options, seed=0, profile=profile)
    opts.validate()
    ter = load_terrain(opts.terrain)
    if terrain:
        ter = from_mapping(type(ter), terrain, where="terrain", base=ter)
    scenario = load_scenario(opts.scenario, opts.path or None)
    duration = _run_duration(opts, scenario, cfg, plans)
    digest = _cell_digest(opts, cfg, ter, scenario, duration)
    return Cell(index=idx, values=values, options=options, profile=profile, overlay=overlay, terrain=terrain,
                digest=digest)


def _config_file_overlay(cfg_file: str, spec_dir: Path, file_overlays: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The overlay of a ``config`` file, read and checked once per file."""
    from fitorobot_nav.app.config_checks import check_layout

    if cfg_file not in file_overlays:
        data = _read(spec_dir / cfg_file) or {}
        if not isinstance(data, Mapping):
            raise ConfigError(f"config {cfg_file}: must hold a mapping of node sections")
        file_overlays[cfg_file] = check_layout(data, str(spec_dir / cfg_file))
    return file_overlays[cfg_file]


def _split_settings(every: Mapping[str, Any], spec_dir: Path, file_overlays: dict[str, dict[str, Any]]
                    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """A cell's settings as (run options in RunOptions' units, configuration overlay, terrain overlay)."""
    options: dict[str, Any] = {}
    overlay: dict[str, Any] = {}
    terrain: dict[str, Any] = {}
    cfg_file = every.get("config")
    if cfg_file is not None:
        overlay = _merge(overlay, _config_file_overlay(cfg_file, spec_dir, file_overlays))
    for k, v in every.items():
        if k in ("profile", "config"):
            continue
        if k in OPTION_KEYS:
            options[k] = v
            continue
        sec, parts = k.split(".")[0], k.split(".")[1:]
        if sec == "terrain":
            terrain = _merge(terrain, _nest(parts, v))
        else:
            overlay = _merge(overlay, {sec: {"ros__parameters": _nest(parts, v)}})
    if "initial_error" in options:
        ex, ey, eth = options["initial_error"]
        options["initial_error"] = (float(ex), float(ey), math.radians(eth))
    if options.get("duration") is not None:
        options["duration"] = float(options["duration"])
    if options.get("path"):
        from fitorobot_nav.app.paths import split_bag_spec

        f, topic = split_bag_spec(options["path"])
        options["path"] = str((spec_dir / f).resolve()) + (f":{topic}" if topic else "")
    elif "path" in options:
        options["path"] = ""
    return options, overlay, terrain


def _run_duration(opts: RunOptions, scenario: Scenario, cfg: StackConfig, plans: dict[tuple[Any, ...], float]) -> float:
    """The simulated duration of a run: the option, or the plan's + 2 s (each path planned once); checked."""
    from fitorobot_nav.app.config_checks import check_duration
    from fitorobot_nav.core.path_planner import plan_trajectory as plan

    pkey = (opts.scenario, opts.path, cfg.robot.b, cfg.planner.grid_dt)
    if pkey not in plans:  # what build_graph will plan, once per path
        try:
            plans[pkey] = plan(scenario, cfg.robot.b, cfg.planner.grid_dt).duration
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    # as build_graph: a path or goal gets the progress checker's allowance after its plan
    tail = (cfg.planner.progress_checker.movement_time_allowance if (scenario.waypoints or scenario.goal is not None)
            else 2.0)
    duration = opts.duration if opts.duration is not None else plans[pkey] + tail
    check_duration(duration, cfg)
    return duration


def _cell_digest(opts: RunOptions, cfg: StackConfig, ter: TerrainParams, scenario: Scenario,
                 duration: float) -> str:
    """The cell's key: every validated parameter of the run (defaults included), its options, terrain and path."""
    from fitorobot_nav.app.launch import NODE_PARAMS
    from fitorobot_nav.params import to_mapping

    used = cfg.controller_config(opts.controller)  # validated, its period synchronised
    payload = {"format": HASH_FORMAT, "options": {k: v for k, v in dataclasses.asdict(opts).items() if k != "seed"},
               "sections": {n: to_mapping(getattr(cfg, n)) for n in NODE_PARAMS},
               # the section of the controller the cell runs (the others do not change its runs)
               "controller": None if used.params is None else to_mapping(used.params),
               "terrain": to_mapping(ter), "scenario": dataclasses.asdict(scenario), "duration": duration}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=repr).encode()).hexdigest()


def _compare(err: _Err, raw: Any, factor_keys: tuple[str, ...], cells: Sequence[Cell],
             figures: tuple[str, ...]) -> Compare | None:
    def levels(factor: str) -> list[Any]:
        seen: dict[str, Any] = {}
        for c in cells:
            v = dict(c.values)[factor]
            seen.setdefault(json.dumps(v, sort_keys=True), v)
        return list(seen.values())

    if raw is None:
        if "controller" in factor_keys and len(levels("controller")) > 1:
            lv = levels("controller")
            return Compare("controller", tuple(itertools.combinations(lv, 2)), figures)
        return None
    if raw is False:
        return None
    if not isinstance(raw, Mapping):
        raise err("compare", raw, "must be {factor: KEY, pairs: [[A, B], ...], figures: [...]} or false")
    unknown = sorted(set(raw) - {"factor", "pairs", "figures"})
    if unknown:
        raise err(f"compare.{unknown[0]}", raw[unknown[0]], "allowed keys: factor, pairs, figures")
    factor = raw.get("factor", "controller")
    factor = _norm(factor) if isinstance(factor, str) else factor
    if factor not in factor_keys:
        raise err("compare.factor", factor, f"not a factor of the sweep ({', '.join(factor_keys) or 'none'})")
    lv = levels(factor)
    pairs_raw = raw.get("pairs")
    if pairs_raw is None:
        pairs = tuple(itertools.combinations(lv, 2))
    else:
        if not isinstance(pairs_raw, list):
            raise err("compare.pairs", pairs_raw, "must be a list of [A, B] pairs")
        for j, pr in enumerate(pairs_raw):
            if not isinstance(pr, list) or len(pr) != 2 or pr[0] == pr[1] or any(x not in lv for x in pr):
                raise err(f"compare.pairs[{j}]", pr, f"must be two different values of {factor}: {lv}")
        pairs = tuple((a, b) for a, b in pairs_raw)
    if not pairs:
        raise err("compare.factor", factor, "has a single value: nothing to compare")
    figs = raw.get("figures", list(figures))
    if not isinstance(figs, list) or not figs:
        raise err("compare.figures", figs, "must be a non-empty list of summary figures")
    for j, f in enumerate(figs):
        _check_figure(err, f"compare.figures[{j}]", f)
    return Compare(factor, pairs, tuple(figs))
