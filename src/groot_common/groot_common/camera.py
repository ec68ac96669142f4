"""Pinhole camera model: intrinsics, and how resizing or cropping an image changes them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Tuple

import numpy as np

#: Distortion models a ``sensor_msgs/CameraInfo`` may name (image_geometry's set).
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant", "")


@dataclass(frozen=True)
class CameraIntrinsics:
    """Intrinsics of one image stream, in pixels; ``k`` is the 3×3 camera matrix."""

    width: int
    height: int
    k: np.ndarray
    distortion_model: str = "plumb_bob"
    d: Tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        k = np.asarray(self.k, dtype=np.float64)
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera intrinsics: expected positive width and height, got "
                             f"{self.width}x{self.height}")
        if k.shape != (3, 3) or not np.all(np.isfinite(k)):
            raise ValueError(f"camera intrinsics: expected a finite 3x3 K, got shape {k.shape}")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError(f"camera intrinsics: expected positive focal lengths, got fx={k[0, 0]}, "
                             f"fy={k[1, 1]} (an uncalibrated CameraInfo has K all zeros)")
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"camera intrinsics: distortion_model {self.distortion_model!r}, expected one of "
                             f"{DISTORTION_MODELS}")
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "d", tuple(float(x) for x in self.d))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def fx(self) -> float:
        return float(self.k[0, 0])

    @property
    def fy(self) -> float:
        return float(self.k[1, 1])

    @property
    def cx(self) -> float:
        return float(self.k[0, 2])

    @property
    def cy(self) -> float:
        return float(self.k[1, 2])

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "CameraIntrinsics":
        """Intrinsics of the sub-image ``[y0:y0+height, x0:x0+width]``."""
        if x0 < 0 or y0 < 0 or width <= 0 or height <= 0 or x0 + width > self.width or y0 + height > self.height:
            raise ValueError(f"crop ({x0}, {y0}, {width}x{height}) does not fit a {self.width}x{self.height} image")
        k = self.k.copy()
        k[0, 2] -= x0
        k[1, 2] -= y0
        return CameraIntrinsics(width, height, k, self.distortion_model, self.d)

    def resized(self, width: int, height: int) -> "CameraIntrinsics":
        """Intrinsics after scaling the whole image to ``width``×``height`` (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        k = self.k.copy()
        k[0, 0] *= sx
        k[1, 1] *= sy
        # A pixel centre u maps to (u + 0.5) * s - 0.5, so the principal point follows the same rule.
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return CameraIntrinsics(width, height, k, self.distortion_model, self.d)
