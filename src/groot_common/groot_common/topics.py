"""The topic contract of docs/architecture.md: one home for every topic name, message type and QoS profile.

Nodes, the recorder, the bag player and the tests all take names and QoS from here, so a change to the
contract is one edit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Camera drivers publish best effort, keep last 1 (rclpy's qos_profile_sensor_data uses depth 5).
SENSOR_DATA = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
#: Perception pipeline streams: reliable, a short queue so a slow consumer sees fresh data.
PIPELINE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: Latched: a late subscriber still receives the last message (extrinsics, episode info).
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
JOINT_STATES = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: Commands: only the newest one matters.
COMMAND = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
STATE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type_name: str  # "pkg/msg/Type", as rosbag2 and rosbags write it
    qos: QoSProfile

    @property
    def msg_type(self):
        """The rclpy message class (imported on first use)."""
        return import_message_type(self.type_name)


def import_message_type(type_name: str):
    """``'sensor_msgs/msg/Image'`` → the message class."""
    import importlib
    try:
        package, kind, name = type_name.split("/")
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as error:
        raise ValueError(f"message type {type_name!r}: expected 'package/msg/Type' of an installed "
                         f"interface package ({error})") from None


TOPICS: Dict[str, TopicSpec] = {spec.name: spec for spec in (
    TopicSpec("/camera/color/image_raw", "sensor_msgs/msg/Image", SENSOR_DATA),
    TopicSpec("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", SENSOR_DATA),
    TopicSpec("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", SENSOR_DATA),
    # A source that knows its own pose (the simulator) publishes T_base_camera here; rgbd_node republishes it
    # (or the calibration file's) on /groot/camera_extrinsics. A real camera has no such topic.
    TopicSpec("/camera/extrinsics", "geometry_msgs/msg/TransformStamped", LATCHED),
    TopicSpec("/groot/rgbd/color", "sensor_msgs/msg/Image", PIPELINE),
    TopicSpec("/groot/rgbd/depth", "sensor_msgs/msg/Image", PIPELINE),
    TopicSpec("/groot/rgbd/camera_info", "sensor_msgs/msg/CameraInfo", PIPELINE),
    TopicSpec("/groot/camera_extrinsics", "geometry_msgs/msg/TransformStamped", LATCHED),
    # ... and as the static transform RViz, Foxglove and tf2 read (base frame -> camera optical frame).
    TopicSpec("/tf_static", "tf2_msgs/msg/TFMessage", LATCHED),
    TopicSpec("/groot/masks", "sensor_msgs/msg/Image", PIPELINE),
    TopicSpec("/groot/object_points", "sensor_msgs/msg/PointCloud2", PIPELINE),
    TopicSpec("/joint_states", "sensor_msgs/msg/JointState", JOINT_STATES),
    TopicSpec("/robot/ee_pose", "geometry_msgs/msg/PoseStamped", STATE),
    TopicSpec("/groot/cmd/twist", "geometry_msgs/msg/TwistStamped", COMMAND),
    TopicSpec("/groot/cmd/gripper", "std_msgs/msg/Float32", COMMAND),
    TopicSpec("/groot/episode", "std_msgs/msg/String", LATCHED),
    # The simulator's truth, for measuring perception only (never an input of the pipeline's defaults):
    # instance masks in the annotation's ids, and the task objects' poses (then the place target, if any).
    TopicSpec("/sim/masks", "sensor_msgs/msg/Image", PIPELINE),
    TopicSpec("/sim/object_poses", "geometry_msgs/msg/PoseArray", PIPELINE),
)}

CAMERA_COLOR = TOPICS["/camera/color/image_raw"]
CAMERA_DEPTH = TOPICS["/camera/aligned_depth_to_color/image_raw"]
CAMERA_INFO = TOPICS["/camera/color/camera_info"]
SOURCE_EXTRINSICS = TOPICS["/camera/extrinsics"]
RGBD_COLOR = TOPICS["/groot/rgbd/color"]
RGBD_DEPTH = TOPICS["/groot/rgbd/depth"]
RGBD_CAMERA_INFO = TOPICS["/groot/rgbd/camera_info"]
CAMERA_EXTRINSICS = TOPICS["/groot/camera_extrinsics"]
TF_STATIC = TOPICS["/tf_static"]
MASKS = TOPICS["/groot/masks"]
OBJECT_POINTS = TOPICS["/groot/object_points"]
JOINT_STATES_TOPIC = TOPICS["/joint_states"]
EE_POSE = TOPICS["/robot/ee_pose"]
CMD_TWIST = TOPICS["/groot/cmd/twist"]
CMD_GRIPPER = TOPICS["/groot/cmd/gripper"]
EPISODE = TOPICS["/groot/episode"]
SIM_MASKS = TOPICS["/sim/masks"]
SIM_OBJECT_POSES = TOPICS["/sim/object_poses"]
