"""An Intel RealSense read directly through ``pyrealsense2`` (no ROS): color + depth aligned to color, in mm.

``realsense_node`` publishes what this reads on the docs/architecture.md camera topics, exactly as ``realsense2_camera``
would, so ``rgbd_node``, the recorder and the rest of the graph do not know which driver runs.

``pyrealsense2`` is optional (``pip install pyrealsense2``); :class:`RealSenseCamera` takes the SDK module as an
argument so that everything above the SDK's own calls is tested with a fake device layer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from groot_common.camera import CameraIntrinsics


class CameraError(RuntimeError):
    """The camera cannot be opened or stopped delivering frames; the message says which and why."""


@dataclass(frozen=True)
class RealSenseSettings:
    width: int = 640
    height: int = 480
    fps: int = 30
    serial: str = ""            # empty = the first device found
    timeout_ms: int = 1000      # a frame not arriving within this is an error the caller may retry

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096 and 1 <= self.fps <= 300
                and self.timeout_ms > 0):
            raise ValueError(f"RealSense {self.width}x{self.height} at {self.fps} fps, timeout {self.timeout_ms} ms: "
                             "expected a size in 16..4096, fps in 1..300 and a positive timeout")


@dataclass(frozen=True)
class RealSenseFrame:
    color: np.ndarray            # (H, W, 3) uint8 RGB
    depth_mm: np.ndarray         # (H, W) uint16 millimetres, registered to color, 0 = no depth
    intrinsics: CameraIntrinsics  # of the color stream (depth is aligned to it)
    stamp_ns: int                # host time the frameset was received (time.time_ns)
    device_ms: float             # the device's own timestamp (ms)


def import_sdk():
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise CameraError("RealSense source: pyrealsense2 is not installed (pip install pyrealsense2), or use the "
                          "realsense2_camera driver's topics instead") from None
    return rs


class RealSenseCamera:
    def __init__(self, settings: RealSenseSettings = RealSenseSettings(), sdk=None) -> None:
        self.settings = settings
        self.rs = sdk if sdk is not None else import_sdk()
        self.pipeline = None

    def start(self) -> None:
        rs, s = self.rs, self.settings
        config = rs.config()
        if s.serial:
            config.enable_device(s.serial)
        config.enable_stream(rs.stream.color, s.width, s.height, rs.format.rgb8, s.fps)
        config.enable_stream(rs.stream.depth, s.width, s.height, rs.format.z16, s.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(config)
        except RuntimeError as error:   # the SDK's "No device connected", "Couldn't resolve requests", ...
            raise CameraError(f"RealSense {s.serial or '(first device)'} at {s.width}x{s.height} {s.fps} fps: "
                              f"cannot start ({error})") from None
        self.pipeline = pipeline
        self.depth_scale_mm = float(profile.get_device().first_depth_sensor().get_depth_scale()) * 1000.0
        if not (self.depth_scale_mm > 0 and np.isfinite(self.depth_scale_mm)):
            self.stop()
            raise CameraError(f"RealSense: depth scale {self.depth_scale_mm / 1000.0} m per unit: expected > 0")
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        k = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        # The SDK's Brown-Conrady coefficients in the order ROS's plumb_bob takes them (k1 k2 p1 p2 k3).
        self.intrinsics = CameraIntrinsics(int(intr.width), int(intr.height), k, "plumb_bob",
                                           tuple(float(c) for c in intr.coeffs))
        self.align = rs.align(rs.stream.color)

    def read(self) -> RealSenseFrame:
        """The next frameset, depth aligned to color and converted to millimetres."""
        if self.pipeline is None:
            raise CameraError("RealSense: read() before start()")
        try:
            frames = self.pipeline.wait_for_frames(self.settings.timeout_ms)
        except RuntimeError as error:   # "Frame didn't arrive within ..."
            raise CameraError(f"RealSense: no frames within {self.settings.timeout_ms} ms ({error})") from None
        stamp_ns = time.time_ns()
        aligned = self.align.process(frames)
        color_frame, depth_frame = aligned.get_color_frame(), aligned.get_depth_frame()
        if not color_frame or not depth_frame:
            raise CameraError("RealSense: a frameset without both color and depth")
        color = np.asanyarray(color_frame.get_data())
        raw_depth = np.asanyarray(depth_frame.get_data())
        h, w = self.intrinsics.height, self.intrinsics.width
        if color.shape != (h, w, 3) or raw_depth.shape != (h, w):
            raise CameraError(f"RealSense: color {color.shape} / depth {raw_depth.shape}: expected ({h}, {w}, 3) "
                              f"and ({h}, {w}) as configured")
        if self.depth_scale_mm == 1.0:   # the D400 default: units are already millimetres
            depth_mm = raw_depth.astype(np.uint16, copy=True)
        else:
            depth_mm = np.clip(np.rint(raw_depth.astype(np.float32) * self.depth_scale_mm), 0, 65535).astype(np.uint16)
        return RealSenseFrame(np.ascontiguousarray(color, dtype=np.uint8), depth_mm, self.intrinsics, stamp_ns,
                              float(color_frame.get_timestamp()))

    def stop(self) -> None:
        if self.pipeline is not None:
            try:
                self.pipeline.stop()
            except RuntimeError:
                pass   # already stopped (device unplugged)
            self.pipeline = None


def frame_summary(frame: Optional[RealSenseFrame]) -> str:
    if frame is None:
        return "no frame"
    valid = frame.depth_mm > 0
    return (f"{frame.color.shape[1]}x{frame.color.shape[0]}, depth valid {valid.mean():.0%}, median "
            f"{np.median(frame.depth_mm[valid]) if valid.any() else 0:.0f} mm")
