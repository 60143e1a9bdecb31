"""The one controller interface (Protocol) and its registry.

A motion controller maps the tracking error (2.9), the reference robot's current
state and the current slip estimate to theoretical track set-points
[v_r, v_l] (m/s, rho * omega_j). A new controller is one module plus one line in
:data:`fitorobot_nav.core.control.registry.CONTROLLERS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.core.planning import ReferenceState as ReferenceState  # re-exported: its old home


@dataclass(frozen=True)
class SlipEstimate:
    """Signed slip of each track (2.1), i_j < 1: positive = the track slips (its ground speed
    is below rho omega_j), negative = it skids (the inner track of a skid-steer turn). The
    book takes i_j in [0, 1); the stack carries the sign (issue 15). ``var_r``/``var_l`` are
    the estimate's variances (0: unknown or exact)."""

    i_r: float = 0.0
    i_l: float = 0.0
    valid: bool = True
    var_r: float = 0.0
    var_l: float = 0.0


@dataclass(frozen=True)
class ControlOutput:
    """Theoretical track set-points plus diagnostics for /controller/diagnostics."""

    v_r: float
    v_l: float
    saturated: bool = False
    status: str = "ok"
    diagnostics: Mapping[str, float] = field(default_factory=dict)
    # published on /controller/diagnostics like ``diagnostics`` but not summarised
    # (no per-run maximum): per-vertex weights, predicted sequences
    detail: Mapping[str, float] = field(default_factory=dict)

    def twist(self, b: float) -> tuple[float, float]:
        """(v, omega) commanded on /cmd_vel."""
        return 0.5 * (self.v_r + self.v_l), (self.v_r - self.v_l) / b


# A preview of the reference over a future horizon (needed by predictive controllers):
# preview(t0, n, dt) -> list of n ReferenceState at t0 + k dt, k = 1..n.
ReferencePreview = Callable[[float, int, float], list[ReferenceState]]


@runtime_checkable
class Controller(Protocol):
    """Every motion controller (OC, FL, LMI, MPC) implements this."""

    name: str

    def step(self, error: np.ndarray, reference: ReferenceState, slip: SlipEstimate) -> ControlOutput:
        """One control period: error e = [e_x, e_y, e_theta] (2.9) -> track set-points."""
        ...

    def reset(self) -> None:
        """Forget internal state (previous command, warm starts)."""
        ...


def saturate_tracks(v_r: float, v_l: float, v_max: float) -> tuple[float, float, bool]:
    """Scale both tracks by the same factor so the larger one meets the limit.

    Scaling (rather than clipping each track) keeps the commanded curvature.
    """
    m = max(abs(v_r), abs(v_l))
    if m <= v_max:
        return v_r, v_l, False
    s = v_max / m
    return v_r * s, v_l * s, True


@dataclass(frozen=True)
class ControllerContext:
    """What a controller factory is given: robot geometry, period, and extras.

    ``extras`` carries offline artefacts (an LMI design, tube sets) and the
    reference preview, so the online step never builds them.
    """

    robot: RobotParams
    ts: float
    options: Mapping[str, Any] = field(default_factory=dict)
    preview: ReferencePreview | None = None


ControllerFactory = Callable[[ControllerContext], Controller]

__all__ = [
    "ControlOutput",
    "Controller",
    "ControllerContext",
    "ControllerFactory",
    "ReferencePreview",
    "ReferenceState",
    "SlipEstimate",
    "saturate_tracks",
]
