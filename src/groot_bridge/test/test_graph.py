"""The stand-in graph in real processes: collection in lockstep, record → play → record, interrupts, watchdog."""

import json
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Image

from groot_common import topics
from groot_common.diagnostics import DIAGNOSTICS_TOPIC
from groot_common.messages import image_to_array, stamp_to_ns
from groot_common.topics import SENSOR_DATA
from groot_common.bags import bag_topics, deserialize, header_stamp_ns, iter_messages, open_bag
from groot_common.runtime import resolve_executable
from groot_common.testing import module_domain_id, spin_until

REPO = Path(__file__).resolve().parents[3]
COLLECT = REPO / "config" / "graphs" / "collect.yaml"


def run_launch(args, env, timeout):
    command = [resolve_executable("groot_common", "groot_launch"), *map(str, args)]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)
    return result.returncode, result.stdout + result.stderr


def episode_events(bag):
    return [json.loads(deserialize(raw, t).data) for _, t, _, raw in iter_messages(bag, ["/groot/episode"])]


@pytest.fixture(scope="module")
def collected(tmp_path_factory, request):
    """Two stack episodes collected through the whole graph (bridge + expert + recorder, lockstep)."""
    from groot_common.runtime import ros_child_environment
    out = tmp_path_factory.mktemp("collected")
    env = ros_child_environment(domain_id=module_domain_id(request))
    code, text = run_launch([COLLECT, "-p", f"recorder.output_dir={out}", "-p", "sim_bridge.episodes=2",
                             "-p", "sim_bridge.seed=40"], env, timeout=240)
    assert code == 0, text
    return out, text


def test_collection_leaves_one_successful_bag_per_episode(collected):
    out, text = collected
    bags = sorted(p for p in out.iterdir() if p.is_dir())
    assert [b.name for b in bags] == ["stack-canonical-seed40", "stack-canonical-seed41"]
    for bag in bags:
        events = episode_events(bag)
        assert [e["event"] for e in events] == ["start", "end"] and events[1]["success"] is True
        counts = {t.name: t.count for t in bag_topics(bag)}
        steps = events[1]["steps"]
        # Lockstep: one observation per step plus the first; every one recorded on every stream.
        for name in (topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name, topics.JOINT_STATES_TOPIC.name,
                     topics.EE_POSE.name, "/sim/masks"):
            assert counts[name] == steps + 1, (bag.name, name, counts[name], steps)
        assert counts[topics.CMD_TWIST.name] >= steps and counts[topics.SOURCE_EXTRINSICS.name] >= 1


def test_commands_answer_the_observation_they_were_computed_from(collected):
    bag = sorted(p for p in collected[0].iterdir() if p.is_dir())[0]
    color = [header_stamp_ns(raw) for *_, raw in iter_messages(bag, [topics.CAMERA_COLOR.name])]
    twist = [header_stamp_ns(raw) for *_, raw in iter_messages(bag, [topics.CMD_TWIST.name])]
    assert set(twist) <= set(color) and len(set(twist)) >= len(color) - 1


def test_played_back_bag_records_identically(collected, tmp_path, ros_env):
    """bag → bag_player → recorder → bag: same message count, header stamps and bytes on every topic."""
    source = sorted(p for p in collected[0].iterdir() if p.is_dir())[0]
    graph = tmp_path / "replay.yaml"
    graph.write_text(json.dumps({"nodes": [
        {"name": "recorder", "package": "groot_bridge", "executable": "recorder_node",
         "parameters": {"output_dir": str(tmp_path / "again")}},
        {"name": "player", "package": "groot_bridge", "executable": "bag_player", "required": True,
         "parameters": {"bag": str(source), "rate": 2.0, "wait_for_topics": ["*"]}}]}))
    code, text = run_launch([graph], ros_env, timeout=120)
    assert code == 0, text
    again = tmp_path / "again" / source.name
    assert open_bag(again)

    def stamped(bag):
        out = {}
        for topic, type_name, _, raw in iter_messages(bag):
            if topic in (topics.SOURCE_EXTRINSICS.name, topics.EPISODE.name):
                continue  # latched: written into each bag as they are re-latched (counts may differ)
            out.setdefault(topic, []).append(bytes(raw))
        return out

    original, replayed = stamped(source), stamped(again)
    assert sorted(original) == sorted(replayed)
    for topic in original:
        assert len(replayed[topic]) == len(original[topic]), topic
        assert replayed[topic] == original[topic], f"{topic}: bytes differ"


