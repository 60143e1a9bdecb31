"""What a localiser and a slip source are (issue 28): the protocols of the registry
(:mod:`fitorobot_nav.core.estimation.registry`) and the plain values they exchange with the node.

A :class:`Localiser` turns sensor readings into pose estimates; a :class:`SlipSource` into the
slip published on /slip. Each declares the sensor streams it consumes (:data:`SENSOR_INPUTS`:
``encoders``, ``imu``, ``radar``, ``ground_truth``, ``slip_sensor``; camera frames through
``camera`` / ``compass``) and handles them with plain values; the localiser node subscribes to
what they declare, converts the messages and publishes what the handlers return. A new
localiser is one class (on :class:`LocaliserBase`) and one line in :data:`LOCALISERS`; a new
slip source one class and one line in :data:`SLIP_SOURCES`.

Plain core code: no transport, no messages. The implementations are in
:mod:`fitorobot_nav.core.estimation.localisers`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.vision.odometry import VOResult

FloatArray = NDArray[np.float64]
SENSOR_INPUTS: tuple[str, ...] = ("encoders", "imu", "radar", "ground_truth", "slip_sensor")


@dataclass(frozen=True)
class PoseEstimate:
    """A pose on /odom: the pose, the body's forward speed and yaw rate, and the covariance as the
    localiser knows it (a full 3x3 ``pose_cov``, diagonal ``pose_var``, or none)."""

    pose: FloatArray
    v: float
    w: float
    pose_cov: FloatArray | None = None
    pose_var: tuple[float, float, float] | None = None
    twist_cov: FloatArray | None = None
    v_y: float = 0.0


@dataclass(frozen=True)
class SlipReading:
    """A slip on /slip (the signed slips (2.1), their covariance where a filter gives one)."""

    i_r: float
    i_l: float
    valid: bool
    v_vision: float = 0.0  # the ground camera's forward speed over the frame [m/s]
    covariance: tuple[float, float, float] = (0.0, 0.0, 0.0)  # var(i_r), var(i_l), cov(i_r, i_l)
    held: bool = False  # no measurement: the value kept, its variance growing


@dataclass(frozen=True)
class FrameReport:
    """What a camera frame pair gave: the VO's result, the rejections so far by reason, whether
    the frame's ground or pan match was not (fully) used and why, and the slip it measured."""

    vo: VOResult
    reject_counts: dict[str, int]
    flagged: bool
    reasons: tuple[str, str]  # why the ground and the pan match were not used ("": used)
    slip: SlipReading | None = None


class Localiser(Protocol):
    """Sensor readings in, pose estimates out. ``camera``: it takes ground frames (and pan
    frames with ``compass``); ``flush_frames_first``: a frame waiting for an encoder reading is
    processed before that reading (the filter is predicted to the frame's time first), else after
    the reading's pose is published."""

    @property
    def inputs(self) -> frozenset[str]: ...
    @property
    def camera(self) -> bool: ...
    @property
    def compass(self) -> bool: ...
    @property
    def flush_frames_first(self) -> bool: ...

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> tuple[PoseEstimate | None, SlipReading | None]: ...
    def on_imu(self, t: float, rate: float, variance: float) -> None: ...
    def on_radar(self, t: float, speed: float, variance: float) -> None: ...
    def on_ground_truth(self, pose: FloatArray, v: float, w: float) -> PoseEstimate | None: ...
    def on_frame(self, t: float, ground: NDArray[np.uint8], pan: NDArray[np.uint8] | None,
                 angles: FloatArray | None) -> FrameReport | None: ...


class SlipSource(Protocol):
    """Sensor readings in, /slip out (None: nothing to publish now). ``current`` is the slip wheel
    odometry may propagate with (None: none valid yet). The ``vision`` source is the localiser's
    own slip (its handlers publish nothing; the node publishes the localiser's readings)."""

    @property
    def inputs(self) -> frozenset[str]: ...
    @property
    def from_localiser(self) -> bool: ...

    def on_encoders(self, t: float, angles: FloatArray, v_r: float, v_l: float) -> SlipReading | None: ...
    def on_imu(self, t: float, rate: float, variance: float) -> None: ...
    def on_radar(self, t: float, speed: float, variance: float) -> SlipReading | None: ...
    def on_slip_sensor(self, t: float, i_r: float, i_l: float, valid: bool) -> SlipReading | None: ...
    def current(self) -> tuple[float, float] | None: ...
