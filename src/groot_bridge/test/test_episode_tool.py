"""groot_episode marks a person's demonstration for the recorder: one bag per start..end, with the verdict."""

import subprocess
import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from groot_common import topics
from groot_common.bags import bag_topics
from groot_common.messages import make_joint_state
from groot_common.runtime import resolve_executable, ros_child_environment
from groot_common.testing import spin_until
from groot_policy.dataset import episode_outcome


def episode(*args, env, cwd, timeout=60):
    return subprocess.run([resolve_executable("groot_bridge", "groot_episode"), *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def test_start_and_end_make_one_bag_with_the_verdict(ros_context, spawn_node, ros_env, tmp_path):
    out = tmp_path / "bags"
    spawn_node("groot_bridge", "recorder_node", parameters={
        "output_dir": str(out), "topics": [topics.EPISODE.name, topics.JOINT_STATES_TOPIC.name]})
    node = Node("arm_stand_in", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    joints = node.create_publisher(JointState, topics.JOINT_STATES_TOPIC.name, topics.JOINT_STATES_TOPIC.qos)
    started = episode("start", "--id", "demo-a", "--task", "stack", env=ros_env, cwd=tmp_path)
    assert started.returncode == 0 and "start demo-a" in started.stdout, started.stderr
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:   # the arm, stamped on the system clock like a real driver
        joints.publish(make_joint_state(["panda_joint1"], [0.1], stamp_ns=time.time_ns()))
        executor.spin_once(timeout_sec=0.02)
    ended = episode("end", "--failure", env=ros_env, cwd=tmp_path)   # the id comes from the start
    assert ended.returncode == 0 and "end demo-a (failure)" in ended.stdout, ended.stderr
    bag = out / "demo-a"
    assert spin_until(executor, lambda: (bag / "metadata.yaml").is_file(), timeout=15)
    counts = {t.name: t.count for t in bag_topics(bag)}
    assert counts[topics.EPISODE.name] == 2 and counts[topics.JOINT_STATES_TOPIC.name] > 10
    assert episode_outcome(bag) is False
    again = episode("end", env=ros_env, cwd=tmp_path)
    assert again.returncode == 2 and "no episode started" in again.stderr
    executor.shutdown()
    node.destroy_node()


def test_no_recorder_is_an_error_and_nothing_is_remembered(tmp_path):
    lonely = ros_child_environment(domain_id=133)   # a domain no test graph uses
    result = episode("start", "--wait", "1", env=lonely, cwd=tmp_path)
    assert result.returncode == 1 and "no subscriber on /groot/episode within 1 s" in result.stderr
    assert not (tmp_path / ".groot_episode").exists()
