"""The streaming VOS protocol: ``reset(frame, depth, mask)`` once per episode, then ``step(frame, depth)``.

Every backend keeps bounded memory for any episode length and returns masks in the annotation's ids
(0 background, k = k-th annotated object, the robot last when annotated).
"""

from __future__ import annotations

from typing import Optional, Protocol, Sequence

import numpy as np

from groot_common.camera import CameraIntrinsics


class VosNotPrimedError(RuntimeError):
    """``step`` was called before ``reset`` gave the backend an annotated frame."""


class VosBackend(Protocol):
    name: str

    def reset(self, frame: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, *,
              intrinsics: Optional[CameraIntrinsics] = None) -> None: ...

    def step(self, frame: np.ndarray, depth_m: np.ndarray, *, stamp_ns: Optional[int] = None) -> np.ndarray: ...


def check_reset_inputs(frame: np.ndarray, depth_m: np.ndarray, mask: np.ndarray) -> Sequence[int]:
    """Validate a reset's inputs; returns the object ids present in ``mask``."""
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"VOS frame: expected (H, W, 3) uint8 RGB, got {frame.shape} {frame.dtype}")
    if depth_m.shape != frame.shape[:2] or mask.shape != frame.shape[:2]:
        raise ValueError(f"VOS reset: frame {frame.shape[:2]}, depth {depth_m.shape} and mask {mask.shape}: "
                         f"expected one size")
    if mask.dtype != np.uint8:
        raise ValueError(f"VOS mask: expected uint8 ids, got {mask.dtype}")
    ids = sorted(int(i) for i in np.unique(mask) if i != 0)
    if not ids:
        raise ValueError("VOS reset: the annotation mask has no object (all zeros)")
    return ids
