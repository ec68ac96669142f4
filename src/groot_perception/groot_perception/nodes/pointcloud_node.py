"""``pointcloud_node``: depth + masks + intrinsics + extrinsics → ``/groot/object_points`` (docs/architecture.md).

Matches ``/groot/rgbd/depth``, ``/groot/rgbd/camera_info`` and ``/groot/masks`` by stamp, back-projects each
annotated object's valid depth into the robot base frame with the latched ``/groot/camera_extrinsics``, crops
to the workspace, drops the robot (ids not in ``object_ids``) and publishes exactly ``points_per_object``
points per object with the color stamp. An object whose mask is empty reuses its previous points (counted).
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String

from groot_common import topics
from groot_common.messages import (camera_info_to_intrinsics, depth_to_metres, image_to_array, new_episode_id,
                                       object_points_to_cloud, stamp_to_ns, transform_to_matrix)
from groot_perception.pointcloud import (POINTS_PER_OBJECT, ObjectCloudState, frame_rng, load_workspace,
                                         object_points)
from groot_common.runtime import describe, node_main
from groot_common.diagnostics import SyncMonitor

THROTTLE_S = 2.0


class PointCloudNode(Node):
    def __init__(self) -> None:
        super().__init__("pointcloud_node")
        p = self.declare_parameter
        self.points_per_object = p("points_per_object", POINTS_PER_OBJECT, describe(
            "points kept per object", min=64, max=4096, integer=True)).value
        self.object_ids = [int(i) for i in p("object_ids", [1, 2], describe(
            "mask ids of the task objects, in annotation order (the robot, annotated last, is left out)")).value]
        workspace_file = p("workspace_file", "", describe(
            "workspace bounds YAML; empty = the project's config/workspace.yaml", read_only=True)).value
        self.seed = p("seed", 0, describe(
            "seed of the point subsampling (each frame's draw is seeded by it and the frame's stamp, so a frame "
            "always gets the same points whichever frames came before)", min=0, max=2**31 - 1, integer=True)).value
        self.workspace = load_workspace(workspace_file or None)
        self.state = ObjectCloudState()
        self.T_base_camera = None
        self.base_frame = ""
        self.step_ms = deque(maxlen=1000)  # recent per-frame processing times
        self.publisher = self.create_publisher(PointCloud2, topics.OBJECT_POINTS.name, topics.OBJECT_POINTS.qos)
        self.create_subscription(TransformStamped, topics.CAMERA_EXTRINSICS.name, self.on_extrinsics,
                                 topics.CAMERA_EXTRINSICS.qos)
        self.create_subscription(String, topics.EPISODE.name, self.on_episode, topics.EPISODE.qos)
        self.episode_id = None
        self.sync = SyncMonitor(self, ["depth", "info", "masks"], 0.0, self.on_frame, topics={
            "depth": topics.RGBD_DEPTH.name, "info": topics.RGBD_CAMERA_INFO.name, "masks": topics.MASKS.name}).sync
        for stream, spec in (("depth", topics.RGBD_DEPTH), ("info", topics.RGBD_CAMERA_INFO), ("masks", topics.MASKS)):
            self.create_subscription(spec.msg_type, spec.name, self.sync.header_callback(stream), spec.qos)

    def on_episode(self, msg: String) -> None:
        """A new episode: an object hidden at its start must not borrow the last episode's points."""
        episode_id = new_episode_id(msg.data, self.episode_id)
        if episode_id is not None:
            self.episode_id = episode_id
            self.state = ObjectCloudState()   # (the synchronizer keeps the new episode's first frame)

    def on_extrinsics(self, msg: TransformStamped) -> None:
        try:
            self.T_base_camera, self.base_frame, _ = transform_to_matrix(msg, source=topics.CAMERA_EXTRINSICS.name)
        except ValueError as error:
            self.get_logger().error(str(error), throttle_duration_sec=THROTTLE_S)

    def on_frame(self, depth_msg, info_msg, masks_msg) -> None:
        if self.T_base_camera is None:
            self.get_logger().warning(f"no {topics.CAMERA_EXTRINSICS.name} yet; frame dropped",
                                      throttle_duration_sec=THROTTLE_S)
            return
        start = time.perf_counter()
        try:
            depth = depth_to_metres(image_to_array(depth_msg, source=topics.RGBD_DEPTH.name,
                                                   expected_encodings=("16UC1", "32FC1")), depth_msg.encoding)
            masks = image_to_array(masks_msg, source=topics.MASKS.name, expected_encodings=("mono8",))
            intrinsics = camera_info_to_intrinsics(info_msg, source=topics.RGBD_CAMERA_INFO.name)
            clouds = object_points(depth, masks, intrinsics, self.T_base_camera, self.object_ids,
                                   points_per_object=self.points_per_object, workspace=self.workspace,
                                   state=self.state, rng=frame_rng(self.seed, stamp_to_ns(depth_msg.header.stamp)))
        except ValueError as error:
            self.get_logger().error(f"{error}; frame dropped", throttle_duration_sec=THROTTLE_S)
            return
        ids = np.repeat(np.asarray(self.object_ids, np.uint8), self.points_per_object)
        header = Header(stamp=depth_msg.header.stamp, frame_id=self.base_frame)
        self.publisher.publish(object_points_to_cloud(clouds.reshape(-1, 3), ids, header=header))
        self.step_ms.append((time.perf_counter() - start) * 1e3)


main = node_main(PointCloudNode)

if __name__ == "__main__":
    main()
