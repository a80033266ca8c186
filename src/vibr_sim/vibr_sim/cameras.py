"""A view's pinhole intrinsics as a camera driver publishes them on ``camera_info``
(``sensor_msgs/CameraInfo``), from the MuJoCo camera's vertical field of view and the image
size. MuJoCo renders square pixels around the image centre without distortion, so
``fx = fy = (h / 2) / tan(fovy / 2)``, the principal point is the centre in the pixel-centre
coordinates ROS and OpenCV use (``((w - 1) / 2, (h - 1) / 2)``, as dm_control's
``Camera.matrix``), ``D`` is zeros (plumb_bob), ``R`` the identity and ``P = [K | 0]``."""

from __future__ import annotations

import math
from dataclasses import dataclass

DISTORTION_MODEL = "plumb_bob"  # with D all zeros: no distortion


@dataclass(frozen=True)
class CameraIntrinsics:
    """One view's intrinsics, in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def k(self) -> list[float]:
        """The 3x3 camera matrix, row-major (``CameraInfo.k``)."""
        return [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]

    @property
    def d(self) -> list[float]:
        """The plumb_bob distortion coefficients: none."""
        return [0.0] * 5

    @property
    def r(self) -> list[float]:
        """The rectification rotation: the identity (a monocular camera)."""
        return [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]

    @property
    def p(self) -> list[float]:
        """The 3x4 projection matrix ``[K | 0]``, row-major (``CameraInfo.p``)."""
        return [self.fx, 0.0, self.cx, 0.0, 0.0, self.fy, self.cy, 0.0, 0.0, 0.0, 1.0, 0.0]


def intrinsics(fovy_deg: float, width: int, height: int) -> CameraIntrinsics:
    """The intrinsics of a MuJoCo camera of vertical field of view ``fovy_deg`` rendering
    ``width x height`` pixels."""
    if not 0.0 < fovy_deg < 180.0:
        raise ValueError(f"a camera's fovy must be within (0, 180) degrees, got {fovy_deg}")
    focal = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
    return CameraIntrinsics(int(width), int(height), focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)
