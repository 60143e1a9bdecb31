"""A Doppler ground-speed radar as Fitorobot had it (Compact II, Sections 2.6-2.7.1).

It measures the forward speed over the ground only (no lateral component, no per-track
speed). Its failings, as the book reports them:
- below about 0.4 m/s it does not work: the reading is zero or shaky (Fig. 2.4, "before
  1.5 s the Doppler radar measurements are zero due to the resolution of the sensor");
  modelled as a zero reading with probability ``low_speed_zero_prob`` and otherwise the
  speed times a random factor in [1 - low_speed_shake, 1 + low_speed_shake];
- multipath interference: a time-correlated relative error (an Ornstein-Uhlenbeck
  process, std ``multipath_std``, correlation time ``multipath_tau_s``) plus white noise
  ``noise_std`` and occasional outliers;
- the reading is low-pass filtered downstream with the book's 0.70 s (Section 2.7.2),
  see :class:`fitorobot_nav.core.estimation.slip.RadarSlipEstimator`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RadarParams:
    min_speed_mps: float = field(default=0.4, metadata={"range": (0.0, 5.0), "doc": "below this true speed the radar gives zero or shaky readings (Fig. 2.4)"})
    low_speed_zero_prob: float = field(default=0.7, metadata={"range": (0.0, 1.0), "doc": "probability of a zero reading below min_speed"})
    low_speed_shake: float = field(default=0.8, metadata={"range": (0.0, 2.0), "doc": "relative spread of a non-zero reading below min_speed"})
    noise_std: float = field(default=0.02, metadata={"range": (0.0, 1.0), "doc": "relative white noise of a reading"})
    multipath_std: float = field(default=0.03, metadata={"range": (0.0, 1.0), "doc": "relative std of the correlated multipath error"})
    multipath_tau_s: float = field(default=0.5, metadata={"range": (0.001, 100.0), "doc": "correlation time of the multipath error [s]"})
    outlier_prob: float = field(default=0.01, metadata={"range": (0.0, 1.0), "doc": "probability of a multipath outlier per reading"})
    outlier_scale: float = field(default=0.3, metadata={"range": (0.0, 2.0), "doc": "relative size of an outlier (uniform in +-scale)"})
    scale_error: float = field(default=0.0, metadata={"range": (-0.2, 0.2), "doc": "systematic relative error (mounting angle)"})


@dataclass
class DopplerRadar:
    """Stateful radar; ``measure(true forward speed, dt, rng)`` -> reading [m/s]."""

    params: RadarParams
    multipath: float = 0.0

    def measure(self, v_forward: float, dt: float, rng: np.random.Generator) -> float:
        p = self.params
        a = math.exp(-dt / p.multipath_tau_s)
        n = rng.standard_normal(2)
        u = rng.random(3)
        self.multipath = a * self.multipath + math.sqrt(max(0.0, 1.0 - a * a)) * p.multipath_std * float(n[0])
        speed = abs(v_forward)
        if speed < p.min_speed_mps:
            if u[0] < p.low_speed_zero_prob:
                return 0.0
            return float(v_forward * (1.0 + p.low_speed_shake * (2.0 * u[1] - 1.0)))
        rel = p.scale_error + self.multipath + p.noise_std * float(n[1])
        if u[2] < p.outlier_prob:
            rel += p.outlier_scale * (2.0 * u[1] - 1.0)
        return float(v_forward * (1.0 + rel))
