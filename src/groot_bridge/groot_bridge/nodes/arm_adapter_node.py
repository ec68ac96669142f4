"""``arm_adapter_node``: ``/groot/cmd/twist`` + ``/groot/cmd/gripper`` → a real arm's command input, made safe.

A thin adapter around :class:`groot_bridge.arm_adapter.ArmAdapter` (gate, dead-man, stale stop, speed limits,
end-effector workspace box). Every ``rate_hz`` tick it publishes one command, a zero twist whenever the arm must
not move:

- ``output: servo``: ``geometry_msgs/TwistStamped`` in the base frame on ``servo_topic`` (MoveIt Servo's
  ``/servo_node/delta_twist_cmds``) and the gripper (−1 open … +1 close) as ``std_msgs/Float64`` on
  ``gripper_topic``;
- ``output: osc_delta``: ``std_msgs/Float64MultiArray`` [dx, dy, dz, dax, day, daz, gripper] on ``osc_topic``,
  normalized the deoxys way (``osc_translation_scale`` m and ``osc_rotation_scale`` rad per unit per period; a
  deoxys loop passes it to ``FrankaInterface.control("OSC_POSE", action)``).

The end-effector position comes from ``ee_pose_topic`` (``geometry_msgs/PoseStamped``, base frame). Disabled at
start: ``ros2 service call /arm_adapter/enable std_srvs/srv/SetBool "{data: true}"``; with ``deadman_topic`` set,
a ``std_msgs/Bool`` True newer than ``deadman_timeout`` is needed as well (a joystick button). State changes are
logged once; ``/diagnostics`` carries the state and counts every second.
"""

from __future__ import annotations

import time
from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Bool, Float32, Float64, Float64MultiArray
from std_srvs.srv import SetBool

from groot_bridge.arm_adapter import ACTIVE, AdapterLimits, ArmAdapter, osc_delta
from groot_common import topics
from groot_common.config_files import read_yaml
from groot_common.osc import CONTROL_HZ
from groot_common.runtime import describe, node_main

THROTTLE_S = 2.0
DIAGNOSTICS_TOPIC = "/diagnostics"


def load_limits(path: str) -> AdapterLimits:
    """``config/arm_adapter.yaml``-style file: ``workspace: {min, max}``, ``max_linear_speed``, ``max_angular_speed``."""
    values = read_yaml(path, "arm adapter limits") or {}
    workspace = values.get("workspace") if isinstance(values, dict) else None
    if not isinstance(values, dict) or not isinstance(workspace or {}, dict):
        raise ValueError(f"arm adapter limits {path}: expected a mapping with workspace: {{min, max}} and speed limits")
    workspace = workspace or {}
    unknown = set(values) - {"workspace", "max_linear_speed", "max_angular_speed"}
    if unknown or set(workspace) - {"min", "max"}:
        raise ValueError(f"arm adapter limits {path}: unknown keys {sorted(unknown | (set(workspace) - {'min', 'max'}))}"
                         f"; expected workspace.min, workspace.max, max_linear_speed, max_angular_speed")
    defaults = AdapterLimits()
    try:
        return AdapterLimits(tuple(map(float, workspace.get("min", defaults.minimum))),
                             tuple(map(float, workspace.get("max", defaults.maximum))),
                             float(values.get("max_linear_speed", defaults.max_linear)),
                             float(values.get("max_angular_speed", defaults.max_angular)))
    except (TypeError, ValueError) as error:
        raise ValueError(f"arm adapter limits {path}: {error}") from None


