"""What a real RGB-D camera does wrong, as stand-in parameters with magnitudes (no ROS; docs/simulation.md).

:class:`CameraFaults` holds them; :func:`corrupt_depth` applies the depth model to one frame and
:class:`FrameSchedule` decides, per frame, whether it is delivered, and when:

* depth noise growing with the square of the distance (stereo and structured-light cameras: a RealSense D435 is
  ~2 mm at 1 m, ~8 mm at 2 m): ``depth_noise`` is the standard deviation at 1 m;
* missing depth at edges (a jump of more than ``EDGE_JUMP_M`` to a neighbour: occlusion shadows, flying pixels) and
  on dark or shiny surfaces (too little returned light), with the share of such pixels that read none;
* dropped frames (never delivered) and late frames (delivered ``frame_late_s`` after exposure), each a share;
* a latency spike: ``spike_duration_s`` long, ``spike_at_s`` into each episode, every frame exposed in it delivered
  ``spike_delay_s`` late (a USB hiccup, a host that stalls).

A frame keeps its exposure stamp however late it is delivered, as a camera driver stamps it. The camera bumped
after calibration is a scene perturbation (``Perturbation.camera_bump_*``): the stand-in keeps publishing the
extrinsics it was calibrated with.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

#: A depth jump to a neighbouring pixel larger than this (m) makes the pixel an edge.
EDGE_JUMP_M = 0.02
#: Pixels darker than this (luminance, 0..255) count as dark (little returned light).
DARK_LUMINANCE = 40.0
#: Shiny: near-white highlights saturate the sensor as surely as black absorbs.
BRIGHT_LUMINANCE = 245.0


@dataclass(frozen=True)
class CameraFaults:
    depth_noise: float = 0.0        # m, standard deviation at 1 m (grows with distance squared)
    depth_edge_holes: float = 0.0   # share of edge pixels that read no depth
    depth_dark_holes: float = 0.0   # share of dark or saturated pixels that read no depth
    frame_drop: float = 0.0         # share of frames never delivered
    frame_late: float = 0.0         # share of frames delivered late
    frame_late_s: float = 0.06      # how late
    spike_at_s: float = 0.0         # a latency spike this long into each episode; 0 = none
    spike_duration_s: float = 0.5
    spike_delay_s: float = 0.25     # every frame exposed during the spike is delivered this much later

    def __post_init__(self) -> None:
        for name in ("depth_edge_holes", "depth_dark_holes", "frame_drop", "frame_late"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"camera fault {name} {getattr(self, name)}: expected a share in 0..1")
        if not 0.0 <= self.depth_noise <= 0.1:
            raise ValueError(f"camera fault depth_noise {self.depth_noise}: expected 0..0.1 m at 1 m")
        for name in ("frame_late_s", "spike_at_s", "spike_duration_s", "spike_delay_s"):
            if not 0.0 <= getattr(self, name) <= 10.0:
                raise ValueError(f"camera fault {name} {getattr(self, name)}: expected 0..10 s")

    @property
    def corrupts_depth(self) -> bool:
        return bool(self.depth_noise or self.depth_edge_holes or self.depth_dark_holes)

    @property
    def changes_delivery(self) -> bool:
        """Faults of when frames arrive: only a realtime stand-in has a 'when'."""
        return bool(self.frame_drop or self.frame_late or self.spike_at_s)

    def active(self) -> dict:
        """The fields that differ from no fault (for the episode events and logs)."""
        none = CameraFaults()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(none, f.name)}


def corrupt_depth(depth_m: np.ndarray, rgb: np.ndarray, faults: CameraFaults,
                  rng: np.random.Generator) -> np.ndarray:
    """A copy of ``depth_m`` with the faults' noise and holes (0 = no depth, as a camera driver writes it)."""
    out = depth_m.astype(np.float32, copy=True)
    valid = out > 0
    if faults.depth_noise:
        out[valid] += (rng.standard_normal(int(valid.sum())) * faults.depth_noise * out[valid] ** 2).astype(np.float32)
    holes = np.zeros(out.shape, bool)
    if faults.depth_edge_holes:
        jump = np.zeros(out.shape, bool)
        dy = np.abs(np.diff(depth_m, axis=0)) > EDGE_JUMP_M
        dx = np.abs(np.diff(depth_m, axis=1)) > EDGE_JUMP_M
        jump[1:] |= dy
        jump[:-1] |= dy
        jump[:, 1:] |= dx
        jump[:, :-1] |= dx
        holes |= jump & (rng.random(out.shape) < faults.depth_edge_holes)
    if faults.depth_dark_holes:
        luminance = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        unlit = (luminance < DARK_LUMINANCE) | (luminance > BRIGHT_LUMINANCE)
        holes |= unlit & (rng.random(out.shape) < faults.depth_dark_holes)
    out[holes] = 0.0
    out[out < 0] = 0.0
    return out


class FrameSchedule:
    """Per frame: None (dropped) or how long after exposure it is delivered, drawn reproducibly per episode."""

    def __init__(self, faults: CameraFaults) -> None:
        self.faults = faults
        self.rng = np.random.default_rng(0)
        self.episode_start_ns: Optional[int] = None

    def start_episode(self, seed: int, stamp_ns: int) -> None:
        self.rng = np.random.default_rng([seed, 11])
        self.episode_start_ns = int(stamp_ns)

    def delay_s(self, stamp_ns: int) -> Optional[float]:
        f = self.faults
        if f.frame_drop and self.rng.random() < f.frame_drop:
            return None
        delay = f.frame_late_s if f.frame_late and self.rng.random() < f.frame_late else 0.0
        if f.spike_at_s and self.episode_start_ns is not None:
            into = (stamp_ns - self.episode_start_ns) * 1e-9
            if f.spike_at_s <= into < f.spike_at_s + f.spike_duration_s:
                delay = max(delay, f.spike_delay_s)
        return delay
