"""Camera geometry shared by the camera simulator and visual odometry (Section 3.2).

Two cameras, as on Fitorobot (Fig. 3.6):

* the **ground camera**, a pinhole looking straight down from ``height_m`` (Z = 0.49 m,
  Section 3.3.1), mounted between the tracks at ``offset_m`` (l, Remark 5) in front of the
  robot centre;
* the **pan camera** ("looking at the environment", Section 3.2.3), a pinhole on the robot's
  vertical axis looking forward at a distant scene (no parallax, Remark 6).

Image axes of the ground camera (a proper rotation, not a mirror image):

* image columns ``u`` (the book's ``s``, the width axis of (3.15)) run **backwards** along the
  robot: ``u = cx - fx * (x_r - l) / Z``;
* image rows ``v`` (the book's ``v``, the height axis) run towards the robot's **left**:
  ``v = cy + fy * y_r / Z``;

where ``(x_r, y_r)`` is a ground point in the robot frame (x forward, y left). With (3.7),
``Delta s = T(s) - s^M``: moving forward by ``d`` shifts the ground content towards larger
``u``, so ``Delta s = -fx d / Z`` is **negative for forward motion**, as in the book's
Fig. 3.9; a counter-clockwise turn ``dtheta`` moves the camera left by ``l dtheta`` and gives
``Delta v = +fy l tan(dtheta) / Z`` (positive), so (3.10) applies verbatim.

Pan camera: column ``u`` at bearing ``alpha = atan((cx - u) / fx)`` relative to the heading
(positive to the left). A counter-clockwise turn by ``d`` shifts the scene to the **right**
by ``fx tan(d)`` columns at the image centre, so (3.12) gives ``Delta u = -fx tan(d)`` and the
heading increment is ``atan2(-Delta u, fx)`` ((3.13) with the sign made explicit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def _principal(c: float | None, n: int) -> float:
    # Pixel centres at integer indices: the image centre is (n - 1) / 2.
    return (n - 1) / 2.0 if c is None else float(c)


class _PrincipalPoint:
    """cx/cy default to the image centre (fields cx, cy, width, height of the dataclass)."""

    cx: float | None
    cy: float | None
    width: int
    height: int

    @property
    def cx_px(self) -> float:
        return _principal(self.cx, self.width)

    @property
    def cy_px(self) -> float:
        return _principal(self.cy, self.height)


@dataclass(frozen=True)
class GroundCameraGeometry(_PrincipalPoint):
    """Downward-looking ground camera (Fig. 3.2, Section 3.3.1)."""

    width: int = field(default=320, metadata={"range": (32, 4096), "doc": "image width W^g [px]"})
    height: int = field(default=240, metadata={"range": (32, 4096), "doc": "image height H^g [px]"})
    fx: float = field(default=200.0, metadata={"range": (10.0, 10000.0),
                                                "doc": "focal length f_x^g along the columns (robot backward) [px]"})
    fy: float = field(default=200.0, metadata={"range": (10.0, 10000.0),
                                                "doc": "focal length f_y^g along the rows (robot left) [px]"})
    cx: float | None = field(default=None, metadata={"range": (0.0, 4096.0),
                                                      "doc": "principal point column [px]; None: (W-1)/2"})
    cy: float | None = field(default=None, metadata={"range": (0.0, 4096.0),
                                                      "doc": "principal point row [px]; None: (H-1)/2"})
    height_m: float = field(default=0.49, metadata={"range": (0.05, 5.0),
                                                     "doc": "camera height above the ground Z (Section 3.3.1) [m]"})
    offset_m: float = field(default=0.6, metadata={"range": (0.0, 5.0),
                                                    "doc": "forward offset l of the camera from the robot centre (Remark 5) [m]"})

    @property
    def metres_per_px_u(self) -> float:
        """Z / f_x^g of (3.8)."""
        return self.height_m / self.fx

    @property
    def metres_per_px_v(self) -> float:
        """Z / f_y^g of (3.8)."""
        return self.height_m / self.fy

    def pixel_shift(self, forward_m: float, dtheta: float) -> tuple[float, float]:
        """(Delta s, Delta v) of (3.7) for a forward move and a turn, inverting (3.8), (3.10).

        This is the convention the VO uses to centre its search window on a prediction.
        """
        return -forward_m / self.metres_per_px_u, self.offset_m * math.tan(dtheta) / self.metres_per_px_v


@dataclass(frozen=True)
class PanCameraGeometry(_PrincipalPoint):
    """Forward-looking camera for the visual compass (Fig. 3.3)."""

    width: int = field(default=320, metadata={"range": (32, 4096), "doc": "image width W^e [px]"})
    height: int = field(default=240, metadata={"range": (32, 4096), "doc": "image height H^e [px]"})
    fx: float = field(default=300.0, metadata={"range": (10.0, 10000.0), "doc": "focal length f_x^e [px]"})
    fy: float = field(default=300.0, metadata={"range": (10.0, 10000.0), "doc": "focal length f_y^e [px]"})
    cx: float | None = field(default=None, metadata={"range": (0.0, 4096.0),
                                                      "doc": "principal point column [px]; None: (W-1)/2"})
    cy: float | None = field(default=None, metadata={"range": (0.0, 4096.0),
                                                      "doc": "principal point row [px]; None: (H-1)/2"})

    def column_shift(self, dtheta: float) -> float:
        """Delta u of (3.12) for a turn dtheta (CCW positive): -fx tan(dtheta), inverse of (3.13)."""
        return -self.fx * math.tan(dtheta)
