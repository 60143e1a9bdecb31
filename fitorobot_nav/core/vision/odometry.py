"""Visual odometry with visual compass (Section 3.2).

Per frame pair:

1. pan camera (method "vo-vc"): template match (3.1)-(3.6), column shift (3.12), heading
   increment ``dtheta = atan2(-Delta u, f_x^e)`` (3.13) (the minus: a CCW turn shifts the
   scene right, see :mod:`~fitorobot_nav.core.vision.geometry`);
2. ground camera: template match, displacement (3.7), metres (3.8); forward displacement
   ``Delta x = -Delta s Z / f_x^g`` (our columns run backwards, so forward motion gives
   ``Delta s < 0`` as in Fig. 3.9), lateral ``Delta y = Delta v Z / f_y^g``; method "vo" takes
   the heading from the ground camera, ``dtheta = atan2(Delta y, l)`` (3.10);
3. heading (3.11)/(3.14) and position (3.9).

Beyond the book (each switchable in :class:`MatcherParams`): the search window is centred on
the displacement predicted by the encoders (``predicted_forward_m``, ``predicted_dtheta``) or,
without them, by the last estimate (constant rate); with a prediction the window shrinks to
the template plus ``predicted_margin_px``; a peak on the window border triggers one
full-image retry; sub-pixel peak refinement by a parabolic fit.

Robustness: a frame whose peak correlation is below ``min_score`` (or whose template is
featureless) is *lost*; a displacement that differs from the median of the recent ones by more
than ``outlier_threshold_px`` is an *outlier* (the threshold filter of Section 3.3.1), unless
the encoder prediction vouches for it (the measurement lies between the recent displacement and
the encoders' prediction, within the threshold: a skid-steered turn starts there). Either way the displacement falls back to the
prediction (never NaN) and the pose covariance grows by the fallback's variance.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.vision.geometry import GroundCameraGeometry, PanCameraGeometry
from fitorobot_nav.core.vision.matching import (
    Match,
    Rect,
    match,
    rotated_template,
    template_rect,
    window_rect,
)
from fitorobot_nav.params import check_choices

METHODS: tuple[str, ...] = ("vo", "vo-vc")
PLACEMENTS: tuple[str, ...] = ("centred", "motion")
VOUCH_RULES: tuple[str, ...] = ("near", "between")
# Why a match was not used, as counted in VOResult.reject_counts and the diagnostics.
REJECT_REASONS: tuple[str, ...] = ("lost", "outlier", "ambiguous", "flat_peak", "encoder", "forward_backward",
                                   "lateral")
U8 = NDArray[np.uint8]


@dataclass(frozen=True)
class MatcherParams:
    """Template matching and filtering for one camera (Sections 3.2.5 and 3.3.1)."""

    template_factor: float = field(default=3.0, metadata={"range": (1.0, 50.0),
                                                          "doc": "rho^q: template side H / rho^q (3.16)"})
    window_factor: float = field(default=1.2, metadata={"range": (1.0, 50.0),
                                                        "doc": "lambda^q: search window W/lambda x H/lambda (3.17)"})
    predicted_margin_px: int = field(default=24, metadata={
        "range": (0, 4096), "doc": "with a prediction, window = template +- this margin [px]; 0: (3.17) size"})
    center_on_prediction: bool = field(default=True, metadata={
        "doc": "centre the window on the predicted displacement (False: on the image centre, as the book)"})
    full_image: bool = field(default=False, metadata={"doc": "match over the whole image (no window)"})
    retry_full_on_border: bool = field(default=True, metadata={
        "doc": "retry over the whole image when the peak lies on the window border or is below min_score"})
    derotate: bool = field(default=True, metadata={
        "doc": "rotate the template by the predicted turn before matching (ground camera)"})
    subpixel: bool = field(default=True, metadata={"doc": "parabolic sub-pixel peak refinement"})
    subpixel_half_width: int = field(default=1, metadata={
        "range": (1, 20),
        "doc": "sub-pixel parabola through the peak and this many pixels on each side (1: the 3-point fit; "
               "more: least squares, steadier on the broad peaks of blurred images)"})
    min_score: float = field(default=0.45, metadata={"range": (-1.0, 1.0),
                                                    "doc": "peak correlation (3.6) below which the frame is lost"})
    min_template_std: float = field(default=1.5, metadata={
        "range": (0.0, 128.0), "doc": "template grey-level std below which the frame is lost (featureless)"})
    outlier_filter: bool = field(default=True, metadata={"doc": "threshold filter of Section 3.3.1"})
    outlier_threshold_px: float = field(default=12.0, metadata={
        "range": (0.0, 4096.0), "doc": "max. deviation from the recent displacements [px]"})
    outlier_history: int = field(default=3, metadata={"range": (1, 100),
                                                      "doc": "number of recent displacements compared with"})
    outlier_vouch: str = field(default="between", metadata={
        "choices": VOUCH_RULES,
        "doc": "the encoders vouch for a change the threshold filter flags when the measurement is within "
               "the threshold of their prediction (near), or of the span from the recent displacement to "
               "their prediction (between: a skid-steered turn starts somewhere between the two)"})
    max_consecutive_outliers: int = field(default=3, metadata={
        "range": (1, 1000), "doc": "after this many rejections in a row the measurement is accepted"})
    match_sigma_px: float = field(default=0.5, metadata={"range": (0.0, 100.0),
                                                         "doc": "std of a good match [px] (covariance)"})
    # ---- placement (beyond the book) ----
    placement: str = field(default="motion", metadata={
        "choices": PLACEMENTS,
        "doc": "template centred in the previous image (3.15), or, when the predicted shift would carry "
               "the centred template's match (plus the window margin) out of the image, moved against "
               "the motion by the excess, towards the trailing edge (the largest measurable shift becomes "
               "the image size minus the template, not half of it)"})
    placement_edge_px: int = field(default=2, metadata={
        "range": (0, 1024), "doc": "motion placement keeps the template this far from the image edge [px]"})
    motion_template_px: int = field(default=160, metadata={
        "range": (0, 4096),
        "doc": "with placement motion: the template's largest side [px] (0: the (3.16) side H / rho^q). Along "
               "an axis with a prediction the side is what the predicted shift leaves room for (image - 2 edge "
               "- margin - the shift), capped here and never below H / rho^q; without a prediction H / rho^q. "
               "A larger template averages the blur and the noise of a low-contrast ground over more texture"})
    # ---- integrity checks (beyond the book); a rejected match falls back to the prediction ----
    max_second_peak_ratio: float = field(default=0.9, metadata={
        "range": (0.0, 1.0),
        "doc": "reject as ambiguous when the best correlation away from the peak's hill exceeds this "
               "fraction of the peak (repetitive texture); 1: off"})
    min_peak_curvature: float = field(default=0.0, metadata={
        "range": (0.0, 2.0),
        "doc": "reject as a flat peak when the correlation's curvature at the peak (2 r0 - r-1 - r+1) is "
               "below this along either axis; 0: off"})
    encoder_gate: bool = field(default=True, metadata={
        "doc": "reject a match that disagrees with the encoder prediction by more than the gate"})
    encoder_gate_px: float = field(default=1.5, metadata={
        "range": (0.0, 4096.0), "doc": "constant part of the encoder gate per axis [px]"})
    encoder_gate_sigmas: float = field(default=3.0, metadata={
        "range": (0.0, 100.0), "doc": "the gate grows by this many stds of the prediction (slip uncertainty)"})
    forward_backward_px: float = field(default=0.0, metadata={
        "range": (0.0, 100.0),
        "doc": "match the found patch back into the previous image: reject when it lands farther than "
               "this from the template [px]; 0: off"})

    def __post_init__(self) -> None:
        check_choices(self)


def _ground_defaults() -> MatcherParams:
    # the class defaults are the ground camera's (an overlay of `vo.ground` starts from them);
    # the integrity defaults were chosen on `fitorobot-nav experiment vo-speed` (docs/vision.md)
    return MatcherParams(template_factor=3.0, window_factor=1.2, predicted_margin_px=24, outlier_threshold_px=12.0)


def _pan_defaults() -> MatcherParams:
    # The distant scene is self-similar (trees, poles): a false peak inside a small window can
    # reach 0.7, true matches score > 0.9, hence the higher threshold (a miss retries the whole image).
    # The integrity checks stay off on the compass (its keyframe and min_score guard it).
    return MatcherParams(template_factor=4.0, window_factor=1.7, predicted_margin_px=20, outlier_threshold_px=15.0,
                         min_score=0.8, placement="centred", max_second_peak_ratio=1.0, encoder_gate=False)


@dataclass(frozen=True)
class VOParams:
    """Visual odometry (+ visual compass) parameters."""

    method: str = field(default="vo-vc", metadata={
        "choices": METHODS, "doc": "heading from the ground camera (3.10) or the pan camera (3.13)"})
    ground_camera: GroundCameraGeometry = field(default_factory=GroundCameraGeometry,
                                                metadata={"doc": "ground camera geometry"})
    pan_camera: PanCameraGeometry = field(default_factory=PanCameraGeometry, metadata={"doc": "pan camera geometry"})
    ground: MatcherParams = field(default_factory=_ground_defaults,
                                  metadata={"doc": "matcher of the ground camera (rho^g = 3, lambda^g = 1.2)"})
    pan: MatcherParams = field(default_factory=_pan_defaults,
                               metadata={"doc": "matcher of the pan camera (rho^e = 4, lambda^e = 1.7)"})
    position_heading: str = field(default="exact", metadata={
        "choices": ("book", "midpoint", "exact"),
        "doc": "(3.9) with theta(k) as the book, with the mean heading, or the exact rigid-motion "
               "inversion of the camera offset l"})
    pan_keyframe_px: float = field(default=60.0, metadata={
        "range": (0.0, 1000.0),
        "doc": "visual compass against a keyframe, renewed when the scene has shifted this far [px]; "
               "0: consecutive frames as in the book (beyond the book: per-frame sub-pixel errors then "
               "stop accumulating while the heading is steady)"})
    lost_sigma_forward_m: float = field(default=0.01, metadata={
        "range": (0.0, 10.0), "doc": "std of a fallback forward displacement, constant part [m]"})
    lost_sigma_dtheta: float = field(default=0.01, metadata={
        "range": (0.0, 10.0), "doc": "std of a fallback heading increment, constant part [rad]"})
    lost_sigma_fraction: float = field(default=0.2, metadata={
        "range": (0.0, 10.0), "doc": "std of a fallback displacement, proportional part"})
    prediction_sigma_fraction: float = field(default=0.15, metadata={
        "range": (0.0, 10.0),
        "doc": "std of an encoder prediction as a fraction of it, when the caller gives no std (encoder gate)"})
    prediction_slip_prior: float = field(default=0.1, metadata={
        "range": (0.0, 1.0), "doc": "slip std assumed by the localiser's encoder gate before vision measured it"})
    prediction_slip_fraction: float = field(default=0.1, metadata={
        "range": (0.0, 10.0), "doc": "the gate's slip std grows by this fraction of the estimated slip"})
    prediction_slip_min: float = field(default=0.01, metadata={
        "range": (0.0, 1.0),
        "doc": "lower bound of the gate's slip std (the slip drifts between frames: about 0.01 over the "
               "median's lag on grass)"})
    prediction_slip_history: int = field(default=5, metadata={
        "range": (3, 1000),
        "doc": "the localiser predicts the next frame with the median slip of this many recent accepted "
               "frames (their spread sizes the gate)"})
    prediction_turn_learn: bool = field(default=True, metadata={
        "doc": "scale the encoders' predicted turn by the learnt ratio of the measured to the predicted "
               "turn, and widen the encoder gate by its spread (beyond the book; the book profile turns "
               "it off)"})
    prediction_turn_prior: float = field(default=0.3, metadata={
        "range": (0.0, 10.0),
        "doc": "std of the ratio of the measured to the encoder-predicted turn before vision measured it: "
               "a skid-steered robot turns less than its track speed difference says (docs/plant.md: "
               "effective gauge about 1.5 b on sand, a third less turn), so the gate must not reject "
               "the camera for that"})
    prediction_turn_min: float = field(default=0.03, metadata={
        "range": (0.0, 10.0), "doc": "lower bound of the turn ratio's std once measured"})
    prediction_turn_min_rad: float = field(default=0.005, metadata={
        "range": (0.0, 1.0), "doc": "a frame measures the turn ratio when the encoders predict at least this turn [rad]"})
    prediction_turn_history: int = field(default=5, metadata={
        "range": (3, 1000),
        "doc": "the localiser scales the encoders' turn by the median ratio of this many recent turning "
               "frames (their spread sizes the gate)"})

    def __post_init__(self) -> None:
        check_choices(self)


@dataclass(frozen=True, eq=False)
class VOResult:
    """One VO step. Displacements are those used (after the outlier/lost fallbacks)."""

    x: float
    y: float
    theta: float
    forward_m: float  # Delta x of (3.8)/(3.9)
    lateral_m: float  # Delta y of (3.8)
    dtheta: float  # (3.10) or (3.13)
    ds_px: float  # measured Delta s (3.7), 0 if not measured
    dv_px: float  # measured Delta v (3.7)
    du_px: float  # measured Delta u (3.12)
    ground_score: float  # peak of (3.6); -1 if not measured
    pan_score: float
    ground_lost: bool
    pan_lost: bool
    lost: bool  # any camera the method uses is lost (its displacement is the prediction)
    ground_outlier: bool
    pan_outlier: bool
    ground_retried: bool  # full-image retry after a border peak
    pan_retried: bool
    first_frame: bool  # no previous image: nothing measured
    lost_count: int  # cumulative since reset
    outlier_count: int
    covariance: NDArray[np.float64]  # 3x3 pose covariance (read-only)
    compute_time_s: float
    ground_reject: str = ""  # why the ground match was not used (one of REJECT_REASONS), "" if used
    pan_reject: str = ""
    ground_template: tuple[int, int] = (0, 0)  # top-left (s, v) of the ground template in the previous image
    ground_template_size: tuple[int, int] = (0, 0)  # its (width, height) [px]
    reject_counts: Mapping[str, int] = field(default_factory=dict)  # cumulative per reason, both cameras
    # What the cameras measured this frame, before any fallback (None: not measured), for a filter
    # that takes the measurements themselves (core/estimation/fused.py): the ground camera's centre point (l, 0)
    # displacement (3.8) in the previous robot frame, scaled by the camera's calibration, and the
    # compass's heading change (3.13) against its reference image (the keyframe, or the previous frame)
    camera_forward_m: float | None = None
    camera_lateral_m: float | None = None
    compass_dtheta: float | None = None
    compass_keyed: bool = False  # compass_dtheta is against the keyframe (else against the previous frame)
    compass_key_renewed: bool = False  # this frame's pan image became the next keyframe
    ground_curvature: float = 0.0  # the match peak's curvature (min over the axes; 0: not computed)
    ground_second_ratio: float = 0.0  # best correlation off the peak's hill over the peak's

    @property
    def pose(self) -> NDArray[np.float64]:
        return np.array([self.x, self.y, self.theta])


@dataclass
class _Channel:
    """Per-camera state: previous image, recent accepted rates, outlier run."""

    prev: U8 | None = None
    rates: deque = field(default_factory=lambda: deque(maxlen=100))  # type: ignore[type-arg]
    last_rate: tuple[float, float] | None = None
    last_ok: bool = False
    run: int = 0
    gate_run: int = 0  # encoder-gate rejections in a row


def _median_rate(ch: _Channel, n: int) -> tuple[float, float] | None:
    if not ch.rates:
        return None
    recent = list(ch.rates)[-n:]
    return float(np.median([r[0] for r in recent])), float(np.median([r[1] for r in recent]))


@dataclass(frozen=True)
class _Predictions:
    """Constant-rate predictions from the recent accepted displacements (px/s and px over dt)."""

    hist_g: tuple[float, float] | None  # median recent ground rate (Delta s, Delta v) [px/s]
    hist_p: tuple[float, float] | None  # median recent pan rate (Delta u, 0) [px/s]
    hist_g_px: tuple[float, float] | None  # the same over dt [px]
    hist_p_px: tuple[float, float] | None
    last_g: tuple[float, float] | None  # last accepted ground displacement, rescaled to dt [px]
    last_p: tuple[float, float] | None


@dataclass(frozen=True)
class _PanStep:
    """What the visual compass measured this frame."""

    du: float = 0.0  # Delta u (3.12), per frame [px]
    score: float = -1.0
    lost: bool = False
    outlier: bool = False
    retried: bool = False
    dtheta: float | None = None  # (3.13) if accepted
    reject: str = ""  # one of REJECT_REASONS, "" if used
    relative: float | None = None  # (3.13) against the reference image (keyframe or previous frame), if accepted
    keyed: bool = False


@dataclass(frozen=True)
class _GroundStep:
    """What the ground camera measured this frame."""

    ds: float = 0.0  # (3.7) [px]
    dv: float = 0.0
    score: float = -1.0
    lost: bool = False
    outlier: bool = False
    retried: bool = False
    forward_m: float | None = None  # (3.8) if accepted, of the camera's centre point (l, 0)
    lateral_m: float | None = None
    reject: str = ""
    template: tuple[int, int] = (0, 0)
    template_size: tuple[int, int] = (0, 0)
    curvature: float = 0.0
    second_ratio: float = 0.0


@dataclass(frozen=True)
class _Step:
    """The displacement integrated this frame, after the fallbacks."""

    forward_m: float
    lateral_m: float
    dtheta: float
    ground_fallback: bool  # forward_m is a prediction
    heading_fallback: bool  # dtheta is a prediction


def _shift_of_point(p: tuple[float, float], forward_m: float | None, dtheta: float | None,
                    zu: float, zv: float) -> tuple[float | None, float | None]:
    """Predicted (Delta s, Delta v) (3.7) of the ground point ``p`` (robot frame) for a forward
    move along an arc and a turn; None along an axis without a prediction.

    The robot moves by t = d (cos(dth/2), sin(dth/2)) and turns by dth; the point is then
    at p' = R(-dth) (p - t) and the image content shifts by p - p' (rows: +y, columns: -x).
    """
    if forward_m is None and dtheta is None:
        return None, None
    d, a = forward_m or 0.0, dtheta or 0.0
    c, s = math.cos(a), math.sin(a)
    tx, ty = d * math.cos(0.5 * a), d * math.sin(0.5 * a)
    qx, qy = p[0] - tx, p[1] - ty
    px_, py_ = c * qx + s * qy, -s * qx + c * qy
    ds = -(p[0] - px_) / zu
    dv = (p[1] - py_) / zv
    # an axis whose driving prediction is missing stays unpredicted (as the centred window did)
    return (ds if forward_m is not None else None), (dv if dtheta is not None else None)


def _centre_displacement(pt: tuple[float, float], pc: tuple[float, float], fwd_t: float, lat_t: float,
                         dtheta: float | None) -> tuple[float, float]:
    """The displacement (forward, lateral) [m] that the point ``pc`` would have shown, given the
    displacement of the point ``pt`` and the rigid motion's turn.

    The matched point ``pt`` (old robot frame) is at pt' = pt - (fwd_t, lat_t) in the new frame;
    pt = t + R(dth) pt' gives the translation t, and pc' = R(-dth) (pc - t). Without a turn
    from elsewhere (method "vo") the turn is (3.10) of pc's displacement, found by fixed-point
    iteration. For pt = pc this is the identity.
    """
    if pt == pc:
        return fwd_t, lat_t
    ptx, pty = pt[0] - fwd_t, pt[1] - lat_t
    dth = dtheta if dtheta is not None else math.atan2(lat_t, pt[0])
    fwd, lat = fwd_t, lat_t
    for _ in range(1 if dtheta is not None else 4):
        c, s = math.cos(dth), math.sin(dth)
        tx, ty = pt[0] - (c * ptx - s * pty), pt[1] - (s * ptx + c * pty)
        qx, qy = pc[0] - tx, pc[1] - ty
        fwd, lat = pc[0] - (c * qx + s * qy), pc[1] - (-s * qx + c * qy)
        if dtheta is None:
            dth = math.atan2(lat, pc[0])  # (3.10)
    return fwd, lat


def _vouched(rule: str, meas: float, hist: float, enc: float, thr: float) -> bool:
    """The encoders vouch for a change the threshold filter flagged: the measurement is within
    ``thr`` of their prediction ("near"), or of the span from the recent rate to it ("between").

    Why "between": a skid-steered robot turns less than its tracks' speed difference says (by a
    ratio learnt only after a few turning frames, docs/vision.md), so at the start of a turn
    the true shift lies between the constant-rate prediction and the encoders' one, and can be
    farther than ``thr`` from both (S-shape: compass 26 px, history 7.5 px, encoders 44 px).
    """
    if rule == "between":
        return min(hist, enc) - thr <= meas <= max(hist, enc) + thr
    return abs(meas - enc) <= thr


def _match_back(prev: U8, curr: U8, tmpl: Rect, m: Match, margin: int = 4) -> tuple[float, float] | None:
    """Forward-backward check: the patch of ``curr`` at the match, matched back into ``prev``
    near the template; returns its (Delta s, Delta v) (about -(m.ds, m.dv) if consistent)."""
    h, w = curr.shape[:2]
    s0, v0 = int(round(tmpl.s - m.ds)), int(round(tmpl.v - m.dv))
    if not (0 <= s0 <= w - tmpl.w and 0 <= v0 <= h - tmpl.h):
        return None
    back = Rect(s0, v0, tmpl.w, tmpl.h)
    win = Rect(max(0, tmpl.s - margin), max(0, tmpl.v - margin), 0, 0)
    win = Rect(win.s, win.v, min(w - win.s, tmpl.w + 2 * margin), min(h - win.v, tmpl.h + 2 * margin))
    mb = match(curr, prev, back, win, True)
    return mb.ds, mb.dv  # the back patch sits where the template's content went: about -(m.ds, m.dv)


class VisualOdometry:
    """Incremental VO / VO+VC localiser (Section 3.2.4)."""

    def __init__(self, params: VOParams | None = None) -> None:
        self.params = params or VOParams()
        g, p = self.params.ground_camera, self.params.pan_camera
        self._tg = template_rect(g.width, g.height, self.params.ground.template_factor)
        self._tp = template_rect(p.width, p.height, self.params.pan.template_factor)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, pose: tuple[float, float, float] | NDArray[np.float64] = (0.0, 0.0, 0.0),
              covariance: NDArray[np.float64] | None = None) -> None:
        """Restart at ``pose`` (forgets the previous images and the displacement history)."""
        self._q = np.array(pose, dtype=float).reshape(3)
        self._P = np.zeros((3, 3)) if covariance is None else np.array(covariance, dtype=float).reshape(3, 3)
        self._g = _Channel()
        self._p = _Channel()
        self._lost = 0
        self._outliers = 0
        self._rejects: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self._key: U8 | None = None  # pan keyframe, its heading and the shift seen last frame
        self._key_theta = 0.0
        self._key_du = 0.0

    @property
    def pose(self) -> NDArray[np.float64]:
        return self._q.copy()

    # ------------------------------------------------------------------ matching
    def _match(self, mp: MatcherParams, prev: U8, curr: U8, tmpl: Rect,
               pred: tuple[float | None, float | None] | None, image_angle: float = 0.0) -> tuple[Match, bool]:
        """Match in the window around the prediction, retrying the whole image if needed."""
        h, w = curr.shape[:2]
        stats = mp.max_second_peak_ratio < 1.0 or mp.min_peak_curvature > 0.0
        full = Rect(0, 0, w, h)
        if mp.full_image:
            win = full
        else:
            centre = pred if (pred is not None and mp.center_on_prediction) else (None, None)
            win = window_rect(w, h, mp.window_factor, tmpl, centre, mp.predicted_margin_px)
        t = rotated_template(prev, tmpl, image_angle) if (mp.derotate and abs(image_angle) > 1e-3) else None
        m = match(prev, curr, tmpl, win, mp.subpixel, t, stats, mp.subpixel_half_width)
        retried = False
        if (m.at_border or m.score < mp.min_score) and mp.retry_full_on_border and win != full:
            m2 = match(prev, curr, tmpl, full, mp.subpixel, t, stats, mp.subpixel_half_width)
            retried = True
            if m2.score > m.score:
                m = m2
        return m, retried

    @staticmethod
    def _integrity(mp: MatcherParams, m: Match, enc: tuple[float | None, float | None],
                   gate: tuple[float, float], prev: U8, curr: U8, tmpl: Rect, lateral_only: bool = False) -> str:
        """The integrity checks beyond the score: the reason for rejecting ``m``, or "".

        ``enc`` is the predicted shift (encoders, and the compass for Delta v), ``gate`` its
        bound per axis [px]. With ``lateral_only`` (the compass measured the turn) a match
        off only along Delta v gives "lateral": its forward component is kept.
        """
        if mp.max_second_peak_ratio < 1.0 and m.second_score > mp.max_second_peak_ratio * m.score:
            return "ambiguous"
        if mp.min_peak_curvature > 0.0 and min(m.curvature_s, m.curvature_v) < mp.min_peak_curvature:
            return "flat_peak"
        if mp.forward_backward_px > 0.0:
            back = _match_back(prev, curr, tmpl, m)
            if back is None or math.hypot(back[0] + m.ds, back[1] + m.dv) > mp.forward_backward_px:
                return "forward_backward"
        if mp.encoder_gate:
            # normalised disagreement per axis; the gate is the ellipse with these half-axes
            q = [0.0 if e is None else abs(meas - e) / max(gate[k], 1e-9)
                 for k, (meas, e) in enumerate(zip((m.ds, m.dv), enc))]
            if q[0] > 1.0 or (q[0] * q[0] + q[1] * q[1] > 1.0 and q[0] >= q[1]):
                return "encoder"
            if q[0] * q[0] + q[1] * q[1] > 1.0:
                # mostly the lateral component disagrees: with the compass it is replaced by the
                # prediction and the forward one kept
                return "lateral" if lateral_only else "encoder"
        return ""

    def _filter(self, mp: MatcherParams, ch: _Channel, meas: tuple[float, float], dt: float,
                hist_pred: tuple[float, float] | None, enc_pred: tuple[float | None, float | None]) -> bool:
        """Threshold filter of Section 3.3.1: True if ``meas`` is an outlier."""
        if not mp.outlier_filter or hist_pred is None:
            return False
        thr = mp.outlier_threshold_px
        for k in (0, 1):
            ref = hist_pred[k]
            if abs(meas[k] - ref) > thr:
                e = enc_pred[k]
                if e is not None and _vouched(mp.outlier_vouch, meas[k], ref, e, thr):
                    continue  # the encoders vouch for the change
                if ch.run >= mp.max_consecutive_outliers:
                    return False  # persistent change: accept it (history is reset by the caller)
                return True
        return False

    # ------------------------------------------------------------------ update
    def update(self, ground_img: U8, pan_img: U8 | None, dt: float,
               predicted_forward_m: float | None = None, predicted_dtheta: float | None = None,
               predicted_sigma_forward_m: float | None = None,
               predicted_sigma_dtheta: float | None = None) -> VOResult:
        """Process the next frame(s); ``dt`` is the time since the previous frame [s].

        ``predicted_forward_m`` / ``predicted_dtheta`` (e.g. from the encoders over dt) centre
        the search windows and replace lost or outlier displacements; without them the last
        estimate (constant rate) is used. ``predicted_sigma_*`` are their stds (e.g. from the
        slip's uncertainty); they size the encoder gate (default: ``prediction_sigma_fraction``
        of the prediction).

        The steps, each a method below: the predictions (:meth:`_predictions`), the pan
        camera's heading (:meth:`_pan_step`), the ground camera's displacement
        (:meth:`_ground_step`), the fallbacks for what was not measured (:meth:`_fallback`),
        the integration (:meth:`_integrate`), the covariance (:meth:`_propagate_covariance`)
        and keeping the images for the next frame (:meth:`_remember`).
        """
        t0 = time.perf_counter()
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        vc = self.params.method == "vo-vc"
        if vc and pan_img is None:
            raise ValueError("method 'vo-vc' needs the pan camera image")
        first = self._g.prev is None or (vc and self._p.prev is None)

        pred = self._predictions(dt)
        pan = _PanStep(lost=first)
        if vc and not first:
            assert pan_img is not None
            pan = self._pan_step(pan_img, dt, pred, predicted_dtheta, predicted_sigma_dtheta)
        ground = _GroundStep(lost=first)
        if not first:
            ground = self._ground_step(ground_img, dt, pred, pan.dtheta, predicted_forward_m, predicted_dtheta,
                                       predicted_sigma_forward_m, predicted_sigma_dtheta)
        step = self._fallback(ground, pan, pred, dt, predicted_forward_m, predicted_dtheta)
        fwd_pos, c, s = self._integrate(step)
        self._propagate_covariance(step, fwd_pos, c, s)
        renewed = self._remember(ground_img, pan_img, pan.dtheta)

        return self._result(ground, pan, step, fwd_pos, first, renewed, t0)

    def _result(self, ground: _GroundStep, pan: _PanStep, step: _Step, fwd_pos: float, first: bool,
                renewed: bool, t0: float) -> VOResult:
        """Count the frame's rejections and return what it measured and integrated."""
        vc = self.params.method == "vo-vc"
        lost = ground.lost or (pan.lost if vc else False)
        if not first:
            self._lost += int(lost)
            self._outliers += int(ground.outlier) + int(pan.outlier)
            for why in (ground.reject, pan.reject if vc else ""):
                if why:
                    self._rejects[why] += 1
        cov = self._P.copy()
        cov.setflags(write=False)
        return VOResult(
            x=float(self._q[0]), y=float(self._q[1]), theta=float(self._q[2]),
            forward_m=float(fwd_pos), lateral_m=float(step.lateral_m), dtheta=float(step.dtheta),
            ds_px=float(ground.ds), dv_px=float(ground.dv), du_px=float(pan.du),
            ground_score=float(ground.score), pan_score=float(pan.score),
            ground_lost=bool(ground.lost), pan_lost=bool(pan.lost and vc), lost=bool(lost),
            ground_outlier=bool(ground.outlier), pan_outlier=bool(pan.outlier),
            ground_retried=bool(ground.retried), pan_retried=bool(pan.retried), first_frame=bool(first),
            lost_count=self._lost, outlier_count=self._outliers, covariance=cov,
            compute_time_s=time.perf_counter() - t0,
            ground_reject=ground.reject, pan_reject=pan.reject if vc else "", ground_template=ground.template,
            ground_template_size=ground.template_size,
            reject_counts=dict(self._rejects),
            camera_forward_m=ground.forward_m, camera_lateral_m=ground.lateral_m if ground.reject == "" else None,
            compass_dtheta=pan.relative, compass_keyed=pan.keyed, compass_key_renewed=renewed,
            ground_curvature=ground.curvature, ground_second_ratio=ground.second_ratio,
        )

    # ------------------------------------------------------------------ steps of update
    def _predictions(self, dt: float) -> _Predictions:
        """The constant-rate predictions from the recent accepted displacements [px over dt]."""
        prm = self.params
        hist_g = _median_rate(self._g, prm.ground.outlier_history)
        hist_p = _median_rate(self._p, prm.pan.outlier_history)
        return _Predictions(
            hist_g=hist_g, hist_p=hist_p,
            hist_g_px=None if hist_g is None else (hist_g[0] * dt, hist_g[1] * dt),
            hist_p_px=None if hist_p is None else (hist_p[0] * dt, 0.0),
            last_g=None if (self._g.last_rate is None or not self._g.last_ok) else (
                self._g.last_rate[0] * dt, self._g.last_rate[1] * dt),
            last_p=None if (self._p.last_rate is None or not self._p.last_ok) else (self._p.last_rate[0] * dt, 0.0))

    def _pan_step(self, pan_img: U8, dt: float, pred: _Predictions, predicted_dtheta: float | None,
                  predicted_sigma_dtheta: float | None) -> _PanStep:
        """Visual compass: match, lost test, integrity checks, threshold filter, heading
        increment (3.12)-(3.13)."""
        prm, pg = self.params, self.params.pan_camera
        assert self._p.prev is not None
        enc_du = None if predicted_dtheta is None else pg.column_shift(predicted_dtheta)
        pred_p: tuple[float | None, float | None] | None = (enc_du, 0.0) if enc_du is not None else (
            None if pred.last_p is None else (pred.last_p[0], 0.0))
        keyed = prm.pan_keyframe_px > 0 and self._key is not None
        du_key = 0.0
        ref = self._p.prev
        base_du = 0.0
        if keyed:
            assert self._key is not None
            # match against the keyframe: the predicted shift is the key's plus this frame's
            ref = self._key
            base_du = pg.column_shift(float(self._q[2]) - self._key_theta)
            pred_k = None if pred_p is None or pred_p[0] is None else (base_du + pred_p[0], 0.0)
            m, retried = self._match(prm.pan, self._key, pan_img, self._tp, pred_k)
            du_key = m.ds
        else:
            m, retried = self._match(prm.pan, self._p.prev, pan_img, self._tp, pred_p)
        reject = ""
        if m.score < prm.pan.min_score or m.template_std < prm.pan.min_template_std:
            reject = "lost"
        else:
            sig = (predicted_sigma_dtheta if predicted_sigma_dtheta is not None
                   else prm.prediction_sigma_fraction * abs(predicted_dtheta or 0.0))
            gate = prm.pan.encoder_gate_px + prm.pan.encoder_gate_sigmas * pg.fx * sig
            enc_k = None if enc_du is None else (base_du if keyed else 0.0) + enc_du
            reject = self._integrity(prm.pan, m, (enc_k, None), (gate, gate), ref, pan_img, self._tp)
        if keyed:
            m = replace(m, ds=du_key - self._key_du)  # the per-frame shift, for the filter and the history
        if not reject and self._filter(prm.pan, self._p, (m.ds, 0.0), dt, pred.hist_p_px, (enc_du, 0.0)):
            reject = "outlier"
        dth: float | None = None
        rel: float | None = None
        if not reject:
            if keyed:  # (3.13) relative to the keyframe
                rel = math.atan2(-du_key, pg.fx)
                dth = self._key_theta + rel - float(self._q[2])
                self._key_du = du_key
            else:
                dth = rel = math.atan2(-m.ds, pg.fx)  # (3.13), sign: CCW shifts the scene right
        lost, outlier = reject == "lost", reject == "outlier"
        self._account(self._p, prm.pan, (m.ds / dt, 0.0), reject != "" and not outlier, outlier)
        return _PanStep(du=m.ds, score=m.score, lost=lost, outlier=outlier, retried=retried, dtheta=dth,
                        reject=reject, relative=rel, keyed=keyed)

    def _ground_template(self, pred_shift: tuple[float | None, float | None]) -> Rect:
        """The ground template: centred (3.15), or with ``placement: motion`` as large as the
        predicted shift leaves room for (up to ``motion_template_px``) and moved against the
        predicted shift by as much as its predicted match would leave the image (with the
        search margin): centred at moderate speeds, at the trailing edge at high ones."""
        mp, g, t = self.params.ground, self.params.ground_camera, self._tg
        if mp.placement != "motion":
            return t
        e, margin = mp.placement_edge_px, mp.predicted_margin_px

        def side(shift: float | None, size: int, book: int) -> int:
            if shift is None or mp.motion_template_px <= book:
                return book
            # the template, its predicted match and the search margin must fit in the image
            return int(min(mp.motion_template_px, max(book, size - 2 * e - margin - math.ceil(abs(shift)))))

        def place(shift: float | None, size: int, side: int) -> int:
            t0 = int(round(size / 2 - side / 2))  # centred (3.15)
            if shift is None:
                return t0
            room = t0 - margin  # the centred template's predicted match fits this far, with the margin
            excess = max(0.0, abs(shift) - room)
            return int(round(min(max(t0 + math.copysign(excess, shift), e), size - side - e)))

        w, h = side(pred_shift[0], g.width, t.w), side(pred_shift[1], g.height, t.h)
        return Rect(place(pred_shift[0], g.width, w), place(pred_shift[1], g.height, h), w, h)

    def _ground_point(self, tmpl: Rect) -> tuple[float, float]:
        """Robot-frame ground point (x, y) [m] seen at the template's centre."""
        g = self.params.ground_camera
        u, v = tmpl.s + (tmpl.w - 1) / 2.0, tmpl.v + (tmpl.h - 1) / 2.0
        return g.offset_m - (u - g.cx_px) * g.metres_per_px_u, (v - g.cy_px) * g.metres_per_px_v

    def _ground_step(self, ground_img: U8, dt: float, pred: _Predictions, dth_pan: float | None,
                     predicted_forward_m: float | None, predicted_dtheta: float | None,
                     predicted_sigma_forward_m: float | None = None,
                     predicted_sigma_dtheta: float | None = None) -> _GroundStep:
        """Ground camera: template placement, match, lost test, integrity checks, threshold
        filter, displacement (3.7)-(3.8) of the camera's centre point."""
        prm, gg = self.params, self.params.ground_camera
        zu, zv, l_ = gg.metres_per_px_u, gg.metres_per_px_v, gg.offset_m
        assert self._g.prev is not None
        dth_for_pred = dth_pan if dth_pan is not None else predicted_dtheta
        # the predicted shift of the centred template's point, to place the template
        enc0 = _shift_of_point((l_, 0.0), predicted_forward_m, dth_for_pred, zu, zv)
        base: tuple[float | None, float | None] = (None, None) if pred.last_g is None else pred.last_g
        pred0 = (enc0[0] if enc0[0] is not None else base[0], enc0[1] if enc0[1] is not None else base[1])
        tmpl = self._ground_template(pred0)
        pt = self._ground_point(tmpl)
        # ... and of the placed template's point, to centre the search window and gate the match
        enc = _shift_of_point(pt, predicted_forward_m, dth_for_pred, zu, zv)
        pred_g = (enc[0] if enc[0] is not None else pred0[0], enc[1] if enc[1] is not None else pred0[1])
        # Expected turn for the template de-rotation: compass, encoders, else the last rate.
        if dth_for_pred is None and pred.last_g is not None:
            dth_for_pred = math.atan2(pred.last_g[1] * zv, l_)
        # A CCW turn rotates the ground content by -dtheta in getRotationMatrix2D's sense.
        ang = -(dth_for_pred or 0.0)
        m, retried = self._match(prm.ground, self._g.prev, ground_img, tmpl, pred_g, ang)
        reject = self._ground_reject(m, ground_img, tmpl, pt, enc, dth_pan, predicted_forward_m, predicted_dtheta,
                                     predicted_sigma_forward_m, predicted_sigma_dtheta)
        if reject in ("", "lateral"):
            ref = pred.hist_g_px
            if ref is not None and prm.method == "vo-vc" and dth_pan is not None:
                ref = (ref[0], pred_g[1] if pred_g[1] is not None else ref[1])  # the compass predicts Delta v
            if self._filter(prm.ground, self._g, (m.ds, m.dv), dt, ref, enc):
                reject = "outlier"
        fwd = lat = None
        dv = m.dv if reject != "lateral" or enc[1] is None else enc[1]
        if reject in ("", "lateral"):
            # (3.8); Delta s < 0 when moving forward. The displacement is that of the template's
            # point; the camera's centre point (l, 0) moved by what the rigid motion gives.
            fwd, lat = _centre_displacement(pt, (l_, 0.0), -m.ds * zu, dv * zv,
                                            dth_pan if prm.method == "vo-vc" else None)
        lost, outlier = reject == "lost", reject == "outlier"
        self._account(self._g, prm.ground, (m.ds / dt, dv / dt), reject not in ("", "outlier", "lateral"),
                      outlier)
        return _GroundStep(ds=m.ds, dv=m.dv, score=m.score, lost=lost, outlier=outlier, retried=retried,
                           forward_m=fwd, lateral_m=lat, reject=reject, template=(tmpl.s, tmpl.v),
                           template_size=(tmpl.w, tmpl.h), curvature=min(m.curvature_s, m.curvature_v),
                           second_ratio=m.second_score / m.score if m.score > 0 else 1.0)

    def _ground_reject(self, m: Match, ground_img: U8, tmpl: Rect, pt: tuple[float, float],
                       enc: tuple[float | None, float | None], dth_pan: float | None,
                       predicted_forward_m: float | None, predicted_dtheta: float | None,
                       predicted_sigma_forward_m: float | None, predicted_sigma_dtheta: float | None) -> str:
        """The ground match's lost test and integrity checks (the encoder gate sized by the
        predictions' stds): the reason for rejecting it, or ""."""
        prm, gg = self.params, self.params.ground_camera
        assert self._g.prev is not None
        if m.score < prm.ground.min_score or m.template_std < prm.ground.min_template_std:
            return "lost"
        sf = (predicted_sigma_forward_m if predicted_sigma_forward_m is not None
              else prm.prediction_sigma_fraction * abs(predicted_forward_m or 0.0))
        if dth_pan is not None:  # the compass predicts the turn to its match precision
            st = prm.pan.match_sigma_px / prm.pan_camera.fx
        else:
            st = (predicted_sigma_dtheta if predicted_sigma_dtheta is not None
                  else prm.prediction_sigma_fraction * abs(predicted_dtheta or 0.0))
        k, b0 = prm.ground.encoder_gate_sigmas, prm.ground.encoder_gate_px
        zu, zv = gg.metres_per_px_u, gg.metres_per_px_v
        gate = (b0 + k * math.hypot(sf, abs(pt[1]) * st) / zu, b0 + k * math.hypot(pt[0] * st, 0.0) / zv)
        reject = self._integrity(prm.ground, m, enc, gate, self._g.prev, ground_img, tmpl,
                                 lateral_only=dth_pan is not None and enc[1] is not None)
        if reject == "encoder" and self._g.gate_run >= prm.ground.max_consecutive_outliers:
            reject = ""  # the encoders disagree persistently: trust the camera again (as the filter does)
        self._g.gate_run = self._g.gate_run + 1 if reject == "encoder" else 0
        return reject

    def _fallback(self, ground: _GroundStep, pan: _PanStep, pred: _Predictions, dt: float,
                  predicted_forward_m: float | None, predicted_dtheta: float | None) -> _Step:
        """The displacement used: the measured one, else the prediction (encoders, else the
        recent rate, else zero); never NaN."""
        prm, gg, pg = self.params, self.params.ground_camera, self.params.pan_camera
        zu, zv, l_ = gg.metres_per_px_u, gg.metres_per_px_v, gg.offset_m
        hist_g, hist_p = pred.hist_g, pred.hist_p

        def hist_dtheta() -> float:
            if prm.method == "vo-vc" and hist_p is not None:
                return math.atan2(-hist_p[0] * dt, pg.fx)
            if hist_g is not None:
                return math.atan2(hist_g[1] * dt * zv, l_)
            return 0.0

        fwd = ground.forward_m
        g_fallback = fwd is None
        if fwd is None:
            if predicted_forward_m is not None:
                fwd = predicted_forward_m
            else:
                fwd = 0.0 if hist_g is None else -hist_g[0] * dt * zu
        lat = ground.lateral_m
        measured_dth = pan.dtheta if prm.method == "vo-vc" else (
            None if lat is None else math.atan2(lat, l_))  # (3.10)
        h_fallback = measured_dth is None
        if measured_dth is not None:
            dth = measured_dth
        else:
            dth = predicted_dtheta if predicted_dtheta is not None else hist_dtheta()
        if lat is None:
            lat = l_ * math.tan(dth)
        return _Step(forward_m=fwd, lateral_m=lat, dtheta=dth, ground_fallback=g_fallback,
                     heading_fallback=h_fallback)

    def _integrate(self, step: _Step) -> tuple[float, float, float]:
        """Heading (3.11)/(3.14) and position (3.9); returns the forward step along the
        position heading and that heading's (cos, sin)."""
        prm, l_ = self.params, self.params.ground_camera.offset_m
        fwd, lat, dth = step.forward_m, step.lateral_m, step.dtheta
        th0 = float(self._q[2])
        th1 = th0 + dth
        if prm.position_heading == "exact" and not step.ground_fallback:
            # The matched ground point p0 = (l, 0) in the old frame is seen at (l - fwd, -lat)
            # relative to the new camera, in the new frame: t = p0 - R(dth) (l - fwd, -lat).
            cd, sd = math.cos(dth), math.sin(dth)
            tx = l_ - (l_ - fwd) * cd - lat * sd
            ty = lat * cd - (l_ - fwd) * sd
            c0, s0 = math.cos(th0), math.sin(th0)
            wx, wy = c0 * tx - s0 * ty, s0 * tx + c0 * ty
            fwd = math.hypot(tx, ty) * (1.0 if tx >= 0 else -1.0)
            th_pos = math.atan2(wy, wx) if fwd >= 0 else math.atan2(-wy, -wx)
        else:
            th_pos = th1 if prm.position_heading == "book" else 0.5 * (th0 + th1)
        c, s = math.cos(th_pos), math.sin(th_pos)
        self._q = np.array([self._q[0] + fwd * c, self._q[1] + fwd * s, th1])
        return fwd, c, s

    def _propagate_covariance(self, step: _Step, fwd: float, c: float, s: float) -> None:
        """``P <- F P F^T + G Q G^T`` with the Jacobians of (3.9); a fallback's variance grows
        with the size of the predicted displacement."""
        prm, gg = self.params, self.params.ground_camera
        dth = step.dtheta
        if step.ground_fallback:
            sf = prm.lost_sigma_forward_m + prm.lost_sigma_fraction * abs(fwd)
        else:
            sf = prm.ground.match_sigma_px * gg.metres_per_px_u
        if step.heading_fallback:
            st = prm.lost_sigma_dtheta + prm.lost_sigma_fraction * abs(dth)
        elif prm.method == "vo-vc":
            st = prm.pan.match_sigma_px / prm.pan_camera.fx
        else:
            st = prm.ground.match_sigma_px * gg.metres_per_px_v / gg.offset_m
        jac_th = 0.5 if prm.position_heading == "midpoint" else 1.0
        f = np.array([[1.0, 0.0, -fwd * s], [0.0, 1.0, fwd * c], [0.0, 0.0, 1.0]])
        gm = np.array([[c, -fwd * s * jac_th], [s, fwd * c * jac_th], [0.0, 1.0]])
        self._P = f @ self._P @ f.T + gm @ np.diag([sf * sf, st * st]) @ gm.T

    def _remember(self, ground_img: U8, pan_img: U8 | None, dth_pan: float | None) -> bool:
        """Keep this frame's images as the next references; renew the pan keyframe when the
        view has moved on, or when this frame was not used (True: renewed)."""
        prm = self.params
        self._g.prev = np.array(ground_img, dtype=np.uint8, copy=True)
        if pan_img is not None:
            self._p.prev = np.array(pan_img, dtype=np.uint8, copy=True)
            if prm.pan_keyframe_px > 0 and (self._key is None or dth_pan is None
                                            or abs(self._key_du) > prm.pan_keyframe_px):
                self._key, self._key_theta, self._key_du = self._p.prev, float(self._q[2]), 0.0
                return True
        return False

    @staticmethod
    def _account(ch: _Channel, mp: MatcherParams, rate: tuple[float, float], lost: bool, outlier: bool) -> None:
        if lost:
            ch.last_ok = False
            return
        if outlier:
            ch.run += 1
            ch.last_ok = False
            return
        if ch.run >= mp.max_consecutive_outliers:
            ch.rates.clear()  # a persistent change was accepted: restart the history
        ch.run = 0
        ch.rates.append(rate)
        ch.last_rate = rate
        ch.last_ok = True