class ArmAdapterNode(Node):
    def __init__(self) -> None:
        super().__init__("arm_adapter")
        p = self.declare_parameter
        self.output = p("output", "servo", describe("servo: TwistStamped for MoveIt Servo; osc_delta: deoxys-style "
                                                    "normalized OSC delta", read_only=True)).value
        if self.output not in ("servo", "osc_delta"):
            raise ValueError(f"parameter output {self.output!r}: expected 'servo' or 'osc_delta'")
        limits_file = p("limits_file", "", describe("YAML with workspace.min/max (m, base frame) and speed limits; "
                                                    "empty = the built-in defaults", read_only=True)).value
        rate_hz = p("rate_hz", CONTROL_HZ, describe("command rate", min=1.0, max=1000.0, read_only=True)).value
        stale_after = p("stale_after", 0.1, describe("stop when no command arrived for this long (s)",
                                                     min=0.005, max=5.0, read_only=True)).value
        pose_stale_after = p("pose_stale_after", 0.1, describe(
            "stop when the end-effector pose is older than this (s): the bounds need it", min=0.005, max=5.0,
            read_only=True)).value
        deadman_topic = p("deadman_topic", "", describe("std_msgs/Bool that must be held True; empty = none",
                                                        read_only=True)).value
        deadman_timeout = p("deadman_timeout", 0.2, describe("a dead-man True older than this (s) counts as released",
                                                             min=0.01, max=5.0, read_only=True)).value
        enabled = p("enabled", False, describe("move from the start (simulation only); else call ~/enable",
                                               read_only=True)).value
        self.base_frame = p("base_frame", "panda_link0", describe("frame of commands and bounds", read_only=True)).value
        twist_topic = p("twist_topic", topics.CMD_TWIST.name, describe("input twist", read_only=True)).value
        gripper_topic_in = p("gripper_input_topic", topics.CMD_GRIPPER.name, describe("input gripper",
                                                                                      read_only=True)).value
        ee_topic = p("ee_pose_topic", topics.EE_POSE.name, describe("end-effector pose (base frame)",
                                                                    read_only=True)).value
        servo_topic = p("servo_topic", "/servo_node/delta_twist_cmds", describe("output: servo twist",
                                                                                read_only=True)).value
        gripper_topic = p("gripper_topic", "/arm_adapter/gripper", describe("output: servo gripper (Float64)",
                                                                            read_only=True)).value
        osc_topic = p("osc_topic", "/arm_adapter/osc_delta", describe("output: osc_delta", read_only=True)).value
        self.translation_scale = p("osc_translation_scale", 0.05, describe(
            "osc_delta: metres per unit per period (deoxys action_scale)", min=0.001, max=1.0, read_only=True)).value
        self.rotation_scale = p("osc_rotation_scale", 1.0, describe(
            "osc_delta: radians per unit per period (deoxys action_scale)", min=0.01, max=10.0, read_only=True)).value

        self.period_s = 1.0 / rate_hz
        self.adapter = ArmAdapter(load_limits(limits_file) if limits_file else AdapterLimits(),
                                  base_frame=self.base_frame, period_s=self.period_s, stale_after_s=stale_after,
                                  pose_stale_after_s=pose_stale_after,
                                  deadman_timeout_s=deadman_timeout if deadman_topic else None, enabled=enabled)
        self.state, self.counts = None, Counter()
        if self.output == "servo":
            self.twist_pub = self.create_publisher(TwistStamped, servo_topic, QoSProfile(depth=10))
            self.gripper_pub = self.create_publisher(Float64, gripper_topic, QoSProfile(depth=10))
        else:
            self.osc_pub = self.create_publisher(Float64MultiArray, osc_topic, QoSProfile(depth=10))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QoSProfile(depth=10))
        self.create_subscription(TwistStamped, twist_topic, self.on_twist, topics.CMD_TWIST.qos)
        self.create_subscription(Float32, gripper_topic_in, self.on_gripper, topics.CMD_GRIPPER.qos)
        self.create_subscription(PoseStamped, ee_topic, self.on_ee_pose, topics.EE_POSE.qos)
        if deadman_topic:
            self.create_subscription(Bool, deadman_topic, self.on_deadman, QoSProfile(depth=10))
        self.create_service(SetBool, "~/enable", self.on_enable)
        self.create_timer(self.period_s, self.on_tick)
        self.create_timer(1.0, self.publish_diagnostics)
        limits = self.adapter.limits
        self.get_logger().info(
            f"{self.output} at {rate_hz:g} Hz; box {list(limits.minimum)} .. {list(limits.maximum)} m, "
            f"{limits.max_linear:g} m/s, {limits.max_angular:g} rad/s; stale after {stale_after * 1e3:.0f} ms; "
            f"{'dead-man on ' + deadman_topic + ', ' if deadman_topic else ''}"
            f"{'enabled' if enabled else 'disabled: call ~/enable'}")

    @staticmethod
    def now() -> float:
        return time.monotonic()   # staleness is about wall time on a real arm, whatever /clock says

    def on_twist(self, msg: TwistStamped) -> None:
        v, w = msg.twist.linear, msg.twist.angular
        reason = self.adapter.command([v.x, v.y, v.z], [w.x, w.y, w.z], msg.header.frame_id, self.now())
        if reason:
            self.get_logger().error(f"{reason}; the arm is stopped", throttle_duration_sec=THROTTLE_S)

    def on_gripper(self, msg: Float32) -> None:
        reason = self.adapter.set_gripper(float(msg.data))
        if reason:
            self.get_logger().error(reason, throttle_duration_sec=THROTTLE_S)

    def on_ee_pose(self, msg: PoseStamped) -> None:
        if msg.header.frame_id not in ("", self.base_frame):
            self.get_logger().error(f"{msg.header.frame_id!r} end-effector pose: expected frame {self.base_frame!r}; "
                                    "ignored", throttle_duration_sec=THROTTLE_S)
            return
        p = msg.pose.position
        reason = self.adapter.end_effector([p.x, p.y, p.z], self.now())
        if reason:
            self.get_logger().error(f"{topics.EE_POSE.name}: {reason}; refused: the arm stops",
                                    throttle_duration_sec=THROTTLE_S)
            self.on_tick()   # stop now, not at the next tick

    def on_deadman(self, msg: Bool) -> None:
        self.adapter.deadman(bool(msg.data), self.now())

    def on_enable(self, request, response):
        self.adapter.set_enabled(request.data)
        self.on_tick()   # a disable stops the arm now, not at the next tick
        response.success, response.message = True, "enabled" if request.data else "disabled"
        self.get_logger().info(f"arm adapter {response.message}")
        return response

    def on_tick(self) -> None:
        command = self.adapter.tick(self.now())
        self.counts[command.state] += 1
        if command.state != self.state:
            if command.state == ACTIVE:   # (rclpy ties a severity to each call site: one call per severity)
                self.get_logger().info("active: forwarding commands")
            else:
                self.get_logger().warning(f"{command.state}: {command.reason}; the arm is held still")
            self.state = command.state
        if self.output == "servo":
            twist = TwistStamped()
            twist.header.stamp = self.get_clock().now().to_msg()
            twist.header.frame_id = self.base_frame
            twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = (float(v) for v in command.linear)
            twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = (float(v) for v in command.angular)
            self.twist_pub.publish(twist)
            self.gripper_pub.publish(Float64(data=float(command.gripper)))
        else:
            action = osc_delta(command, self.period_s, self.translation_scale, self.rotation_scale)
            self.osc_pub.publish(Float64MultiArray(data=[float(a) for a in action]))

    def publish_diagnostics(self) -> None:
        status = DiagnosticStatus(name=f"{self.get_name()}: arm commands", hardware_id=self.output)
        status.level = DiagnosticStatus.OK if self.state in (ACTIVE, "disabled") else DiagnosticStatus.WARN
        status.message = self.state or "starting"
        status.values = [KeyValue(key=f"{k}_ticks", value=str(v)) for k, v in sorted(self.counts.items())]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(array)


main = node_main(ArmAdapterNode)

if __name__ == "__main__":
    main()
