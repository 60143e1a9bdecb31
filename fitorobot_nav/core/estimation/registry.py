"""Localisers and slip sources in a registry (issue 28), like the controllers'
(:mod:`fitorobot_nav.core.control.registry`): one spec per name, its factory named
``"module:Class"`` and imported when built. A new localiser is one class (on
:class:`~fitorobot_nav.core.estimation.localisers.LocaliserBase`) and one line in
:data:`LOCALISERS`; a new slip source one class and one line in :data:`SLIP_SOURCES`. The
protocols they satisfy are in :mod:`fitorobot_nav.core.estimation.interfaces`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import cast

from fitorobot_nav.core.estimation.fused_sensors import FusedParams
from fitorobot_nav.core.estimation.interfaces import Localiser, SlipSource
from fitorobot_nav.core.estimation.slip import SLIP_SOURCES as SLIP_SOURCE_NAMES
from fitorobot_nav.core.estimation.slip import RadarSlipParams
from fitorobot_nav.core.estimation.slip_filter import SlipFilterParams, SlipModel, SlipSourcesParams
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.vision.odometry import VOParams
from fitorobot_nav.core.vision.slip import SlipParams


@dataclass(frozen=True)
class LocaliserSpec:
    name: str
    factory: str  # "module:Class", Class(EstimationContext) -> Localiser
    vision: bool = False  # its own slip can be the ``vision`` slip source
    doc: str = ""


@dataclass(frozen=True)
class SlipSourceSpec:
    name: str
    factory: str  # "module:callable", callable(EstimationContext) -> SlipSource
    doc: str = ""
    oracle: bool = False  # reads simulation truth: asked for explicitly, labelled in every output


_L = "fitorobot_nav.core.estimation.localisers"
LOCALISERS: Mapping[str, LocaliserSpec] = {
    "fused": LocaliserSpec("fused", f"{_L}:FusedLocaliser", vision=True, doc="one EKF on encoders, VO, compass, gyro and radar"),
    "vo-vc": LocaliserSpec("vo-vc", f"{_L}:BookVisionLocaliser", vision=True, doc="the book's VO + visual compass (3.7)-(3.14)"),
    "vo": LocaliserSpec("vo", f"{_L}:BookVisionLocaliser", vision=True, doc="the book's VO, heading (3.10)-(3.11)"),
    "wheel-odometry": LocaliserSpec("wheel-odometry", f"{_L}:WheelOdometryLocaliser", doc="dead reckoning (2.3) / (2.5)"),
    "ground-truth": LocaliserSpec("ground-truth", f"{_L}:GroundTruthLocaliser", doc="the oracle's pose, labelled"),
}
SLIP_SOURCES: Mapping[str, SlipSourceSpec] = {
    "vision": SlipSourceSpec("vision", f"{_L}:LocaliserSlip", doc="the localiser's own slip (vo / vo-vc / fused)"),
    "radar": SlipSourceSpec("radar", f"{_L}:radar_slip_source", doc="Doppler radar + encoders: the filter or (2.1)"),
    "oracle": SlipSourceSpec("oracle", f"{_L}:OracleSlip", doc="true slip + noise, low-pass", oracle=True),
}
LOCALISER_NAMES: tuple[str, ...] = tuple(LOCALISERS)
WHEEL_ODOMETRY_SLIP: tuple[str, ...] = ("online", "model", "classic")
if tuple(SLIP_SOURCES) != SLIP_SOURCE_NAMES:
    raise ImportError(f"SLIP_SOURCES {tuple(SLIP_SOURCES)} must list core.estimation.slip.SLIP_SOURCES {SLIP_SOURCE_NAMES}")


@dataclass(frozen=True)
class LocaliserParams:
    """The localiser's parameters (``localiser``; the node adds its topics)."""

    method: str = field(default="fused", metadata={"choices": LOCALISER_NAMES, "doc": "pose source: fused (one EKF on encoders, VO, compass, gyro and radar: core/estimation/fused.py, docs/localisation.md), the book's vo-vc or vo, wheel-odometry, or the ground-truth oracle; --localization overrides it (the book profile: vo-vc)"})
    slip_source: str = field(default="auto", metadata={"choices": ("auto", *SLIP_SOURCES), "doc": "where /slip comes from: vision, radar or oracle; auto: vision with vo/vo-vc, radar otherwise; a run sets it from --slip-source"})
    slip_tau_s: float = field(default=0.78, metadata={"range": (0.0, 100.0), "doc": "low-pass time constant of the oracle slip reading [s]"})
    radar_slip: RadarSlipParams = field(default_factory=RadarSlipParams)
    initial_pose: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata={"doc": "dead-reckoning start [x, y, theta]; a run sets it to the true start pose"})
    vo: VOParams = field(default_factory=VOParams)
    slip: SlipParams = field(default_factory=SlipParams)
    slip_filter: SlipFilterParams = field(default_factory=SlipFilterParams)
    slip_sources: SlipSourcesParams = field(default_factory=SlipSourcesParams)
    slip_model: SlipModel = field(default_factory=SlipModel)
    fused: FusedParams = field(default_factory=FusedParams)
    encoder_angle_noise_rad: float = field(default=0.0005, metadata={"range": (0.0, 0.1), "doc": "std of an encoder angle reading [rad] (the encoders' data sheet; the fused filter's prediction noise)"})
    wheel_odometry_slip: str = field(default="online", metadata={"choices": WHEEL_ODOMETRY_SLIP, "doc": "wheel-odometry: the EKM (2.5) with the online signed slip (the radar+gyro filter; the slip model while it has none), with the slip model alone (slip_model, e.g. from `fitorobot-nav calibrate`), or the classic model (2.3)"})


@dataclass(frozen=True)
class EstimationContext:
    """What a localiser's or a slip source's factory is given: the parameters, the robot, the
    resolved slip source's name, and (for a localiser) the slip source built for it."""

    params: LocaliserParams
    robot: RobotParams
    slip_source: str
    slip: SlipSource | None = None


def localiser_spec(name: str) -> LocaliserSpec:
    try:
        return LOCALISERS[name]
    except KeyError:
        raise ValueError(f"unknown localiser {name!r} (allowed: {', '.join(LOCALISERS)})") from None


def resolve_slip_source(source: str, method: str) -> str:
    """``auto`` -> vision with a vision method, radar otherwise; vision needs a vision method
    (with ``fused``, vision means the fused filter's own slip states)."""
    vision = localiser_spec(method).vision
    if source == "auto":
        return "vision" if vision else "radar"
    if source == "vision" and not vision:
        raise ValueError(f"slip source 'vision' needs vo or vo-vc localisation, not {method!r}")
    return source


def _load(target: str) -> Callable[[EstimationContext], object]:
    mod, attr = target.split(":")
    return cast(Callable[[EstimationContext], object], getattr(importlib.import_module(mod), attr))


def build(params: LocaliserParams, robot: RobotParams, slip_source: str) -> tuple[Localiser, SlipSource]:
    """The slip source (resolved from ``auto``), then the localiser that may read it."""
    name = resolve_slip_source(slip_source, params.method)
    if name not in SLIP_SOURCES:
        raise ValueError(f"unknown slip source {name!r} (allowed: {', '.join(SLIP_SOURCES)})")
    source = cast(SlipSource, _load(SLIP_SOURCES[name].factory)(EstimationContext(params, robot, name)))
    loc = cast(Localiser, _load(localiser_spec(params.method).factory)(EstimationContext(params, robot, name, source)))
    return loc, source
