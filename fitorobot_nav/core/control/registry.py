"""Controller registry: one :class:`ControllerSpec` per controller.

A new controller is one module and one line in :data:`CONTROLLERS`. The entry names

- ``factory``: ``"module:function"``, ``function(ControllerContext) -> Controller``;
- ``section`` / ``params``: the YAML section holding its parameters
  (``section: {ros__parameters: {...}}``) and the frozen dataclass validating it;
- ``period_field``: a field of that dataclass that must equal the controller period
  ``controller.period_s`` (it follows the period unless the user sets it);
- ``prepare``: ``"module:PREPARER"``, an optional offline step (a :class:`Preparer`)
  whose artefact (an LMI design, tube sets) is cached by a hash of its inputs.

The prepare step is a pure function of (validated :class:`ControllerConfig`,
trajectory), so a node process can run it itself from its parameter file.
Everything is imported lazily, so heavy dependencies (cvxpy, osqp) load only for
the controller in use.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from fitorobot_nav.core.control.base import Controller, ControllerContext, ControllerFactory
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.planning import Trajectory
from fitorobot_nav.params import ConfigError, from_mapping, to_mapping


class ParamsDataclass(Protocol):
    """A frozen parameter dataclass instance (what :func:`from_mapping` returns)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    factory: str
    section: str | None = None
    params: str | None = None  # "module:Class"
    period_field: str | None = None
    prepare: str | None = None  # "module:PREPARER"
    doc: str = ""
    # another configuration of a registered controller (same code, other parameters):
    # tests that exercise the code run once per code, not per variant
    variant_of: str | None = None
    # follows the geometric path on /plan (core.control.path_follow.PathFollower), not the reference robot
    path_follower: bool = False

    def params_class(self) -> type | None:
        return None if self.params is None else _load(self.params)


#: the controller a run uses unless told otherwise: the book's best (Chapter 5); the command
#: line, RunOptions and the controller node all take this one
DEFAULT_CONTROLLER = "mpc"

CONTROLLERS: Mapping[str, ControllerSpec] = {
    "oc": ControllerSpec("oc", "fitorobot_nav.core.control.linear:make_oc", doc="linear feedback of [21, 64]"),
    "fl": ControllerSpec("fl", "fitorobot_nav.core.control.linear:make_fl", doc="slip-compensating FL (4.1)-(4.7)"),
    "lmi": ControllerSpec("lmi", "fitorobot_nav.core.control.lmi:make_lmi_controller", section="lmi_controller",
                          params="fitorobot_nav.core.control.lmi_design:LmiDesignParams", period_field="ts",
                          prepare="fitorobot_nav.core.control.lmi:PREPARER", doc="gain-scheduled LMI (4.40)"),
    "mpc": ControllerSpec("mpc", "fitorobot_nav.core.control.tube_mpc:make_mpc_controller", section="mpc_controller",
                          params="fitorobot_nav.core.control.tube_design:MpcParams", period_field="ts",
                          prepare="fitorobot_nav.core.control.tube_mpc:PREPARER", doc="robust tube MPC (5.22)"),
    # Nav2's path followers (docs/nav2.md): the path from /plan, no slip; each at its own
    # controller_frequency. The tuned variants: the same code with parameters tuned off the headline routes
    "rpp": ControllerSpec("rpp", "fitorobot_nav.core.control.rpp:make_rpp", section="rpp_controller",
                          params="fitorobot_nav.core.control.rpp:RppParams", doc="Nav2 Regulated Pure Pursuit (path follower)",
                          path_follower=True),
    "rpp-tuned": ControllerSpec("rpp-tuned", "fitorobot_nav.core.control.rpp:make_rpp_tuned", section="rpp_tuned_controller",
                                params="fitorobot_nav.core.control.rpp:RppParams", doc="RPP, lookahead and speed tuned (docs/nav2.md)",
                                variant_of="rpp", path_follower=True),
    "mppi": ControllerSpec("mppi", "fitorobot_nav.core.control.mppi:make_mppi", section="mppi_controller",
                           params="fitorobot_nav.core.control.mppi:MppiParams", doc="Nav2 MPPI (path follower)",
                           path_follower=True),
    "mppi-tuned": ControllerSpec("mppi-tuned", "fitorobot_nav.core.control.mppi:make_mppi_tuned",
                                 section="mppi_tuned_controller", params="fitorobot_nav.core.control.mppi:MppiParams",
                                 doc="MPPI, critic weights and noise tuned (docs/nav2.md)", variant_of="mppi",
                                 path_follower=True),
}


@dataclass(frozen=True)
class ControllerSection:
    """A controller's validated parameter section and the keys its files set explicitly."""

    params: ParamsDataclass
    explicit: frozenset[str] = frozenset()


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller's offline and online parts may read (all validated).

    ``params`` is the controller's own section with ``period_field`` already set to
    ``ts``; ``gains`` are the linear laws' gains (``controller.gains``)."""

    robot: RobotParams
    ts: float
    params: ParamsDataclass | None = None
    gains: Mapping[str, float] = field(default_factory=dict)


A = TypeVar("A")


@dataclass(frozen=True)
class Preparer(Generic[A]):
    """An offline step: ``inputs`` lists (JSON) everything ``build`` reads, the cache key."""

    kind: str  # artefact family and formulation version, part of the hash
    inputs: Callable[[ControllerConfig, Trajectory | None], Mapping[str, Any]]
    build: Callable[[ControllerConfig, Trajectory | None], A]
    dump: Callable[[A], Mapping[str, Any]]
    load: Callable[[Mapping[str, Any]], A]


