"""Terrains. The dynamic plant takes its soil (``soil``, :class:`SoilParams`); the
kinematic plant (``plant.model: kinematic``) takes the slip process below.

Terrain slip: a bounded, time-correlated stochastic process per track.

The book measures longitudinal slip (2.1) with median values of 12 % (sand),
4.5 % (gravel), 8 % (grass) and 1.15 % (pavement) (Table 2.1), and treats it as
bounded and slowly varying (Assumption 1). We model each track's slip as

    i_j(t) = clip(m + c(t) + d_j(t) + k_turn * |omega_cmd| * s_j, lo, hi)

with c a common and d_j an independent Ornstein-Uhlenbeck process (zero mean,
stationary std sigma_c and sigma_d, correlation time tau). Being symmetric about
zero, the median of i_j is m while the clip bounds stay far from it. The optional
turn term raises the slip of the outer track in turns (s_j = +1 for the faster track).
Exact OU discretisation: x' = a x + sqrt(1 - a^2) sigma n, a = exp(-dt / tau).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fitorobot_nav.core.sim.params import SoilParams as SoilParams  # re-exported: its old home
from fitorobot_nav.core.sim.params import TerrainParams as TerrainParams


@dataclass
class SlipProcess:
    """Stateful slip generator; the caller owns the Generator (determinism)."""

    params: TerrainParams
    rng: np.random.Generator
    common: float = 0.0
    own: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        p = self.params
        # start in the stationary distribution so the run has no warm-up bias
        self.common = float(self.rng.normal(0.0, p.sigma_common)) if p.sigma_common > 0 else 0.0
        self.own = self.rng.normal(0.0, 1.0, 2) * p.sigma_track

    def step(self, dt: float, turn_rate: float = 0.0) -> np.ndarray:
        p = self.params
        a = math.exp(-dt / p.tau_s)
        q = math.sqrt(max(0.0, 1.0 - a * a))
        n = self.rng.normal(0.0, 1.0, 3)
        self.common = a * self.common + q * p.sigma_common * n[0]
        self.own = a * self.own + q * p.sigma_track * n[1:]
        return self.value(turn_rate)

    def value(self, turn_rate: float = 0.0) -> np.ndarray:
        p = self.params
        turn = p.turn_gain * abs(turn_rate)
        side = np.array([1.0, 0.0]) if turn_rate >= 0 else np.array([0.0, 1.0])
        raw = p.median_slip + self.common + self.own + turn * side
        return np.clip(raw, p.slip_min, p.slip_max)
