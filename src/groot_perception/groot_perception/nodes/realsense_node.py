"""``realsense_node``: an Intel RealSense through ``pyrealsense2`` onto the docs/architecture.md camera topics.

Publishes ``/camera/color/image_raw`` (rgb8), ``/camera/aligned_depth_to_color/image_raw`` (16UC1 mm, aligned
to color) and ``/camera/color/camera_info`` with one stamp per frameset (host receive time), in
``frame_id`` — what ``realsense2_camera`` gives on a full ROS install, so ``rgbd_node`` and the recorder work
unchanged with either driver. Frames are read on a thread of their own (the SDK call blocks); a frame that
does not arrive in time is logged (throttled) and reading goes on; ``reopen_after`` seconds without frames
restart the pipeline (an unplugged cable). The calibration (``T_base_camera``) comes from ``rgbd_node``'s
``calibration_file``.
"""

from __future__ import annotations

import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from groot_common import topics
from groot_common.messages import array_to_image, intrinsics_to_camera_info, make_header
from groot_perception.realsense import CameraError, RealSenseCamera, RealSenseSettings, frame_summary
from groot_common.runtime import describe, node_main

THROTTLE_S = 2.0


class RealSenseNode(Node):
    def __init__(self, sdk=None, context=None) -> None:
        """``sdk``: the pyrealsense2 module (None = import it); ``context``: an rclpy context (tests)."""
        super().__init__("realsense_node", context=context)
        p = self.declare_parameter
        settings = RealSenseSettings(
            width=p("width", 640, describe("color and depth width", min=16, max=4096, integer=True,
                                           read_only=True)).value,
            height=p("height", 480, describe("color and depth height", min=16, max=4096, integer=True,
                                             read_only=True)).value,
            fps=p("fps", 30, describe("frame rate", min=1, max=300, integer=True, read_only=True)).value,
            serial=p("serial", "", describe("device serial number; empty = the first device", read_only=True)).value,
            timeout_ms=p("timeout_ms", 1000, describe("wait this long for a frameset (ms)", min=10, max=60000,
                                                      integer=True, read_only=True)).value)
        self.frame_id = p("frame_id", "camera_color_optical_frame", describe(
            "frame of the images (the calibration's child frame)", read_only=True)).value
        self.reopen_after = p("reopen_after", 5.0, describe("restart the pipeline after this long without frames (s)",
                                                            min=0.5, max=600.0, read_only=True)).value
        self.color_pub = self.create_publisher(Image, topics.CAMERA_COLOR.name, topics.CAMERA_COLOR.qos)
        self.depth_pub = self.create_publisher(Image, topics.CAMERA_DEPTH.name, topics.CAMERA_DEPTH.qos)
        self.info_pub = self.create_publisher(CameraInfo, topics.CAMERA_INFO.name, topics.CAMERA_INFO.qos)
        self.camera = RealSenseCamera(settings, sdk)
        self.camera.start()          # a camera that cannot start is a clear error at launch, not a silent node
        self.frames = 0
        self.running = True
        self.reader = threading.Thread(target=self.read_loop, name="realsense-reader", daemon=True)
        self.reader.start()
        self.get_logger().info(f"RealSense {settings.serial or '(first device)'} at {settings.width}x"
                               f"{settings.height} {settings.fps} fps, depth scale "
                               f"{self.camera.depth_scale_mm:g} mm per unit")

    def read_loop(self) -> None:
        last_frame = time.monotonic()
        while self.running:
            try:
                frame = self.camera.read()
            except CameraError as error:
                if not self.running:
                    return
                self.get_logger().warning(str(error), throttle_duration_sec=THROTTLE_S)
                if time.monotonic() - last_frame > self.reopen_after:
                    self.reopen()
                    last_frame = time.monotonic()
                elif self.camera.pipeline is None:
                    time.sleep(0.5)   # closed after a failed restart: wait for the next attempt
                continue
            last_frame = time.monotonic()
            header = make_header(frame.stamp_ns, self.frame_id)
            self.color_pub.publish(array_to_image(frame.color, "rgb8", header=header))
            self.depth_pub.publish(array_to_image(frame.depth_mm, "16UC1", header=header))
            self.info_pub.publish(intrinsics_to_camera_info(frame.intrinsics, header=header))
            self.frames += 1
            if self.frames == 1:
                self.get_logger().info(f"first frame: {frame_summary(frame)}")

    def reopen(self) -> None:
        self.get_logger().error(f"no frames for {self.reopen_after:g} s: restarting the RealSense pipeline")
        self.camera.stop()
        try:
            self.camera.start()
        except CameraError as error:
            self.get_logger().error(str(error), throttle_duration_sec=THROTTLE_S)

    def close(self) -> None:
        self.running = False
        self.reader.join(timeout=2.0 + self.camera.settings.timeout_ms / 1000.0)
        self.camera.stop()


main = node_main(RealSenseNode)

if __name__ == "__main__":
    main()
