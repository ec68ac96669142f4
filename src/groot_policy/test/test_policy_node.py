"""policy_node as a real process: enable gate, stale-input watchdog (zero within one period, then resume),
reset clearing the history, diagnostics, lockstep stamping, and a missing checkpoint refused by name."""

import time

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Float32
from std_srvs.srv import SetBool, Trigger

from groot_common import topics
from geometry_msgs.msg import PoseStamped

from groot_common.messages import make_header, make_joint_state, object_points_to_cloud, stamp_to_ns
from groot_common.osc import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from groot_perception.pointcloud import load_workspace
from groot_common.testing import spin_until
from groot_policy.checkpoint import save_checkpoint
from groot_policy.factory import config_named
from groot_policy.model import GrootPolicyNet

CONFIG = config_named("cpu", group_size=16, gmm_hidden=(64, 64), history=4)
PERIOD = 0.05
STALE_AFTER = 0.4   # generous, so a scheduling hiccup of the loaded test machine is not mistaken for a stall
SLACK = 0.1         # ... and the same allowance for the zero twist to arrive


@pytest.fixture
def checkpoint(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, GrootPolicyNet(CONFIG), load_workspace(), {"epoch": 0})
    return path


class Probe:
    """Publishes observations stamped with the current time; records commands with their arrival time."""

    def __init__(self, context):
        self.node = Node("probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.points_pub = self.node.create_publisher(PointCloud2, topics.OBJECT_POINTS.name, topics.OBJECT_POINTS.qos)
        self.joints_pub = self.node.create_publisher(JointState, topics.JOINT_STATES_TOPIC.name,
                                                     topics.JOINT_STATES_TOPIC.qos)
        self.ee_pub = self.node.create_publisher(PoseStamped, topics.EE_POSE.name, topics.EE_POSE.qos)
        self.twists, self.grippers, self.diagnostics = [], [], []
        self.node.create_subscription(topics.CMD_TWIST.msg_type, topics.CMD_TWIST.name,
                                      lambda m: self.twists.append((time.monotonic(), m)), topics.CMD_TWIST.qos)
        self.node.create_subscription(Float32, topics.CMD_GRIPPER.name, self.grippers.append, topics.CMD_GRIPPER.qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)
        self.rng = np.random.default_rng(0)
        self.stamps = []

    def publish(self, stamp_ns=None, *, points_offset=0.0, joint_names=ARM_JOINT_NAMES + FINGER_JOINT_NAMES,
                joint_value=0.0, ee_x=0.5, joints=True, points_stamp_offset_ns=0):
        """One step: joint state, end-effector pose and object points stamped ``stamp_ns`` (now by default);
        the keywords make one of them bad."""
        stamp_ns = stamp_ns or self.node.get_clock().now().nanoseconds
        xyz = (self.rng.normal([0.55, 0.0, 0.0], 0.02, (128, 3)) + points_offset).astype(np.float32)
        ids = np.repeat(np.array([1, 2], np.uint8), 64)
        if joints:
            self.joints_pub.publish(make_joint_state(joint_names, [joint_value] * (len(joint_names) - 2)
                                                     + [0.02, -0.02], stamp_ns=stamp_ns))
        ee = PoseStamped(header=make_header(stamp_ns, "panda_link0"))
        ee.pose.position.x, ee.pose.position.z, ee.pose.orientation.w = ee_x, 1.0, 1.0
        self.ee_pub.publish(ee)
        self.points_pub.publish(object_points_to_cloud(xyz, ids, stamp_ns=stamp_ns + points_stamp_offset_ns,
                                                       frame_id="panda_link0"))
        self.stamps.append(stamp_ns)

    def stream(self, seconds, **bad):
        """Observations at 20 Hz for ``seconds`` while spinning (``bad``: Probe.publish's keywords); the
        monotonic time of the first one."""
        end = time.monotonic() + seconds
        next_at = first = time.monotonic()
        while time.monotonic() < end:
            if time.monotonic() >= next_at:
                self.publish(**bad)
                next_at += PERIOD
            self.executor.spin_once(timeout_sec=0.005)
        return first

    def spin(self, seconds):
        spin_until(self.executor, lambda: False, timeout=seconds, step=0.005)

    def call(self, srv_type, name, request):
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=20), f"{name} not offered"
        future = client.call_async(request)
        assert spin_until(self.executor, future.done, timeout=20)
        return future.result()

    def matched(self):
        return (self.points_pub.get_subscription_count() and self.joints_pub.get_subscription_count()
                and self.ee_pub.get_subscription_count())


