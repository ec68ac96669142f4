"""RGB-D frame preparation (rgbd_node's core): checks, crop + resize to the model resolution, calibration.

A frame is a color image, a depth image registered to it, and the color intrinsics. :func:`prepare_frame`
centre-crops to the target aspect ratio and resizes (area for color, nearest for depth so that no depth is
invented across object edges), adjusting the intrinsics to match. :class:`StampGuard` drops out-of-order and
stale frames. :func:`load_calibration` reads a ``T_base_camera`` YAML.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

import cv2
import numpy as np
from groot_common.camera import CameraIntrinsics
from groot_common.config_files import read_yaml
from groot_common.transforms import make_transform


@dataclass
class RgbdFrame:
    color: np.ndarray            # (H, W, 3) uint8, RGB
    depth: np.ndarray            # (H, W) uint16 mm (0 = invalid) or float32 m
    intrinsics: CameraIntrinsics


def check_frame(color: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics) -> None:
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise ValueError(f"color image: expected (H, W, 3) uint8, got {color.shape} {color.dtype}")
    if depth.ndim != 2 or depth.dtype not in (np.uint16, np.float32):
        raise ValueError(f"depth image: expected (H, W) uint16 (16UC1 mm) or float32 (32FC1 m), got "
                         f"{depth.shape} {depth.dtype}")
    if depth.shape != color.shape[:2]:
        raise ValueError(f"depth {depth.shape[1]}x{depth.shape[0]} and color {color.shape[1]}x{color.shape[0]}: "
                         f"expected depth registered to color (same size)")
    if (intrinsics.width, intrinsics.height) != (color.shape[1], color.shape[0]):
        raise ValueError(f"camera_info {intrinsics.width}x{intrinsics.height} and color "
                         f"{color.shape[1]}x{color.shape[0]}: expected the same size")


def crop_box(width: int, height: int, target_width: int, target_height: int) -> Tuple[int, int, int, int]:
    """The centred (x0, y0, w, h) crop of a ``width``×``height`` image with the target's aspect ratio."""
    target_aspect = target_width / target_height
    if width / height > target_aspect:
        w = int(round(height * target_aspect))
        return (width - w) // 2, 0, w, height
    h = int(round(width / target_aspect))
    return 0, (height - h) // 2, width, h


def crop_resize(image: np.ndarray, target_width: int, target_height: int, *, nearest: bool) -> np.ndarray:
    """Centre-crop ``image`` to the target aspect and resize it: area averaging for color, centre-aligned nearest
    (no invented values) for depth and label masks."""
    h, w = image.shape[:2]
    x0, y0, cw, ch = crop_box(w, h, target_width, target_height)
    out = image[y0:y0 + ch, x0:x0 + cw]
    if (cw, ch) != (target_width, target_height):
        out = cv2.resize(out, (target_width, target_height),
                         interpolation=cv2.INTER_NEAREST_EXACT if nearest else cv2.INTER_AREA)
    return np.ascontiguousarray(out)


def prepare_frame(frame: RgbdFrame, target_width: int, target_height: int) -> RgbdFrame:
    check_frame(frame.color, frame.depth, frame.intrinsics)
    h, w = frame.color.shape[:2]
    x0, y0, cw, ch = crop_box(w, h, target_width, target_height)
    intrinsics = frame.intrinsics.cropped(x0, y0, cw, ch)
    if (cw, ch) != (target_width, target_height):
        intrinsics = intrinsics.resized(target_width, target_height)
    return RgbdFrame(crop_resize(frame.color, target_width, target_height, nearest=False),
                     crop_resize(frame.depth, target_width, target_height, nearest=True), intrinsics)


class StampGuard:
    """Accepts non-decreasing stamps no older than ``max_age_ns`` (when a clock is given). The same stamp again
    is a re-send (a lockstep source repeats a frame nobody answered, e.g. when a downstream subscriber matched
    late) and passes, so the pipeline can recover; an older stamp is out of order."""

    def __init__(self, max_age_ns: Optional[int] = None, jump_back_ns: int = 1_000_000_000) -> None:
        self.max_age_ns = max_age_ns
        self.jump_back_ns = jump_back_ns   # further back than this: the source restarted, start over
        self.last_ns = -1

    def check(self, stamp_ns: int, now_ns: Optional[int] = None) -> str:
        """'' when accepted, else the reason it was dropped."""
        if stamp_ns < self.last_ns - self.jump_back_ns:
            self.last_ns = -1
        if stamp_ns < self.last_ns:
            return f"stamp {stamp_ns} is older than the previous frame's {self.last_ns} (out of order)"
        if self.max_age_ns is not None and now_ns is not None and now_ns - stamp_ns > self.max_age_ns:
            return f"frame is {(now_ns - stamp_ns) / 1e6:.0f} ms old, more than {self.max_age_ns / 1e6:.0f} ms (stale)"
        self.last_ns = stamp_ns
        return ""

    def reset(self) -> None:
        self.last_ns = -1


@dataclass(frozen=True)
class Calibration:
    T_base_camera: np.ndarray
    parent_frame: str
    child_frame: str


def load_calibration(path: Path) -> Calibration:
    """A calibration YAML::

        parent_frame: panda_link0                 # robot base
        child_frame: camera_color_optical_frame   # optical axes: x right, y down, z forward
        translation: [x, y, z]                    # metres
        rotation: [qx, qy, qz, qw]
    """
    path = Path(path)
    document = read_yaml(path, "calibration file")
    expected = "parent_frame, child_frame, translation [x, y, z] and rotation [qx, qy, qz, qw]"
    if not isinstance(document, dict) or any(k not in document for k in ("parent_frame", "child_frame",
                                                                          "translation", "rotation")):
        raise ValueError(f"calibration file {path}: expected {expected}")
    try:
        matrix = make_transform(document["translation"], document["rotation"], name=f"calibration file {path}")
    except (ValueError, TypeError) as error:
        raise ValueError(f"calibration file {path}: {error}") from None
    return Calibration(matrix, str(document["parent_frame"]), str(document["child_frame"]))
