"""The real-arm command adapter: bounds, speed limits, gate, dead-man, stale stop — alone and against the stand-in."""

import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from groot_bridge.arm_adapter import (ACTIVE, DEADMAN, DISABLED, NO_POSE, REJECTED, STALE, AdapterLimits, ArmAdapter,
                                      osc_delta)
from groot_bridge.nodes.arm_adapter_node import load_limits
from groot_common import topics
from groot_common.testing import spin_until

LIMITS = AdapterLimits((0.3, -0.3, 0.0), (0.7, 0.3, 0.4), max_linear=0.25, max_angular=1.0)
PERIOD = 0.05


def enabled_adapter(**kwargs):
    adapter = ArmAdapter(LIMITS, period_s=PERIOD, stale_after_s=0.1, enabled=True, **kwargs)
    adapter.end_effector([0.5, 0.0, 0.2], 0.0)
    return adapter


def test_no_command_leaves_the_box_or_the_speed_limits():
    rng = np.random.default_rng(0)
    adapter = ArmAdapter(LIMITS, period_s=PERIOD, enabled=True)
    lo, hi = np.asarray(LIMITS.minimum), np.asarray(LIMITS.maximum)
    for _ in range(3000):
        position = rng.uniform(lo - 0.1, hi + 0.1)     # a third of them outside (moved by hand)
        adapter.end_effector(position, 0.0)
        adapter.command(rng.normal(0, 0.6, 3), rng.normal(0, 3, 3), "panda_link0", 0.0)
        out = adapter.tick(0.01)
        assert out.state == ACTIVE
        assert np.all(np.abs(out.linear) <= LIMITS.max_linear) and np.all(np.abs(out.angular) <= LIMITS.max_angular)
        after = position + out.linear * PERIOD
        inside = (position >= lo) & (position <= hi)
        assert np.all((after[inside] >= lo[inside] - 1e-12) & (after[inside] <= hi[inside] + 1e-12))
        outside_distance = lambda p: np.maximum(lo - p, 0) + np.maximum(p - hi, 0)   # noqa: E731
        assert np.all(outside_distance(after) <= outside_distance(position) + 1e-12)   # never further out


def test_a_command_towards_the_bound_stops_at_it():
    adapter = enabled_adapter()
    adapter.end_effector([0.5, 0.0, 0.39], 0.0)
    adapter.command([0.0, 0.0, 0.2], [0, 0, 0], "panda_link0", 0.0)
    out = adapter.tick(0.0)
    assert out.linear[2] == pytest.approx(0.2)   # 0.01 m left: exactly one period of 0.2 m/s
    adapter.end_effector([0.5, 0.0, 0.4], 0.0)
    out = adapter.tick(0.0)
    assert out.linear[2] == 0.0 and "workspace bounds" in out.reason


def test_stale_input_stops_within_one_period_and_fresh_input_resumes():
    adapter = enabled_adapter()
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.0)
    ticks = np.arange(0.0, 0.3, PERIOD)
    states = []
    for t in ticks:
        adapter.end_effector([0.5, 0.0, 0.2], t)
        states.append(adapter.tick(t))
    first_stale = next(t for t, s in zip(ticks, states) if s.state == STALE)
    assert first_stale - 0.1 <= PERIOD + 1e-9        # the first tick past the limit
    assert all(not s.moving for s in states if s.state == STALE)
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.3)
    assert adapter.tick(0.3).state == ACTIVE


def test_gate_starts_closed_and_enabling_does_not_replay_an_old_command():
    adapter = ArmAdapter(LIMITS, period_s=PERIOD)
    adapter.end_effector([0.5, 0.0, 0.2], 0.0)
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.0)
    out = adapter.tick(0.0)
    assert out.state == DISABLED and not out.moving
    adapter.set_enabled(True)
    assert adapter.tick(0.01).state == STALE           # the command sent while disabled is gone
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.02)
    assert adapter.tick(0.03).moving
    adapter.set_enabled(False)
    assert not adapter.tick(0.04).moving


def test_deadman_must_be_held_and_fresh():
    adapter = enabled_adapter(deadman_timeout_s=0.2)
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.0)
    assert adapter.tick(0.0).state == DEADMAN
    adapter.deadman(True, 0.0)
    assert adapter.tick(0.01).state == ACTIVE
    adapter.deadman(False, 0.02)
    assert adapter.tick(0.03).state == DEADMAN
    adapter.deadman(True, 0.03)
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.25)
    assert adapter.tick(0.3).state == DEADMAN          # held, but 270 ms ago


def test_bad_commands_stop_the_arm_with_a_reason():
    adapter = enabled_adapter()
    assert "non-finite" in adapter.command([np.nan, 0, 0], [0, 0, 0], "panda_link0", 0.0)
    out = adapter.tick(0.0)
    assert out.state == REJECTED and not out.moving
    assert "expected 'panda_link0'" in adapter.command([0.1, 0, 0], [0, 0, 0], "camera", 0.0)
    assert adapter.tick(0.0).state == REJECTED
    assert "far out of range" in adapter.command([50.0, 0, 0], [0, 0, 0], "panda_link0", 0.0)
    adapter.set_gripper(1.0)
    assert "held at +1.00" in adapter.set_gripper(float("inf"))
    adapter.command([0.1, 0, 0], [0, 0, 0], "", 0.0)   # an empty frame_id is the base frame
    out = adapter.tick(0.0)
    assert out.state == ACTIVE and out.gripper == 1.0


