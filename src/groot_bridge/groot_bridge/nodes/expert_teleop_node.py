"""``expert_teleop_node``: the scripted expert driving the stand-in through the teleop command topics.

Reads ``/sim/object_poses`` and ``/robot/ee_pose`` (matched by stamp), publishes ``/groot/cmd/gripper`` then
``/groot/cmd/twist`` stamped with the observation it answers — exactly what a person's teleop would send.
The expert restarts on every ``/groot/episode`` start event.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped
from rclpy.node import Node
from std_msgs.msg import Float32, String

from groot_bridge.expert import ScriptedExpert
from groot_bridge.sim import BASE_FRAME, TASKS
from groot_common.osc import action_to_twist
from groot_common import topics
from groot_common.topics import SIM_OBJECT_POSES
from groot_common.messages import episode_event, pose_to_matrix, stamp_to_ns
from groot_common.runtime import describe, node_main
from groot_common.sync import StampSynchronizer


class ExpertTeleopNode(Node):
    def __init__(self) -> None:
        super().__init__("expert_teleop")
        self.task = self.declare_parameter("task", "stack", describe(
            f"task the expert solves: one of {', '.join(TASKS)}", read_only=True)).value
        if self.task not in TASKS:
            raise ValueError(f"task {self.task!r}: expected one of {', '.join(TASKS)}")
        self.object_count = len(TASKS[self.task].objects)
        self.expert = ScriptedExpert(self.task)
        self.sync = StampSynchronizer(["poses", "ee"], slop=0.0, queue_size=4, on_match=self.on_observation)
        self.twist_pub = self.create_publisher(TwistStamped, topics.CMD_TWIST.name, topics.CMD_TWIST.qos)
        self.gripper_pub = self.create_publisher(Float32, topics.CMD_GRIPPER.name, topics.CMD_GRIPPER.qos)
        self.create_subscription(PoseArray, SIM_OBJECT_POSES.name, self.sync.header_callback("poses"),
                                 SIM_OBJECT_POSES.qos)
        self.create_subscription(PoseStamped, topics.EE_POSE.name, self.sync.header_callback("ee"), topics.EE_POSE.qos)
        self.create_subscription(String, topics.EPISODE.name, self.on_episode, topics.EPISODE.qos)
        self.commands = 0

    def on_episode(self, msg: String) -> None:
        info = episode_event(msg.data)
        if info is None:
            self.get_logger().error(f"{topics.EPISODE.name}: unreadable event {msg.data[:80]!r}; ignored",
                                    throttle_duration_sec=1.0)
            return
        if info.get("event") == "start":
            try:
                scale = float((info.get("perturbation") or {}).get("object_scale", 1.0))
            except (AttributeError, TypeError, ValueError):
                self.get_logger().error(f"{topics.EPISODE.name}: perturbation {info.get('perturbation')!r} has no "
                                        "numeric object_scale; the expert assumes 1.0")
                scale = 1.0
            if scale != self.expert.object_scale:
                self.expert = ScriptedExpert(self.task, object_scale=scale)
            self.expert.reset()
            self.sync.reset()
            self.get_logger().info(f"new episode {info.get('episode_id')}: expert reset")

    def on_observation(self, poses: PoseArray, ee: PoseStamped) -> None:
        matrices = np.stack([pose_to_matrix(p) for p in poses.poses]) if poses.poses else np.zeros((0, 4, 4))
        if len(matrices) < self.object_count:
            self.get_logger().warning(f"{SIM_OBJECT_POSES.name}: {len(matrices)} poses, expected at least "
                                      f"{self.object_count} for {self.task}", throttle_duration_sec=1.0)
            return
        target = matrices[self.object_count] if len(matrices) > self.object_count else None
        action = self.expert.act(pose_to_matrix(ee.pose), matrices[: self.object_count], target)
        linear, angular, gripper = action_to_twist(action)
        self.gripper_pub.publish(Float32(data=float(gripper)))
        twist = TwistStamped()
        twist.header.stamp = ee.header.stamp
        twist.header.frame_id = BASE_FRAME
        twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = (float(v) for v in linear)
        twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = (float(v) for v in angular)
        self.twist_pub.publish(twist)
        self.commands += 1


main = node_main(ExpertTeleopNode)

if __name__ == "__main__":
    main()
