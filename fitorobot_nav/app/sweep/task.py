"""One run of a sweep: the task function shared by every executor.

A :class:`RunTask` is plain data (picklable, and self-contained for a Dask worker on
another machine: the configuration overlay travels with it, not a file path). Its numbers
depend on the task alone (its seed comes from the spec), never on the worker.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

# figures measured on the wall clock: they differ between any two runs of the same task
# (compute.*, and any time in ms such as the MPC's controller_diagnostics_max.qp_solve_ms)
WALL_CLOCK_PREFIXES = ("compute.",)
WALL_CLOCK_COLUMNS = ("wall_time_s", "task_wall_s")
# summary blocks that are not figures of a run (inputs: its parameters, its labels)
_NOT_FIGURES = ("parameters", "status_reasons", "config_file", "profile", "scenario", "controller", "terrain",
                "transport", "seed", "status", "localization_method", "versions", "path_file")
# a count that a run without the event leaves out of the block
_ZERO_IF_MISSING = ("controller_status.",)


def is_wall_clock(column: str) -> bool:
    return (column in WALL_CLOCK_COLUMNS or column.startswith(WALL_CLOCK_PREFIXES) or column.endswith("_ms")
            or "_ms_" in column)


@dataclass(frozen=True)
class RunTask:
    """One run: its place in the spec, its store key, its factor values and everything
    needed to run it (``options``: :class:`~fitorobot_nav.app.launch.RunOptions` fields;
    ``overlay``: ROS 2 parameter layout ``{section: {ros__parameters: {...}}}`` over the
    defaults and the profile; ``terrain``: overrides of the terrain file's keys)."""

    index: int
    key: str
    cell: int
    factors: tuple[tuple[str, Any], ...]
    seed: int
    options: Mapping[str, Any]
    profile: str | None = None
    overlay: Mapping[str, Any] = field(default_factory=dict)
    terrain: Mapping[str, Any] = field(default_factory=dict)


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """The configuration loader's own section-by-section merge (one rule for both)."""
    from fitorobot_nav.app.launch import deep_merge

    return deep_merge(base, over)


def apply_overlay(cfg: Any, overlay: Mapping[str, Any], where: str = "") -> Any:
    """``cfg`` (a loaded StackConfig) with ``overlay`` on top, every value validated as
    :func:`~fitorobot_nav.app.launch.load_config` validates a file (a key left out keeps its
    value in ``cfg``), and the cross-section checks run again."""
    from fitorobot_nav.app.config_checks import check_consistency, check_layout
    from fitorobot_nav.app.launch import NODE_PARAMS, parameter_sections
    from fitorobot_nav.core.control import registry
    from fitorobot_nav.core.control.registry import ControllerSection
    from fitorobot_nav.params import ConfigError, from_mapping

    if not overlay:
        return cfg
    check_layout(overlay, where or "overlay")
    sections = parameter_sections()
    ctrl_sections = registry.sections()
    changes: dict[str, Any] = {}
    controllers = dict(cfg.controllers)
    for sec, body in overlay.items():
        if sec not in sections:
            raise ConfigError(f"{where}unknown node section '{sec}' (allowed: {', '.join(sorted(sections))})")
        values = dict(body.get("ros__parameters") or {})
        if sec in ctrl_sections:
            old = controllers.get(sec)
            params = from_mapping(sections[sec], values, where=sec, base=old.params if old is not None else None)
            controllers[sec] = ControllerSection(params, (old.explicit if old is not None else frozenset()) | frozenset(values))
        elif sec in NODE_PARAMS:
            changes[sec] = from_mapping(NODE_PARAMS[sec], values, where=sec, base=getattr(cfg, sec))
    new = dataclasses.replace(cfg, **changes, controllers=controllers, raw=_merge(dict(cfg.raw), overlay))
    check_consistency(new)
    return new


def prepare(task: RunTask) -> tuple[Any, Any, Any]:
    """(RunOptions, StackConfig, TerrainParams) of a task, validated."""
    from fitorobot_nav.app.launch import RunOptions, load_config, load_terrain
    from fitorobot_nav.params import from_mapping

    opts = RunOptions(**{**task.options, "seed": task.seed, "profile": task.profile})
    opts.validate()
    cfg = apply_overlay(load_config(None, task.profile), task.overlay)
    terrain = load_terrain(opts.terrain)
    if task.terrain:
        terrain = from_mapping(type(terrain), task.terrain, where="terrain", base=terrain)
    return opts, cfg, terrain


def flatten(summary: Mapping[str, Any]) -> dict[str, float]:
    """Every numeric figure of a run's summary as ``block.key`` -> float (booleans as 0/1,
    missing values as NaN); labels, lists and the parameter dump are left out."""
    out: dict[str, float] = {}

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, Mapping):
            for k, x in v.items():
                walk(f"{prefix}{k}.", x)
        elif isinstance(v, bool):
            out[prefix[:-1]] = float(v)
        elif isinstance(v, (int, float)):
            out[prefix[:-1]] = float(v)
        elif v is None and prefix:
            out[prefix[:-1]] = math.nan

    for k, v in summary.items():
        if k not in _NOT_FIGURES:
            walk(f"{k}.", v)
    return out


def zero_if_missing(column: str) -> bool:
    return column.startswith(_ZERO_IF_MISSING)


def run_task(task: RunTask) -> dict[str, Any]:
    """Run one task; never raises for a failed run (its error is the result), so that a
    sweep goes on. A worker lost mid-run is the executor's to retry (Dask)."""
    t0 = time.perf_counter()
    try:
        from fitorobot_nav.app.launch import run

        opts, cfg, terrain = prepare(task)
        r = run(opts, cfg=cfg, terrain_override=terrain)
        rec: dict[str, Any] = {"status": r.summary.get("status", "ok"), "error": None, "figures": flatten(r.summary),
                               # why a run is degraded (runs.csv "reason"), as its summary says
                               "status_reasons": [str(x) for x in r.summary.get("status_reasons", [])]}
    except Exception as exc:  # recorded, the sweep goes on
        msg = " ".join(str(exc).split()) or "(no message)"
        rec = {"status": "failed", "error": f"{type(exc).__name__}: {msg[:600]}", "figures": {}}
    rec.update(key=task.key, seed=task.seed, cell=task.cell, task_wall_s=time.perf_counter() - t0)
    return rec