def is_zero(twist):
    t = twist.twist
    return not any((t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z))


def diagnostic_value(array, key):
    return {kv.key: kv.value for kv in array.status[0].values}[key]


def test_enable_gate_watchdog_resume_and_reset(ros_context, spawn_node, checkpoint):
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "realtime", "stale_after": STALE_AFTER})
    probe = Probe(ros_context)
    assert spin_until(probe.executor, probe.matched, timeout=30), node.output()
    # Disabled by default: observations flow, no command goes out.
    probe.stream(0.6)
    assert not probe.twists, "a disabled policy published commands"
    assert probe.call(SetBool, "/policy_node/enable", SetBool.Request(data=True)).success
    probe.stream(1.0)
    assert probe.twists and sum(not is_zero(m) for _, m in probe.twists) >= len(probe.twists) // 2, node.output()
    # Each policy command carries the stamp of the frame it answers (a zero "no observation yet" command right
    # after enabling answers no frame and is stamped with the time it was sent).
    answered = {stamp_to_ns(m.header.stamp) for _, m in probe.twists if not is_zero(m)}
    assert answered and answered <= set(probe.stamps)
    # Input stops: within one period of the newest observation going stale the twist is zero.
    last_stamp_s = probe.stamps[-1] * 1e-9
    stopped = time.monotonic()
    clock_offset = probe.node.get_clock().now().nanoseconds * 1e-9 - stopped
    probe.spin(STALE_AFTER + 0.4)
    stale_at = last_stamp_s + STALE_AFTER - clock_offset          # monotonic time the observation became stale
    later = [(t, m) for t, m in probe.twists if t > stopped]
    zeros = [t for t, m in later if is_zero(m)]
    assert zeros, f"no zero twist after the input stopped\n{node.output()}"
    assert -0.02 <= zeros[0] - stale_at <= PERIOD + SLACK, f"zero twist {1e3 * (zeros[0] - stale_at):.0f} ms after stale"
    assert all(is_zero(m) for t, m in later if t >= zeros[0])
    assert node.wait_for_output("zero twist", timeout=5)
    # Fresh input again: the policy resumes by itself.
    count = len(probe.twists)
    probe.stream(0.6)
    assert any(not is_zero(m) for _, m in probe.twists[count:]), node.output()
    assert node.wait_for_output("policy resumed", timeout=5), node.output()
    # Diagnostics report counts and tick times; ~/reset clears the history.
    assert spin_until(probe.executor, lambda: probe.diagnostics and float(
        diagnostic_value(probe.diagnostics[-1], "stale_commands")) > 0, timeout=5)
    assert float(diagnostic_value(probe.diagnostics[-1], "tick_ms_p99")) > 0
    assert probe.call(Trigger, "/policy_node/reset", Trigger.Request()).success
    probe.diagnostics.clear()
    assert spin_until(probe.executor, lambda: probe.diagnostics, timeout=5)
    assert float(diagnostic_value(probe.diagnostics[-1], "observations")) == 0.0
    # Disabled again: nothing more is published.
    assert probe.call(SetBool, "/policy_node/enable", SetBool.Request(data=False)).success
    probe.spin(0.2)
    count = len(probe.twists)
    probe.stream(0.5)
    assert len(probe.twists) == count
    assert node.process.poll() is None


