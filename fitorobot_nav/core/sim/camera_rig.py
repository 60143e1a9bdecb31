"""The plant's two cameras as one sensor: the ground camera (VO) and the forward
pan camera (visual compass), sampled together every ``frame_period_s`` (the book: 0.2 s).

The localiser knows the cameras by their calibration (``localiser.vo.ground_camera``,
``localiser.vo.pan_camera``); the plant renders them with their TRUE geometry, the calibration
plus :class:`CalibrationErrorParams` (camera height Z, focal lengths, offset l), and with the
ground camera riding on the moving chassis of :mod:`fitorobot_nav.core.sim.suspension` (heave,
pitch and roll at every frame). ``CalibrationErrorParams.none()`` and ``suspension.enabled:
false`` give the book's idealisation: the localiser's geometry is the truth.

``ground_outages`` blank the ground camera for spans of simulation time (a covered lens, a
featureless patch filling the view): its frames are replaced by a uniform image through the
sensor, the pan camera is unaffected, and nobody tells the localiser, whose VO must find the
frames unusable from the images alone (score below ``min_score`` or template std below
``min_template_std``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.sim.cameras import CameraAttitude, CameraEffects, GroundCamera, PanCamera
from fitorobot_nav.core.sim.plant import PlantState
from fitorobot_nav.core.sim.suspension import Suspension, SuspensionParams
from fitorobot_nav.core.sim.textures import (
    GroundTexture,
    Panorama,
    PanoramaParams,
    TextureParams,
    make_ground_texture,
    make_panorama,
    make_photo_texture,
    read_texture_image,
)
from fitorobot_nav.core.vision.geometry import GroundCameraGeometry, PanCameraGeometry
from fitorobot_nav.params import check_choices


@dataclass(frozen=True)
class CalibrationErrorParams:
    """True camera geometry minus the localiser's calibration (the plant renders the truth).

    Defaults: the ground camera 5 mm closer to the ground than calibrated (sinkage into gravel
    and a tape-measured height, Assumption 3 of the book), l 5 mm longer, both focal lengths
    0.5 % longer (a checkerboard calibration of a consumer webcam). The VO then overestimates
    distance by (fx_true / fx_calib) (Z_calib / Z_true) - 1 = 1.5 %.
    """

    ground_height_m: float = field(default=-0.005, metadata={
        "range": (-0.5, 0.5), "doc": "true minus calibrated ground camera height Z [m]"})
    ground_focal_rel: float = field(default=0.005, metadata={
        "range": (-0.5, 0.5), "doc": "relative error of the ground camera focal lengths: true = calibrated (1 + this)"})
    ground_offset_m: float = field(default=0.005, metadata={
        "range": (-0.5, 0.5), "doc": "true minus calibrated camera offset l [m]"})
    pan_focal_rel: float = field(default=0.005, metadata={
        "range": (-0.5, 0.5), "doc": "relative error of the pan camera focal lengths: true = calibrated (1 + this)"})

    @staticmethod
    def none() -> CalibrationErrorParams:
        """A perfect calibration."""
        return CalibrationErrorParams(0.0, 0.0, 0.0, 0.0)

    def true_ground(self, calibrated: GroundCameraGeometry) -> GroundCameraGeometry:
        k = 1.0 + self.ground_focal_rel
        return dataclasses.replace(calibrated, height_m=calibrated.height_m + self.ground_height_m,
                                   fx=calibrated.fx * k, fy=calibrated.fy * k,
                                   offset_m=calibrated.offset_m + self.ground_offset_m)

    def true_pan(self, calibrated: PanCameraGeometry) -> PanCameraGeometry:
        k = 1.0 + self.pan_focal_rel
        return dataclasses.replace(calibrated, fx=calibrated.fx * k, fy=calibrated.fy * k)


OUTAGE_KINDS: tuple[str, ...] = ("covered", "featureless")
# Grey levels of a blanked frame: a covered lens gives the sensor's black level and its noise;
# a featureless patch (smooth sand, a puddle, a wall of fog) the mid grey a camera exposes it to.
COVERED_LEVEL = 4.0
FEATURELESS_LEVEL = 128.0
MAX_OUTAGE_S = 36000.0  # the longest run (--duration)


def normalise_spans(spans: Iterable[Sequence[float]], key: str = "ground_outages") -> tuple[tuple[float, float], ...]:
    """Time spans [start_s, end_s] checked (finite, 0 <= start < end <= MAX_OUTAGE_S), sorted, and
    overlapping or touching ones merged; a bad span raises ValueError naming ``key`` and the span."""
    if isinstance(spans, (str, bytes)) or not isinstance(spans, Iterable):
        raise ValueError(f"{key} must be a list of [start_s, end_s] spans, got {spans!r}")
    out: list[tuple[float, float]] = []
    for span in spans:
        try:
            a, b = (float(v) for v in span)
        except (TypeError, ValueError):
            raise ValueError(f"{key} span {span!r} must be [start_s, end_s]") from None
        if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b <= MAX_OUTAGE_S):
            raise ValueError(f"{key} span [{a:g}, {b:g}] out of range: need 0 <= start_s < end_s <= "
                             f"{MAX_OUTAGE_S:g}, both finite [s]")
        out.append((a, b))
    merged: list[tuple[float, float]] = []
    for a, b in sorted(out):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return tuple(merged)


@dataclass(frozen=True)
class CameraRigParams:
    enabled: str = field(default="auto", metadata={"choices": ("auto", "on", "off"), "doc": "render the cameras: auto = when the localiser uses vision"})
    frame_period_s: float = field(default=0.2, metadata={"range": (0.01, 10.0), "doc": "frame period of both cameras [s] (book: 0.2)"})
    texture_seed: int = field(default=0, metadata={"range": (0, 2**32 - 1), "doc": "seed of the procedural ground texture"})
    panorama_seed: int = field(default=0, metadata={"range": (0, 2**32 - 1), "doc": "seed of the procedural panorama"})
    ground_texture_image: str = field(default="", metadata={
        "doc": "ground photograph tiled (mirrored, seamless) instead of the terrain's procedural texture: "
               "a grayscale image file (relative to the working directory) or skimage:gravel|grass|brick "
               "(scikit-image's photographs); empty: procedural"})
    ground_texture_m_per_px: float = field(default=0.001, metadata={
        "range": (0.0001, 0.05), "doc": "ground size of one pixel of ground_texture_image [m] "
                                        "(skimage:gravel: stones of ~1.5 cm at 0.001)"})
    # vibrations of the downward camera grow with speed on rough ground (Section 3.3.1);
    # 60 px/(m/s)^2 makes sand and pavement lose matches around 0.8-1 m/s
    ground_effects: CameraEffects = field(default_factory=lambda: CameraEffects(vibration_blur_px_per_mps2=60.0))
    pan_effects: CameraEffects = field(default_factory=CameraEffects)
    calibration_error: CalibrationErrorParams = field(default_factory=CalibrationErrorParams, metadata={
        "doc": "true camera geometry minus the localiser's calibration"})
    suspension: SuspensionParams = field(default_factory=SuspensionParams, metadata={
        "doc": "the chassis the ground camera rides on (heave, pitch, roll)"})
    ground_outages: tuple[tuple[float, float], ...] = field(default=(), metadata={
        "doc": "spans [start_s, end_s] of simulation time in which the ground camera is blanked "
               "(ground_outage_kind; the pan camera is unaffected and the localiser is not told); "
               "0 <= start < end, sorted, overlapping spans merged; run --ground-camera-outage sets it"})
    ground_outage_kind: str = field(default="covered", metadata={
        "choices": OUTAGE_KINDS,
        "doc": f"a blanked ground frame: covered (a covered lens: black level {COVERED_LEVEL:g} plus the sensor "
               f"noise) or featureless (a uniform grey {FEATURELESS_LEVEL:g} patch through illumination and noise)"})

    def __post_init__(self) -> None:
        object.__setattr__(self, "ground_outages", normalise_spans(self.ground_outages))
        check_choices(self)

    def ground_blanked(self, t: float) -> bool:
        """Whether the ground camera is blanked at simulation time ``t`` [s] (start <= t < end),
        compared in integer nanoseconds as the frames are stamped (the plant's clock sums its
        steps: 4.999999999 is the frame stamped 5.0)."""
        t_ns = round(t * 1e9)
        return any(round(a * 1e9) <= t_ns < round(b * 1e9) for a, b in self.ground_outages)


@dataclass(frozen=True, eq=False)
class Scene:
    """The world the cameras see: built once (0.3-1 s) and shared, arrays read-only."""

    texture: GroundTexture
    panorama: Panorama


def make_scene(terrain_texture: str, params: CameraRigParams, cache_dir: Path | str | None = None) -> Scene:
    """The ground (the photograph if ``ground_texture_image`` is set, else the terrain's
    procedural texture) and the panorama; procedural arrays come from ``cache_dir`` if given."""
    if params.ground_texture_image:
        img = read_texture_image(params.ground_texture_image)
        texture = make_photo_texture(img, params.ground_texture_m_per_px, params.texture_seed,
                                     name=Path(params.ground_texture_image.split(":")[-1]).stem)
    else:
        texture = make_ground_texture(TextureParams(terrain=terrain_texture, seed=params.texture_seed), cache_dir)
    return Scene(texture, make_panorama(PanoramaParams(seed=params.panorama_seed), cache_dir))


class CameraRig:
    """Sensor: ``measure(state, rng) -> (ground image, pan image)``; ``advance(state, dt)`` moves
    the chassis every physics step (the plant node calls it)."""

    name = "cameras"

    def __init__(self, params: CameraRigParams, ground: GroundCameraGeometry, pan: PanCameraGeometry,
                 scene: Scene, b: float) -> None:
        self.period = params.frame_period_s
        self.calibrated = (ground, pan)
        err = params.calibration_error
        self.ground = GroundCamera(err.true_ground(ground), scene.texture, params.ground_effects)
        self.pan = PanCamera(err.true_pan(pan), scene.panorama, params.pan_effects)
        self.suspension = Suspension(params.suspension, b) if params.suspension.enabled else None
        self.b = b
        self.last_attitude: CameraAttitude | None = None  # of the last ground frame
        self.params = params
        # a blanked frame's noise comes from its own Generator (spawned from the camera's at the
        # first outage), so the camera stream, and every frame outside the outages, stays the
        # same as in the run without them
        self._outage_rng: np.random.Generator | None = None
        self.blanked_frames = 0

    def advance(self, state: PlantState, dt: float) -> None:
        if self.suspension is not None:
            v, w = state.real_velocities(self.b)
            self.suspension.step(state.pose, v, w, dt)

    def measure(self, state: PlantState, rng: np.random.Generator) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        v, w = state.real_velocities(self.b)
        att = None if self.suspension is None else self.suspension.camera_attitude(self.ground.geometry.offset_m)
        self.last_attitude = att
        ground = self.ground.render(state.pose, v, w, state.t, rng, attitude=att)
        pan = self.pan.render(state.pose, v, w, state.t, rng)
        if self.params.ground_blanked(state.t):
            if self._outage_rng is None:
                self._outage_rng = rng.spawn(1)[0]
            covered = self.params.ground_outage_kind == "covered"
            ground = self.ground.uniform_frame(COVERED_LEVEL if covered else FEATURELESS_LEVEL, state.t,
                                               self._outage_rng, lit=not covered)
            self.blanked_frames += 1
        return ground, pan
