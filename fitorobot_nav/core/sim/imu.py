"""A MEMS gyroscope as a robot like Fitorobot would carry it (the book's robot had none).

The defaults are the Analog Devices ADIS16470 data sheet (Rev. C, "Features"):
rate noise density 0.008 deg/s/sqrt(Hz) and in-run bias stability 8 deg/h. A gyro's
output per axis is ``omega + bias + white noise``:
- the white noise has the noise density N: a sample averaged over 1/f_s has std N sqrt(f_s),
  and the Allan deviation falls as N / sqrt(tau) (angle random walk, IEEE Std 952);
- the bias is a turn-on offset (std ``turn_on_bias_dps``, drawn once per run; the data sheet's
  repeatability figure is not in the excerpt we used, so 0.2 deg/s is an assumed typical
  MEMS value) plus a random walk with rate random walk K, whose Allan deviation rises as
  K sqrt(tau / 3). A pure random walk has no flicker floor: K is chosen so that the Allan
  curve's minimum, sqrt(2 N K / sqrt(3)), equals the data sheet's bias stability B, i.e.
  K = sqrt(3) B^2 / (2 N).
Only the angular rate is simulated; /imu marks orientation and linear acceleration as not
provided (covariance[0] = -1, sensor_msgs/Imu's convention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

DEG = math.pi / 180.0


@dataclass(frozen=True)
class GyroParams:
    rate_hz: float = field(default=100.0, metadata={"range": (1.0, 2000.0), "doc": "output rate of /imu [Hz]; a whole multiple of the physics rate (1 / plant.plant.dt)"})
    noise_density_dps_rthz: float = field(default=0.008, metadata={"range": (0.0, 10.0), "doc": "rate noise density N [deg/s/sqrt(Hz)] (ADIS16470: 0.008)"})
    bias_stability_dph: float = field(default=8.0, metadata={"range": (0.0, 10000.0), "doc": "in-run bias stability B [deg/h] (ADIS16470: 8); sets the bias random walk K = sqrt(3) B^2 / (2 N)"})
    turn_on_bias_dps: float = field(default=0.2, metadata={"range": (0.0, 10.0), "doc": "std of the turn-on bias, drawn once per run [deg/s] (assumed typical MEMS value)"})
    enabled: bool = field(default=True, metadata={"doc": "simulate the gyro and publish /imu"})

    @property
    def noise_density(self) -> float:
        """N [rad/s/sqrt(Hz)]."""
        return self.noise_density_dps_rthz * DEG

    @property
    def rate_random_walk(self) -> float:
        """K [rad/s/sqrt(s)], from the bias stability (see the module docstring)."""
        n = self.noise_density
        b = self.bias_stability_dph * DEG / 3600.0
        return math.sqrt(3.0) * b * b / (2.0 * n) if n > 0 else 0.0


class Gyro:
    """Three-axis rate gyro; ``measure(omega_true, rng)`` gives one sample per call."""

    def __init__(self, params: GyroParams, rng: np.random.Generator) -> None:
        self.params = params
        self.bias: NDArray[np.float64] = params.turn_on_bias_dps * DEG * rng.standard_normal(3)

    @property
    def sample_std(self) -> float:
        """Std of a sample's white noise [rad/s]."""
        return self.params.noise_density * math.sqrt(self.params.rate_hz)

    def measure(self, omega_true: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """One sample (the mean rate over the sample interval plus the errors)."""
        out: NDArray[np.float64] = self.measure_block(np.atleast_2d(omega_true), rng)[0]
        return out

    def measure_step(self, omega_start: float, omega_end: float, n: int,
                     rng: np.random.Generator) -> NDArray[np.float64]:
        """The n samples of one physics step, shape (n, 3): the yaw rate taken linear over the
        step (from its start to its end value), each sample the mean over its interval."""
        frac = (np.arange(n) + 0.5) / n
        true = np.zeros((n, 3))
        true[:, 2] = omega_start + frac * (omega_end - omega_start)
        return self.measure_block(true, rng)

    def measure_step_rates(self, omega_start: float, omega_end: float, n: int,
                           rng: np.random.Generator) -> list[tuple[float, float, float]]:
        """:meth:`measure_step` as n (x, y, z) tuples of plain floats: the same draws (one
        (n, 6) standard_normal) and the same IEEE operations in the same order (the walk's
        cumulative sum added to the bias, then the white noise), so the same values bit for
        bit and the same bias after; the plant calls it every physics step, where numpy's
        per-call overhead on (2, 3) arrays was four fifths of the cost."""
        p = self.params
        z = rng.standard_normal((n, 6)).tolist()
        walk = p.rate_random_walk * math.sqrt(1.0 / p.rate_hz)
        std = self.sample_std
        b0, b1, b2 = self.bias.tolist()
        d = omega_end - omega_start
        out: list[tuple[float, float, float]] = []
        c0 = c1 = c2 = 0.0
        for k, (e0, e1, e2, w0, w1, w2) in enumerate(z):
            s0, s1, s2 = walk * w0, walk * w1, walk * w2
            # np.cumsum: the first sum is the first step itself (not 0.0 + it: -0.0 stays)
            c0, c1, c2 = (s0, s1, s2) if k == 0 else (c0 + s0, c1 + s1, c2 + s2)
            # omega_true + bias + std z, omega_true = (0, 0, the linear yaw rate at the sample)
            out.append((0.0 + (b0 + c0) + std * e0, 0.0 + (b1 + c1) + std * e1,
                        (omega_start + (k + 0.5) / n * d) + (b2 + c2) + std * e2))
        if n > 0:
            self.bias = np.array([b0 + c0, b1 + c1, b2 + c2])
        return out

    def measure_block(self, omega_true: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """n samples at once, ``omega_true`` of shape (n, 3): the same process as n calls."""
        p = self.params
        n = omega_true.shape[0]
        dt = 1.0 / p.rate_hz
        z = rng.standard_normal((n, 6))
        steps = p.rate_random_walk * math.sqrt(dt) * z[:, 3:]
        # the bias during sample k is the walk after k steps (the first sample has one step)
        bias = self.bias + np.cumsum(steps, axis=0)
        self.bias = bias[-1].copy()
        out: NDArray[np.float64] = omega_true + bias + self.sample_std * z[:, :3]
        return out