def controller_names(variants: bool = True) -> tuple[str, ...]:
    """Every registered controller; ``variants=False``: one per code (no tuned variants)."""
    return tuple(n for n, s in CONTROLLERS.items() if variants or s.variant_of is None)


def spec(name: str) -> ControllerSpec:
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r} (allowed: {', '.join(CONTROLLERS)})") from None


def sections() -> dict[str, ControllerSpec]:
    """YAML section name -> the spec declaring it."""
    return {s.section: s for s in CONTROLLERS.values() if s.section is not None}


def section_classes() -> dict[str, type]:
    out: dict[str, type] = {}
    for sec, s in sections().items():
        cls = s.params_class()
        if cls is not None:
            out[sec] = cls
    return out


def _load(target: str) -> Any:
    mod, attr = target.split(":")
    factory: ControllerFactory = getattr(importlib.import_module(mod), attr)
    return factory


def get_factory(name: str) -> ControllerFactory:
    return _load(spec(name).factory)  # type: ignore[no-any-return]


def make_controller(name: str, ctx: ControllerContext) -> Controller:
    return get_factory(name)(ctx)


def resolve_config(name: str, robot: RobotParams, ts: float, section: ControllerSection | None,
                   gains: Mapping[str, float] | None = None, period_key: str = "controller.period_s") -> ControllerConfig:
    """The controller's :class:`ControllerConfig`: its section with the period field synchronised.

    The period field follows ``ts`` unless the section's file set it explicitly; then they
    must agree. Errors name the keys the user set (and only concern this controller)."""
    s = spec(name)
    params: ParamsDataclass | None = section.params if section is not None else None
    cls = s.params_class()
    if params is None and cls is not None:
        params = from_mapping(cls, {}, where=s.section or name)
    if params is not None and s.period_field is not None:
        key = f"{s.section}.{s.period_field}"
        current = float(getattr(params, s.period_field))
        if section is not None and s.period_field in section.explicit:
            if abs(current - ts) > 1e-12:
                raise ConfigError(
                    f"parameter '{key}' = {current} must equal '{period_key}' = {ts} (the {name} design is "
                    f"for the period the controller runs at; leave {key} out to follow {period_key})")
        else:
            values = {**to_mapping(params), s.period_field: ts}
            try:
                params = from_mapping(type(params), values, where=s.section or name)
            except ConfigError as exc:
                raise ConfigError(f"'{period_key}' = {ts} does not suit controller '{name}' ({key} follows it): "
                                  f"{exc}") from None
    return ControllerConfig(robot=robot, ts=ts, params=params, gains=dict(gains or {}))


def input_digest(name: str, preparer: Preparer[Any], config: ControllerConfig, trajectory: Trajectory | None) -> str:
    payload = {"controller": name, "kind": preparer.kind, "inputs": preparer.inputs(config, trajectory)}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=float).encode()).hexdigest()


def prepare(name: str, config: ControllerConfig, trajectory: Trajectory | None,
            cache_dir: Path | None = None) -> Any:
    """Run (or reuse from ``cache_dir``) the controller's offline step; None if it has none."""
    s = spec(name)
    if s.prepare is None:
        return None
    prep: Preparer[Any] = _load(s.prepare)
    if cache_dir is None:
        return prep.build(config, trajectory)
    digest = input_digest(name, prep, config, trajectory)
    path = Path(cache_dir) / name / f"{digest[:20]}.json"
    if path.is_file():
        try:
            data = json.loads(path.read_text())
            if data.get("input_digest") == digest:
                return prep.load(data["artefact"])
        except (ValueError, KeyError, TypeError, OSError):
            pass  # a stale or broken cache entry is rebuilt
    artefact = prep.build(config, trajectory)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"input_digest": digest, "controller": name, "kind": prep.kind,
                               "artefact": prep.dump(artefact)}))
    tmp.replace(path)
    return artefact


def build_controller(name: str, config: ControllerConfig, trajectory: Trajectory | None,
                     cache_dir: Path | None = None, extras: Mapping[str, Any] | None = None) -> Controller:
    """Prepare (cached) and construct controller ``name``: the one path used by launch and nodes.

    ``extras`` (tests, experiments) are added to the context options; an ``artefact``
    given there replaces the prepare step."""
    opts: dict[str, Any] = {"gains": dict(config.gains), "config": config}
    opts.update(extras or {})
    if "artefact" not in opts:
        opts["artefact"] = prepare(name, config, trajectory, cache_dir)
    ctx = ControllerContext(robot=config.robot, ts=config.ts, options=opts,
                            preview=trajectory.preview if trajectory is not None else None)
    return make_controller(name, ctx)


def replace_params(config: ControllerConfig, **changes: Any) -> ControllerConfig:
    """A copy of ``config`` with fields of its section replaced (experiments)."""
    if config.params is None:
        raise ValueError("controller has no parameter section")
    return dataclasses.replace(config, params=dataclasses.replace(config.params, **changes))


__all__ = [
    "CONTROLLERS",
    "DEFAULT_CONTROLLER",
    "ControllerConfig",
    "ControllerSection",
    "ControllerSpec",
    "ParamsDataclass",
    "Preparer",
    "build_controller",
    "controller_names",
    "get_factory",
    "input_digest",
    "make_controller",
    "prepare",
    "replace_params",
    "resolve_config",
    "section_classes",
    "sections",
    "spec",
]
