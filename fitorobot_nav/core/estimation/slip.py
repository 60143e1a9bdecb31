"""Track slip from the Doppler radar and the encoders, as the book measured it (2.1).

``i_j = 1 - v_radar / (rho omega_j)`` per track, with the radar's forward speed low-pass
filtered with 0.70 s and the encoder track speeds with 0.78 s (Section 2.7.2). The radar
sees the body's forward speed, not each track's ground speed, so on curves the outer
track's slip reads high and the inner track's low (negative when the turn is sharp): the
per-track bias of (2.1) on curves. Given to the EKM or a controller, the biased pair makes
the modelled tracks' real speeds equal (v_j (1 - i_j) = v for both) and so the modelled
yaw rate zero; by default the published slip is therefore the ratio of means
``1 - v / ((v_r + v_l) / 2)`` for both tracks (exact when both tracks slip alike), and
the per-track ratio is kept for the experiments' medians (``per_track`` publishes it). Below ``min_speed`` (the radar's 0.4 m/s) the reading
is unusable; the published estimate holds its last usable value and is marked invalid,
while the raw ratio (what the book plotted: 100 % while the radar reads zero) is kept for
the experiments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

SLIP_SOURCES: tuple[str, ...] = ("vision", "radar", "oracle")


@dataclass(frozen=True)
class RadarSlipParams:
    radar_tau_s: float = field(default=0.70, metadata={"range": (0.0, 100.0), "doc": "low-pass time constant of the radar speed [s] (Section 2.7.2)"})
    encoder_tau_s: float = field(default=0.78, metadata={"range": (0.0, 100.0), "doc": "low-pass time constant of the encoder track speeds [s] (Section 2.7.2)"})
    min_speed_mps: float = field(default=0.4, metadata={"range": (0.0, 10.0), "doc": "filtered radar and mean track speed below which (2.1) is not used (held, invalid)"})
    min_slip: float = field(default=-0.5, metadata={"range": (-1.0, 0.0), "doc": "lower clip of the published slip (the inner track on curves reads negative)"})
    max_slip: float = field(default=0.9, metadata={"range": (0.0, 1.0), "doc": "upper clip of the published slip"})
    per_track: bool = field(default=False, metadata={"doc": "publish each track's (2.1) ratio (biased on curves: the outer track reads high, the inner low, and the EKM then turns with the tracks' mean speed only); false: both tracks get the ratio of means 1 - v / ((v_r + v_l) / 2)"})


@dataclass(frozen=True)
class RadarSlip:
    slip: tuple[float, float]  # published (held when invalid, clipped)
    raw: tuple[float, float]  # per-track (2.1) from the filtered signals now, clipped to [-1, 1]
    mean: float  # ratio of means 1 - v / ((v_r + v_l) / 2), clipped to [-1, 1]
    valid: bool
    v_radar: float  # filtered radar speed


class RadarSlipEstimator:
    """Low-pass filters for the radar and the encoders, then (2.1) per track."""

    def __init__(self, params: RadarSlipParams | None = None) -> None:
        self.params = params or RadarSlipParams()
        self._v: float | None = None
        self._tracks: tuple[float, float] | None = None
        self._held = (0.0, 0.0)

    @staticmethod
    def _lp(old: float | None, x: float, dt: float, tau: float) -> float:
        if old is None or tau <= 0:
            return x
        return old + (1.0 - math.exp(-dt / tau)) * (x - old)

    def update_radar(self, v: float, dt: float) -> None:
        self._v = self._lp(self._v, float(v), dt, self.params.radar_tau_s)

    def update_encoders(self, v_r: float, v_l: float, dt: float) -> None:
        p = self.params
        old = self._tracks
        self._tracks = (self._lp(None if old is None else old[0], float(v_r), dt, p.encoder_tau_s),
                        self._lp(None if old is None else old[1], float(v_l), dt, p.encoder_tau_s))

    def estimate(self) -> RadarSlip:
        p = self.params
        v = 0.0 if self._v is None else self._v
        tr = (0.0, 0.0) if self._tracks is None else self._tracks
        raw = tuple(min(1.0, max(-1.0, 1.0 - v / t)) if abs(t) > 1e-3 else 0.0 for t in tr)
        vm = 0.5 * (tr[0] + tr[1])
        mean = min(1.0, max(-1.0, 1.0 - v / vm)) if abs(vm) > 1e-3 else 0.0
        valid = abs(v) >= p.min_speed_mps and abs(vm) >= p.min_speed_mps and min(abs(t) for t in tr) > 0.05
        if valid:
            pub = raw if p.per_track else (mean, mean)
            self._held = (min(p.max_slip, max(p.min_slip, pub[0])), min(p.max_slip, max(p.min_slip, pub[1])))
        return RadarSlip(slip=self._held, raw=(raw[0], raw[1]), mean=mean, valid=valid, v_radar=v)
