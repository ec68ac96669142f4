"""``rgbd_node``: synchronized, cropped and resized RGB-D at the model resolution, plus ``T_base_camera``.

Subscribes color, aligned depth and camera_info from any source (sim bridge, bag player, a driver), matches
them by stamp, crops and resizes to ``width``×``height`` with the intrinsics adjusted, and publishes
``/groot/rgbd/{color,depth,camera_info}`` with the color stamp. ``T_base_camera`` comes from
``calibration_file`` when set, else from the source's latched ``/camera/extrinsics``; it is republished latched
on ``/groot/camera_extrinsics``. A bad frame (wrong encoding, size mismatch, out-of-order or stale stamp) or a
missing calibration gives a throttled log line and no output — never a crash.
"""

from __future__ import annotations

from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from groot_common import topics
from groot_common.messages import (array_to_image, camera_info_to_intrinsics, color_image_to_rgb, image_to_array,
                                       intrinsics_to_camera_info, matrix_to_transform, stamp_to_ns,
                                       transform_to_matrix)
from groot_perception.rgbd import RgbdFrame, StampGuard, load_calibration, prepare_frame
from groot_common.runtime import describe, node_main
from groot_common.diagnostics import SyncMonitor

THROTTLE_S = 2.0


class RgbdNode(Node):
    def __init__(self) -> None:
        super().__init__("rgbd_node")
        p = self.declare_parameter
        self.width = p("width", 224, describe("output width (model resolution)", min=16, max=2048,
                                              integer=True, read_only=True)).value
        self.height = p("height", 224, describe("output height", min=16, max=2048, integer=True,
                                                read_only=True)).value
        slop = p("slop", 0.005, describe("max stamp difference between color, depth and camera_info (s)",
                                         min=0.0, max=0.1)).value
        max_age = p("max_age", 0.0, describe("drop frames older than this against the node clock (s); 0 = off "
                                             "(lockstep sim time, bag replay)", min=0.0, max=10.0)).value
        calibration_file = p("calibration_file", "", describe(
            "T_base_camera YAML; empty = take it from the source's /camera/extrinsics", read_only=True)).value
        self.guard = StampGuard(int(max_age * 1e9) if max_age > 0 else None)
        self.extrinsics = None
        self.frames_out = 0
        self.color_pub = self.create_publisher(Image, topics.RGBD_COLOR.name, topics.RGBD_COLOR.qos)
        self.depth_pub = self.create_publisher(Image, topics.RGBD_DEPTH.name, topics.RGBD_DEPTH.qos)
        self.info_pub = self.create_publisher(CameraInfo, topics.RGBD_CAMERA_INFO.name, topics.RGBD_CAMERA_INFO.qos)
        self.extrinsics_pub = self.create_publisher(TransformStamped, topics.CAMERA_EXTRINSICS.name,
                                                    topics.CAMERA_EXTRINSICS.qos)
        try:   # tf2_msgs: on every ROS 2 install; in a PyPI venv built by scripts/setup.sh
            self.tf_static_pub = self.create_publisher(topics.TF_STATIC.msg_type, topics.TF_STATIC.name,
                                                       topics.TF_STATIC.qos)
        except ValueError as error:
            self.tf_static_pub = None
            self.get_logger().warning(f"{topics.TF_STATIC.name} not published: {error}")
        if calibration_file:
            calibration = load_calibration(calibration_file)
            self.set_extrinsics(matrix_to_transform(calibration.T_base_camera, calibration.parent_frame,
                                                    calibration.child_frame, stamp_ns=self.get_clock().now().nanoseconds),
                                f"calibration file {calibration_file}")
        else:
            self.create_subscription(TransformStamped, topics.SOURCE_EXTRINSICS.name, self.on_source_extrinsics,
                                     topics.SOURCE_EXTRINSICS.qos)
        self.sync = SyncMonitor(self, ["color", "depth", "info"], slop, self.on_frame, topics={
            "color": topics.CAMERA_COLOR.name, "depth": topics.CAMERA_DEPTH.name, "info": topics.CAMERA_INFO.name}).sync
        for stream, spec in (("color", topics.CAMERA_COLOR), ("depth", topics.CAMERA_DEPTH),
                             ("info", topics.CAMERA_INFO)):
            self.create_subscription(spec.msg_type, spec.name, self.sync.header_callback(stream), spec.qos)
        self.get_logger().info(f"rgbd at {self.width}x{self.height}, T_base_camera from "
                               f"{calibration_file or topics.SOURCE_EXTRINSICS.name}")

    def on_source_extrinsics(self, msg: TransformStamped) -> None:
        try:
            self.set_extrinsics(msg, topics.SOURCE_EXTRINSICS.name)
        except ValueError as error:
            self.get_logger().error(str(error), throttle_duration_sec=THROTTLE_S)

    def set_extrinsics(self, msg: TransformStamped, origin: str) -> None:
        transform_to_matrix(msg, source=origin)  # validates before anything is republished
        self.extrinsics = msg
        self.extrinsics_pub.publish(msg)
        if self.tf_static_pub is not None:
            self.tf_static_pub.publish(topics.TF_STATIC.msg_type(transforms=[msg]))
        self.get_logger().info(f"T_base_camera ({msg.header.frame_id} -> {msg.child_frame_id}) from {origin}")

    def on_frame(self, color_msg: Image, depth_msg: Image, info_msg: CameraInfo) -> None:
        log = self.get_logger()
        if self.extrinsics is None:
            log.warning(f"no T_base_camera yet: expected {topics.SOURCE_EXTRINSICS.name} from the source or the "
                        f"calibration_file parameter; frame dropped", throttle_duration_sec=THROTTLE_S)
            return
        stamp = stamp_to_ns(color_msg.header.stamp)
        reason = self.guard.check(stamp, self.get_clock().now().nanoseconds)
        if reason:
            log.warning(f"{topics.CAMERA_COLOR.name}: {reason}; frame dropped", throttle_duration_sec=THROTTLE_S)
            return
        try:
            color = color_image_to_rgb(color_msg, source=topics.CAMERA_COLOR.name)
            depth = image_to_array(depth_msg, source=topics.CAMERA_DEPTH.name, expected_encodings=("16UC1", "32FC1"))
            intrinsics = camera_info_to_intrinsics(info_msg, source=topics.CAMERA_INFO.name)
            frame = prepare_frame(RgbdFrame(color, depth, intrinsics), self.width, self.height)
        except ValueError as error:
            log.error(f"{error}; frame dropped", throttle_duration_sec=THROTTLE_S)
            return
        header = color_msg.header
        self.color_pub.publish(array_to_image(frame.color, "rgb8", header=header))
        self.depth_pub.publish(array_to_image(frame.depth, depth_msg.encoding if depth_msg.encoding != "mono16"
                                              else "16UC1", header=header))
        self.info_pub.publish(intrinsics_to_camera_info(frame.intrinsics, header=header))
        self.frames_out += 1


main = node_main(RgbdNode)

if __name__ == "__main__":
    main()