# --------------------------------------------------------------------------- benchmark


@dataclass(frozen=True)
class FramePairTiming:
    """Per-frame-pair VO time (both cameras), windowed vs whole-image matching."""

    windowed_median_s: float
    full_median_s: float
    ratio: float  # full / windowed
    windowed_forward_m: float
    full_forward_m: float
    windowed_dtheta: float
    full_dtheta: float
    repeats: int
    windowed_samples_s: tuple[float, ...] = ()
    full_samples_s: tuple[float, ...] = ()


def full_image_params(params: VOParams) -> VOParams:
    """The same parameters with whole-image matching on both cameras."""
    return replace(params, ground=replace(params.ground, full_image=True), pan=replace(params.pan, full_image=True))


def time_frame_pair(params: VOParams, ground_pair: tuple[U8, U8], pan_pair: tuple[U8, U8] | None,
                    dt: float = 0.2, predicted_forward_m: float | None = None,
                    predicted_dtheta: float | None = None, repeats: int = 30) -> FramePairTiming:
    """Time one frame pair through :meth:`VisualOdometry.update`, windowed and whole-image.

    This is what the bench entries ``vo.frame_pair`` and ``vo.frame_pair.full_image`` measure.
    The predictions (encoders) let the windowed matcher use its small predictive window.
    """
    out = []
    for prm in (params, full_image_params(params)):
        vo = VisualOdometry(prm)
        times = []
        res = None
        for _ in range(max(1, repeats)):
            vo.reset()
            vo.update(ground_pair[0], None if pan_pair is None else pan_pair[0], dt)
            res = vo.update(ground_pair[1], None if pan_pair is None else pan_pair[1], dt,
                            predicted_forward_m, predicted_dtheta)
            times.append(res.compute_time_s)
        assert res is not None
        out.append((float(np.median(times)), res, tuple(times)))
    (tw, rw, sw), (tf, rf, sf) = out
    return FramePairTiming(tw, tf, tf / tw if tw > 0 else float("inf"), rw.forward_m, rf.forward_m,
                           rw.dtheta, rf.dtheta, max(1, repeats), sw, sf)
