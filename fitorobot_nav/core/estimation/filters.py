"""Small signal-processing helpers shared by the localiser and experiments."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fitorobot_nav.core.models import unicycle_step


@dataclass
class LowPass:
    """First-order low-pass with time constant tau (the book's 'smoothing factor',
    0.78 s for encoders and vision, Section 2.7.2): y += (1 - exp(-dt/tau)) (x - y)."""

    tau: float
    value: np.ndarray | None = None

    def update(self, x: np.ndarray | float, dt: float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.value is None:
            self.value = x.copy()
        else:
            a = 1.0 - math.exp(-dt / self.tau) if self.tau > 0 else 1.0
            self.value = self.value + a * (x - self.value)
        return self.value


@dataclass
class WheelOdometry:
    """Dead reckoning from encoder track speeds with the classic model (2.3), or with
    the extended model (2.5) when a slip estimate is given."""

    b: float
    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def update(self, v_r: float, v_l: float, dt: float, slip: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        vr, vl = v_r * (1.0 - slip[0]), v_l * (1.0 - slip[1])
        self.pose = unicycle_step(self.pose, 0.5 * (vr + vl), (vr - vl) / self.b, dt)
        return self.pose