def test_no_fresh_pose_no_motion():
    adapter = ArmAdapter(LIMITS, period_s=PERIOD, enabled=True, pose_stale_after_s=0.1)
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.0)
    assert adapter.tick(0.0).state == NO_POSE
    adapter.end_effector([0.5, 0, 0.2], 0.0)
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.15)
    assert adapter.tick(0.15).state == NO_POSE          # the pose is 150 ms old


def test_a_non_finite_pose_stops_the_arm_at_once_and_a_valid_one_resumes():
    adapter = enabled_adapter()
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.0)
    assert adapter.tick(0.01).state == ACTIVE
    assert "non-finite" in adapter.end_effector([np.nan, 0.0, 0.2], 0.02)
    out = adapter.tick(0.02)                             # well within the pose's staleness limit
    assert out.state == NO_POSE and not out.moving and "non-finite" in out.reason
    adapter.end_effector([0.5, 0.0, 0.2], 0.03)
    adapter.command([0.1, 0, 0], [0, 0, 0], "panda_link0", 0.03)
    assert adapter.tick(0.04).state == ACTIVE


def test_osc_delta_is_normalized_the_deoxys_way():
    adapter = enabled_adapter()
    adapter.command([0.2, -0.1, 0.0], [0.0, 0.0, 0.5], "panda_link0", 0.0)
    adapter.set_gripper(-1.0)
    action = osc_delta(adapter.tick(0.0), PERIOD, translation_scale=0.05, rotation_scale=1.0)
    assert np.allclose(action, [0.2, -0.1, 0.0, 0.0, 0.0, 0.025, -1.0])


def test_limits_file_errors_name_the_file(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text("workspace: {min: [0.3, -0.2, 0.0], max: [0.6, 0.2, 0.3]}\nmax_linear_speed: 0.1\n")
    limits = load_limits(str(good))
    assert limits.maximum == (0.6, 0.2, 0.3) and limits.max_linear == 0.1
    for text, message in (("workspace: {min: [0.3, 0.0], max: [0.6, 0.2, 0.3]}", "expected two finite"),
                          ("workspace: {min: [0.7, -0.2, 0.0], max: [0.6, 0.2, 0.3]}", "must exceed"),
                          ("max_speed: 1", "unknown keys"), ("- 1", "expected a mapping"),
                          ("max_linear_speed: fast", "bad.yaml")):
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(ValueError, match=message):
            load_limits(str(bad))


def test_the_stand_in_stays_inside_the_box_and_stops_when_commands_stop(ros_context, spawn_node, tmp_path):
    """sim_bridge (realtime) driven through the adapter: a command pushing up at twice the speed limit."""
    z_max = 0.16   # the lift arm starts at z ≈ 0.10 in panda_link0
    limits = tmp_path / "limits.yaml"
    limits.write_text(f"workspace: {{min: [0.2, -0.4, -0.1], max: [0.8, 0.4, {z_max}]}}\nmax_linear_speed: 0.1\n")
    spawn_node("groot_bridge", "sim_bridge_node", parameters={
        "task": "lift", "clock_mode": "realtime", "watchdog_timeout": 0.1, "publish_sim_truth": False})
    adapter = spawn_node("groot_bridge", "arm_adapter_node", parameters={
        "limits_file": str(limits), "enabled": True, "twist_topic": "/test/cmd/twist",
        "servo_topic": topics.CMD_TWIST.name, "stale_after": 0.1})
    node = Node("adapter_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    poses, commands = [], []
    node.create_subscription(PoseStamped, topics.EE_POSE.name, lambda m: poses.append(
        (time.monotonic(), m.pose.position.z)), topics.EE_POSE.qos)
    node.create_subscription(TwistStamped, topics.CMD_TWIST.name, lambda m: commands.append(
        (time.monotonic(), m.twist.linear.z)), topics.CMD_TWIST.qos)
    twist_pub = node.create_publisher(TwistStamped, "/test/cmd/twist", topics.CMD_TWIST.qos)
    assert spin_until(executor, lambda: len(poses) > 10 and commands, timeout=90), adapter.output()

    started, reached_top = time.monotonic(), []

    def push_up():
        """0.2 m/s up until 2 s after the arm reached the box's top (~0.6 s at the 0.1 m/s limit on an idle
        machine; a loaded one steps the realtime stand-in slower, so the push waits for the arm, up to 30 s)."""
        msg = TwistStamped()
        msg.header.frame_id = "panda_link0"
        msg.twist.linear.z = 0.2
        twist_pub.publish(msg)
        now = time.monotonic()
        if not reached_top and poses and poses[-1][1] > z_max - 0.01:
            reached_top.append(now)
        return (reached_top and now - reached_top[0] > 2.0) or now - started > 30.0

    spin_until(executor, push_up, timeout=35)
    stopped_pushing = time.monotonic()
    spin_until(executor, lambda: time.monotonic() - stopped_pushing > 1.0, timeout=5)
    z = np.array([p[1] for p in poses])
    assert z.max() > z_max - 0.01, f"the arm did not follow the adapter: z {z.min():.3f} .. {z.max():.3f}"
    assert z.max() <= z_max + 0.005, f"the arm overshot the box: z {z.max():.4f} > {z_max}"
    pushed = [c for t, c in commands if t < stopped_pushing]
    assert max(pushed) <= 0.1 + 1e-9, "a command above the speed limit went out"
    late = [c for t, c in commands if t > stopped_pushing + 0.1 + 0.05 + 0.05]   # stale limit + a period + transport
    assert late and all(c == 0.0 for c in late), "the adapter kept commanding after its input stopped"
    assert adapter.wait_for_output("stale", timeout=5)
    executor.shutdown()
    node.destroy_node()