def test_lockstep_answers_each_observation_once_with_its_stamp(ros_context, spawn_node, checkpoint):
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "lockstep", "enabled": True, "warmup_observations": 1})
    probe = Probe(ros_context)
    assert spin_until(probe.executor, probe.matched, timeout=30), node.output()
    for k in range(1, 4):   # simulated time: stamps far in the past never count as stale in lockstep
        probe.publish(stamp_ns=k * 50_000_000)
        assert spin_until(probe.executor, lambda: len(probe.twists) >= k, timeout=10), node.output()
    stamps = [stamp_to_ns(m.header.stamp) for _, m in probe.twists]
    assert stamps == [50_000_000, 100_000_000, 150_000_000]
    assert is_zero(probe.twists[0][1]) and not is_zero(probe.twists[2][1])   # warm-up, then the policy
    probe.publish(stamp_ns=150_000_000)   # a re-sent frame gets the same command again, not a new one
    assert spin_until(probe.executor, lambda: len(probe.twists) >= 4, timeout=10)
    assert probe.twists[3][1].twist == probe.twists[2][1].twist


def test_lockstep_waits_for_the_state_stamped_with_the_frame(ros_context, spawn_node, checkpoint):
    """Points that overtake their step's joint state are answered only once that state arrives, never with the
    previous step's state (which would make a run depend on message order)."""
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "lockstep", "enabled": True, "warmup_observations": 0})
    probe = Probe(ros_context)
    assert spin_until(probe.executor, probe.matched, timeout=30), node.output()
    probe.publish(stamp_ns=50_000_000)
    assert spin_until(probe.executor, lambda: len(probe.twists) >= 1, timeout=10), node.output()
    xyz = probe.rng.normal([0.55, 0.0, 0.0], 0.02, (128, 3)).astype(np.float32)
    ids = np.repeat(np.array([1, 2], np.uint8), 64)
    probe.points_pub.publish(object_points_to_cloud(xyz, ids, stamp_ns=100_000_000, frame_id="panda_link0"))
    probe.spin(1.0)
    assert len(probe.twists) == 1, "answered with the previous step's joint state"
    probe.joints_pub.publish(make_joint_state(ARM_JOINT_NAMES + FINGER_JOINT_NAMES, [0.0] * 7 + [0.02, -0.02],
                                              stamp_ns=100_000_000))
    ee = PoseStamped(header=make_header(100_000_000, "panda_link0"))
    ee.pose.position.x, ee.pose.position.z, ee.pose.orientation.w = 0.5, 1.0, 1.0
    probe.ee_pub.publish(ee)
    assert spin_until(probe.executor, lambda: len(probe.twists) >= 2, timeout=10), node.output()
    assert stamp_to_ns(probe.twists[1][1].header.stamp) == 100_000_000


def test_frame_trigger_answers_each_frame_as_it_arrives_and_still_stops_when_frames_stop(ros_context, spawn_node,
                                                                                        checkpoint):
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "realtime", "trigger": "frame", "enabled": True,
        "stale_after": STALE_AFTER})
    probe = Probe(ros_context)
    assert spin_until(probe.executor, probe.matched, timeout=30), node.output()
    probe.stream(1.0)
    answered = [stamp_to_ns(m.header.stamp) for _, m in probe.twists if not is_zero(m)]
    # One command per frame, each carrying its frame's stamp; the timer adds one only when the next frame is more
    # than a period late (it holds the command: on a loaded machine the probe's stream has such gaps).
    assert len(set(answered)) >= len(probe.stamps) // 2, node.output()
    assert len(answered) - len(set(answered)) <= len(answered) // 5, node.output()
    assert set(answered) <= set(probe.stamps)
    stopped = time.monotonic()
    probe.spin(STALE_AFTER + 0.4)
    later = [(t, m) for t, m in probe.twists if t > stopped]
    assert later and is_zero(later[-1][1]), "the arm was not stopped after frames stopped"
    bad = spawn_node("groot_policy", "policy_node", parameters={"checkpoint": str(checkpoint), "trigger": "sometimes"})
    assert bad.process.wait(timeout=60) != 0 and "parameter trigger 'sometimes'" in bad.output()


