"""Vision-based localisation: template matching, visual odometry, visual compass, slip (Chapter 3)."""

from fitorobot_nav.core.vision.geometry import GroundCameraGeometry, PanCameraGeometry
from fitorobot_nav.core.vision.matching import Match, Rect, match, template_rect, window_rect
from fitorobot_nav.core.vision.odometry import (
    METHODS,
    FramePairTiming,
    MatcherParams,
    VisualOdometry,
    VOParams,
    VOResult,
    full_image_params,
    time_frame_pair,
)
from fitorobot_nav.core.vision.slip import SlipEstimator, SlipParams, SlipResult

__all__ = [
    "METHODS", "FramePairTiming", "GroundCameraGeometry", "Match", "MatcherParams", "PanCameraGeometry", "Rect",
    "SlipEstimator", "SlipParams", "SlipResult", "VOParams", "VOResult", "VisualOdometry", "full_image_params",
    "match", "template_rect", "time_frame_pair", "window_rect",
]