def test_sigint_mid_episode_leaves_a_readable_bag(tmp_path, ros_env):
    command = [resolve_executable("groot_common", "groot_launch"), str(COLLECT), "-p",
               f"recorder.output_dir={tmp_path}", "-p", "sim_bridge.episodes=5"]
    process = subprocess.Popen(command, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline, seen = time.monotonic() + 120, ""
    while time.monotonic() < deadline and "expert reset" not in seen:
        seen += process.stdout.readline()
    bag = tmp_path / "stack-canonical-seed0"
    assert spin_wait(lambda: bag.exists() and any(bag.glob("*.mcap")) and next(bag.glob("*.mcap")).stat().st_size
                     > 2_000_000, 60)
    process.send_signal(signal.SIGINT)
    rest, _ = process.communicate(timeout=60)
    assert process.returncode == 0, seen + rest
    counts = {t.name: t.count for t in bag_topics(bag)}
    assert counts[topics.CAMERA_COLOR.name] > 5
    assert [e["event"] for e in episode_events(bag)][0] == "start"


def spin_wait(condition, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


def episode_probe(ros_context, name):
    """A node collecting the /groot/episode events (decoded) and its executor."""
    from std_msgs.msg import String
    node = Node(name, context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    events = []
    node.create_subscription(String, topics.EPISODE.name, lambda m: events.append(json.loads(m.data)),
                             topics.EPISODE.qos)
    return node, executor, events


def test_realtime_bridge_holds_still_without_commands_and_follows_them(ros_context, spawn_node):
    bridge = spawn_node("groot_bridge", "sim_bridge_node", parameters={
        "task": "lift", "clock_mode": "realtime", "watchdog_timeout": 0.1, "publish_sim_truth": False})
    node = Node("watchdog_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    poses, frames, clocks = [], [], set()
    node.create_subscription(PoseStamped, topics.EE_POSE.name, lambda m: poses.append(
        np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])), topics.EE_POSE.qos)
    node.create_subscription(Image, topics.CAMERA_DEPTH.name, lambda m: frames.append(
        (stamp_to_ns(m.header.stamp), image_to_array(m).copy())), SENSOR_DATA)
    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, lambda m: clocks.update(
        s.name for s in m.status if s.name.startswith("sim_bridge:")), 10)
    twist_pub = node.create_publisher(TwistStamped, topics.CMD_TWIST.name, topics.CMD_TWIST.qos)
    assert spin_until(executor, lambda: len(poses) > 20, timeout=90), bridge.output()
    # the camera thread's frames: stamped in order, and a real depth image of the scene (table ~1 m away)
    assert spin_until(executor, lambda: len(frames) > 10 and len(clocks) == 2, timeout=10), bridge.output()
    stamps = [stamp for stamp, _ in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert 500 < np.median(frames[-1][1]) < 3000
    assert clocks == {"sim_bridge: realtime clock", "sim_bridge: camera"}
    still = np.ptp(np.stack(poses[-10:]), axis=0).max()
    assert still < 2e-3, f"arm drifted {still} m with no commands"
    assert bridge.wait_for_output("no command within 100 ms: holding still", timeout=5)
    start = poses[-1]

    def push_up():
        msg = TwistStamped()
        msg.header.frame_id = "panda_link0"
        msg.twist.linear.z = 0.2
        twist_pub.publish(msg)
        return poses[-1][2] - start[2] > 0.03

    assert spin_until(executor, push_up, timeout=10), "the arm did not follow a fresh command"
    assert bridge.wait_for_output("commands resumed", timeout=5)
    count = len(poses)
    assert spin_until(executor, lambda: len(poses) > count + 10, timeout=10)
    drift = np.ptp(np.stack(poses[-5:]), axis=0).max()
    assert drift < 2e-3, "the arm kept moving after commands stopped"
    assert not np.array_equal(frames[0][1], frames[-1][1]), "the camera did not see the arm move"
    executor.shutdown()
    node.destroy_node()


def test_perturbation_parameters_reach_the_scene(ros_context, spawn_node):
    """Setting + per-field overrides as ROS parameters, reported in the episode event; bad values refused."""
    spawn_node("groot_bridge", "sim_bridge_node", parameters={
        "task": "lift", "setting": "camera-hard", "camera_yaw_deg": 35.0, "object_rgba": [0.1, 0.2, 0.9, 1.0],
        "table_texture": "wood-tiles", "publish_sim_truth": False})
    node, executor, events = episode_probe(ros_context, "episode_probe")
    assert spin_until(executor, lambda: events, timeout=90)
    perturbation = events[0]["perturbation"]
    assert events[0]["setting"] == "camera-hard" and perturbation["camera_yaw_deg"] == 35.0
    assert perturbation["camera_pitch_deg"] == 10.0  # from the setting, not overridden
    assert perturbation["object_rgba"] == [[0.1, 0.2, 0.9, 1.0]] and perturbation["table_texture"] == "wood-tiles"
    executor.shutdown()
    node.destroy_node()
    bad = spawn_node("groot_bridge", "sim_bridge_node", parameters={"task": "lift", "object_rgba": [0.1, 0.2]})
    assert bad.process.wait(timeout=60) != 0
    assert "parameter object_rgba: expected 4 values per colour" in bad.output()


def test_reset_service_starts_the_next_seed(ros_context, spawn_node):
    from std_srvs.srv import Trigger
    spawn_node("groot_bridge", "sim_bridge_node", parameters={"task": "lift", "seed": 5, "publish_sim_truth": False})
    node, executor, events = episode_probe(ros_context, "reset_probe")
    client = node.create_client(Trigger, "/sim_bridge/reset")
    assert spin_until(executor, lambda: client.service_is_ready() and events, timeout=90)
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, lambda: future.done() and len(events) >= 3, timeout=30)
    assert future.result().success and "seed6" in future.result().message
    assert [(e["event"], e["seed"]) for e in events[:3]] == [("start", 5), ("end", 5), ("start", 6)]
    executor.shutdown()
    node.destroy_node()


def test_lockstep_player_waits_for_each_frame_and_relatches_on_offset(ros_context, spawn_node):
    """A consumer slower than the recording still sees every frame, in order; latched state comes first."""
    from sensor_msgs.msg import Image
    from geometry_msgs.msg import TransformStamped
    bag = REPO / "bags" / "sample" / "lift-canonical-seed7"
    first_bag_time = next(iter_messages(bag))[2]
    offset = 0.5  # skips the first frames; the extrinsics published before it must be re-latched
    expected = [header_stamp_ns(raw) for _, _, bag_time, raw in iter_messages(bag, [topics.CAMERA_COLOR.name])
                if bag_time >= first_bag_time + offset * 1e9]
    node = Node("lockstep_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    seen, extrinsics = [], []
    ack = node.create_publisher(Image, "/test/ack", 10)

    def on_frame(msg):
        time.sleep(0.02)  # slower than a 20 Hz recording's share of a fast replay
        seen.append(header_stamp_ns(bytes(msg)) if isinstance(msg, bytes) else
                    msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        ack.publish(msg)

    node.create_subscription(Image, topics.CAMERA_COLOR.name, on_frame, topics.SENSOR_DATA)
    node.create_subscription(TransformStamped, topics.SOURCE_EXTRINSICS.name, extrinsics.append, topics.LATCHED)
    player = spawn_node("groot_bridge", "bag_player", parameters={
        "bag": str(bag), "lockstep_topic": "/test/ack", "start_offset": offset})
    assert spin_until(executor, lambda: player.process.poll() is not None, timeout=90), player.output()
    spin_until(executor, lambda: False, timeout=0.3)
    assert player.process.returncode == 0, player.output()
    assert seen == expected
    assert extrinsics, "the latched extrinsics recorded before the offset were not re-published"
    executor.shutdown()
    node.destroy_node()


def test_live_player_paces_frames_by_their_stamps_and_restamps_them_with_the_wall_clock(ros_context, spawn_node):
    """``live``: a recorded camera at its own rate, each frame's group on one fresh stamp, the cadence kept across
    a loop (what the latency benchmark's 20 Hz camera is)."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    bag = REPO / "bags" / "sample" / "lift-canonical-seed7"
    recorded = [header_stamp_ns(raw) for *_, raw in iter_messages(bag, [topics.CAMERA_COLOR.name])]
    recorded_interval = np.median(np.diff(recorded)) / 1e9
    node = Node("live_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    colors, depths = [], []
    clock = node.get_clock()
    node.create_subscription(Image, topics.CAMERA_COLOR.name, lambda m: colors.append(
        (clock.now().nanoseconds, m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)), qos_profile_sensor_data)
    node.create_subscription(Image, topics.CAMERA_DEPTH.name, lambda m: depths.append(
        m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec), qos_profile_sensor_data)
    player = spawn_node("groot_bridge", "bag_player", parameters={
        "bag": str(bag), "live": True, "loop": True, "topics": [topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name]})
    target = len(recorded) + 15   # into the second pass
    assert spin_until(executor, lambda: len(colors) >= target, timeout=60), player.output()
    arrivals, stamps = (np.array(v, np.int64) for v in zip(*colors))
    assert not set(stamps.tolist()) & set(recorded), "frames kept their recorded stamps"
    assert np.all(stamps <= arrivals) and np.median(arrivals - stamps) < 20e6   # stamped at capture, not later
    intervals = np.diff(stamps) / 1e9
    assert np.all(intervals > 0), "stamps went backwards (at the loop seam?)"
    assert abs(np.median(intervals) - recorded_interval) < 0.1 * recorded_interval
    seam = intervals[len(recorded) - 1]   # last frame of the first pass → first of the second
    assert 0.5 * recorded_interval < seam < 2.0 * recorded_interval, seam
    spin_until(executor, lambda: False, timeout=0.2)
    depths = {d for d in depths if d <= stamps[-1]}   # (the spin above received later frames' depths)
    assert depths <= set(stamps.tolist()), "a depth image not on its frame's new stamp"
    assert len(depths) >= 0.9 * len(stamps)
    executor.shutdown()
    node.destroy_node()


def test_lockstep_episode_without_commands_ends_as_a_failure(ros_context, spawn_node):
    """A perception or policy failure that never answers an observation must not stall a lockstep evaluation."""
    bridge = spawn_node("groot_bridge", "sim_bridge_node", parameters={
        "task": "lift", "clock_mode": "lockstep", "lockstep_giveup": 2.0, "resend_period": 0.5, "auto_reset": True,
        "publish_sim_truth": False})
    node, executor, events = episode_probe(ros_context, "giveup_probe")
    assert spin_until(executor, lambda: len(events) >= 3, timeout=90), bridge.output()
    assert [e["event"] for e in events[:3]] == ["start", "end", "start"]
    assert events[1]["success"] is False and events[1]["steps"] == 0
    assert bridge.wait_for_output("episode 0 ends as a failure", timeout=5)
    executor.shutdown()
    node.destroy_node()