def test_inference_priority_at_or_above_the_timer_is_refused_by_name(spawn_node, checkpoint):
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "realtime", "realtime_priority": 10, "inference_priority": 10})
    assert node.process.wait(timeout=30) != 0
    assert "inference_priority 10: expected below realtime_priority 10" in node.output()
    timer_unprioritized = spawn_node("groot_policy", "policy_node", parameters={   # the inference default (40) stays
        "checkpoint": str(checkpoint), "clock_mode": "realtime", "realtime_priority": 0})
    assert timer_unprioritized.process.wait(timeout=30) != 0
    assert "inference_priority 40: expected below realtime_priority 0" in timer_unprioritized.output()


def test_missing_checkpoint_is_refused_by_name(spawn_node, tmp_path):
    node = spawn_node("groot_policy", "policy_node", parameters={"checkpoint": str(tmp_path / "nope.pt")})
    assert node.process.wait(timeout=30) != 0
    assert "nope.pt: not found" in node.output()


def test_realtime_priority_is_applied_or_refused_with_a_warning(ros_context, spawn_node, checkpoint):
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "realtime", "enabled": True, "realtime_priority": 10,
        "inference_priority": 5})
    assert node.wait_for_output("inference worker thread", timeout=30), node.output()
    for what, priority in (("control timer", 10), ("inference worker", 5)):
        applied = f"{what} thread at SCHED_FIFO priority {priority}" in node.output()
        assert applied or f"{what} thread: SCHED_FIFO priority {priority} refused" in node.output()
    probe = Probe(ros_context)
    assert spin_until(probe.executor, probe.matched, timeout=30), node.output()
    probe.stream(1.0)
    assert any(not is_zero(m) for _, m in probe.twists), node.output()   # the stream goes on either way


def first_zero_after(probe, start):
    """Monotonic arrival time of the first zero twist after ``start`` (None when none)."""
    return next((t for t, m in probe.twists if t >= start and is_zero(m)), None)


def test_every_bad_input_stops_the_arm_within_a_period_names_it_and_valid_input_resumes(ros_context, spawn_node,
                                                                                        checkpoint):
    """Fault injection, one node: each bad input below (after valid input that moves the arm) gives a zero twist
    within one control period plus slack, a log line naming the input and why, and no moving command while it
    lasts; valid input then resumes the policy by itself."""
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "realtime", "enabled": True, "stale_after": STALE_AFTER})
    probe = Probe(ros_context)
    assert spin_until(probe.executor, probe.matched, timeout=30), node.output()
    hour_ns = 3600 * 10**9
    cases = [   # (Probe.publish keywords, what the log names)
        ({"stamp_ns": None, "points_stamp_offset_ns": hour_ns}, "ms ahead of this clock"),   # camera clock an hour ahead
        ({"points_offset": np.nan}, "/groot/object_points: 384 non-finite values"),
        ({"points_offset": 1e6}, "points outside the workspace"),
        ({"joint_names": ("shoulder", "elbow") + FINGER_JOINT_NAMES}, "/joint_states"),
        ({"joint_value": np.nan}, "/joint_states: non-finite joint positions"),
        ({"ee_x": np.inf}, "/robot/ee_pose position: 1 non-finite"),
    ]
    for bad, named in cases:
        bad = {k: v for k, v in bad.items() if v is not None}
        probe.stream(0.8)
        moving = [m for t, m in probe.twists[-8:] if not is_zero(m)]
        assert moving, f"valid input did not move the arm before {bad}\n{node.output()}"
        start = probe.stream(0.5, **bad)
        zero = first_zero_after(probe, start)
        assert zero is not None and zero - start <= PERIOD + SLACK, \
            f"{bad}: zero twist {None if zero is None else round(1e3 * (zero - start))} ms after it\n{node.output()}"
        assert not [m for t, m in probe.twists if t > zero + 0.01 and not is_zero(m)], f"{bad}: the arm moved on"
        print(f"fault {sorted(bad)}: zero twist {1e3 * (zero - start):.1f} ms after the first bad message")
        assert node.wait_for_output(named, timeout=5), f"{bad}: no log naming {named!r}\n{node.output()}"
        probe.twists.clear()
    probe.stream(0.8)
    assert any(not is_zero(m) for _, m in probe.twists), f"valid input did not resume the policy\n{node.output()}"
    assert node.process.poll() is None


def test_stopped_joint_states_stop_the_arm_by_receive_time(ros_context, spawn_node, checkpoint):
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(checkpoint), "clock_mode": "realtime", "enabled": True, "stale_after": STALE_AFTER})
    probe = Probe(ros_context)
    assert spin_until(probe.executor, probe.matched, timeout=30), node.output()
    probe.stream(1.0)
    assert any(not is_zero(m) for _, m in probe.twists[-8:]), node.output()
    last_joints = time.monotonic()
    probe.stream(STALE_AFTER + 0.4, joints=False)   # the camera goes on, the arm's state stops
    zero = first_zero_after(probe, last_joints)
    # the frames that follow no longer match a joint state within max_stamp_skew (0.1 s), or the state goes stale
    assert zero is not None and zero - last_joints <= STALE_AFTER + PERIOD + SLACK, node.output()
    assert node.wait_for_output("joint_states", timeout=5), node.output()
    probe.twists.clear()
    probe.stream(0.3, joints=False)
    assert probe.twists and all(is_zero(m) for _, m in probe.twists), "moved without joint states"


def test_a_checkpoint_whose_weights_give_nan_stops_the_node_and_never_sends_nan(ros_context, spawn_node, tmp_path):
    torch.manual_seed(0)
    net = GrootPolicyNet(CONFIG)
    with torch.no_grad():
        net.head.means.weight.fill_(float("nan"))   # what flipped exponent bytes do to a layer
    path = tmp_path / "nan.pt"
    save_checkpoint(path, net, load_workspace(), {"epoch": 0})
    node = spawn_node("groot_policy", "policy_node", parameters={
        "checkpoint": str(path), "clock_mode": "realtime", "enabled": True, "stale_after": STALE_AFTER})
    probe = Probe(ros_context)
    # The start-up act already sees the NaN: the node refuses to start, or stops at the first frame.
    if spin_until(probe.executor, probe.matched, timeout=30):
        probe.stream(1.0)
    assert node.process.wait(timeout=30) != 0, node.output()
    assert "non-finite" in node.output(), node.output()
    finite = lambda m: np.all(np.isfinite([m.twist.linear.x, m.twist.linear.y, m.twist.linear.z,
                                           m.twist.angular.x, m.twist.angular.y, m.twist.angular.z]))
    assert all(finite(m) for _, m in probe.twists) and all(np.isfinite(g.data) for g in probe.grippers)


@pytest.mark.parametrize("after_s", [0.3, 1.5, None])
def test_sigint_at_any_moment_of_start_up_ends_the_node_cleanly(spawn_node, checkpoint, after_s):
    """While importing torch, while loading and tracing, and once spinning: exit code 0 and no traceback."""
    import signal
    node = spawn_node("groot_policy", "policy_node", parameters={"checkpoint": str(checkpoint)})
    if after_s is None:
        assert node.wait_for_output("policy from", timeout=60), node.output()
    else:
        time.sleep(after_s)
    node.process.send_signal(signal.SIGINT)
    assert node.process.wait(timeout=30) == 0, node.output()
    assert "Traceback" not in node.output(), node.output()
