"""``policy_node``: ``/groot/object_points`` + ``/joint_states`` (+ ``/robot/ee_pose`` for configurations that use
the end-effector position) → ``/groot/cmd/twist`` + ``/groot/cmd/gripper`` (docs/policy-node.md).

(A checkpoint of the RGB-D baseline takes ``/groot/rgbd/color`` + ``/groot/rgbd/depth`` instead of the points.)

A thin adapter around :class:`groot_policy.control.ControlLoop`. What the node observes is an input strategy
(:class:`PointInput`, :class:`ImageInput`, chosen by the checkpoint's family) and when it acts is a mode strategy:
:class:`LockstepMode` acts once per observation and stamps the twist with it (what the simulated stand-in steps on);
:class:`TimerMode` (``clock_mode: realtime``) runs a ``rate_hz`` timer that publishes the command for the newest
observation (zero twist when it is stale or missing) while the network acts on a worker thread
(:class:`~groot_policy.control.BackgroundActing`), so the command period does not depend on how long one inference
takes; :class:`FrameMode` (``trigger: frame``) acts and publishes as each frame arrives. ``~/enable``
(std_srvs/SetBool) gates the output (off by default: outside simulation a person turns the policy on); ``~/reset``
and every ``/groot/episode`` start clear the history. Per-tick timing and command counts go out on ``/diagnostics``.
"""

from __future__ import annotations

import math
import sys
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, replace
from typing import Optional, Tuple

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import Float32, String
from std_srvs.srv import SetBool, Trigger

from groot_common import topics
from groot_common.messages import (cloud_to_object_points, depth_to_metres, image_to_array, joint_positions,
                                   new_episode_id, stamp_to_ns)
from groot_common.osc import ARM_JOINT_NAMES, CONTROL_HZ, FINGER_JOINT_NAMES
from groot_common.runtime import (REALTIME_SWITCH_INTERVAL_S, declare_parameters, node_main, parameter,
                                  raise_thread_priority)
from groot_common.sync import StampSynchronizer
from groot_policy.checkpoint import load_checkpoint
from groot_common.safety import INVALID, NonFiniteCommand, bounds_problem, check_command, finite_problem
from groot_policy.control import (MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED, POLICY, STOPS, BackgroundActing, Command,
                                  ControlLoop, PhaseLock, SpeedLimits)
from groot_policy.policy import Observation, Policy
from groot_policy.processing import baseline_image, gripper_opening, points_by_object

THROTTLE_S = 2.0
JOINTS, EE_POSE = "joint_states", "ee_pose"   # the state streams the safety rule keeps (with the frames')
FAULT_EXIT = 3   # the node's exit code when the policy itself fails (a non-finite command)
JOINT_BUFFER = 64   # joint states kept to match a frame's stamp (the arm publishes faster than the camera)
DIAGNOSTICS_TOPIC = "/diagnostics"


@dataclass(frozen=True)
class PolicyNodeParameters:
    checkpoint: str = parameter("", "policy checkpoint (.pt from groot_train)")
    clock_mode: str = parameter("realtime", "realtime: act at rate_hz on the newest observation; lockstep: act once "
                                "per observation", choices=("realtime", "lockstep"))
    rate_hz: float = parameter(CONTROL_HZ, "control rate in realtime mode", min=1.0, max=100.0)
    robot_state: str = parameter("newest", "realtime: the robot state (joints, gripper, end effector) a frame is "
                                 "paired with: newest, the state when the network acts on it (the objects a frame "
                                 "shows stand still until the arm moves them, the arm does not, and a frame is "
                                 "one to two control periods old by then), or frame, the state stamped with the "
                                 "frame (as in the demonstrations)", choices=("newest", "frame"))
    enabled: bool = parameter(False, "publish commands from the start (simulation); otherwise call ~/enable")
    warmup_observations: int = parameter(0, "observations that only fill the history (zero twist) before the first "
                                         "command", min=0, max=100, read_only=False)
    stale_after: float = parameter(0.085, "realtime: an input stream whose newest valid message arrived longer ago "
                                   "than this (s, by receive time) stops the arm (zero twist) until fresh input "
                                   "arrives (docs/safety.md)", min=0.01, max=5.0)
    future_tolerance: float = parameter(0.1, "a header stamp more than this (s) ahead of this node's clock is refused "
                                        "(zero twist, logged): clocks are not synchronized", min=0.0, max=10.0)
    max_stamp_skew: float = parameter(0.15, "realtime: a frame stamped further than this (s) from the newest joint "
                                      "state is refused (the camera's and the robot's clocks disagree, or the joint "
                                      "states stopped)", min=0.0, max=10.0)
    workspace_margin: float = parameter(0.1, "object points further than this (m) outside the workspace bounds "
                                        "(config/workspace.yaml) are refused as corrupt", min=0.0, max=10.0)
    watchdog_hz: float = parameter(200.0, "realtime: how often the safety rule is checked between control ticks, so "
                                   "a stop goes out within 1/watchdog_hz of an input going stale", min=1.0,
                                   max=1000.0)
    trigger: str = parameter("timer", "realtime: timer = a steady rate_hz command stream, the network acting on a "
                             "worker thread as frames arrive; frame = act and publish as each frame arrives (the "
                             "timer then only holds the command or stops the arm when frames stop)",
                             choices=("timer", "frame"))
    phase_margin: float = parameter(0.003, "trigger timer: the tick is kept this long (s) after the moment frames' "
                                    "commands are typically ready, so a command waits about this long for it",
                                    min=0.0, max=0.04)
    phase_slew: float = parameter(0.001, "trigger timer: the most (s) one period may differ from 1/rate_hz while the "
                                  "tick follows the frames' phase (bounds the command period jitter); 0 = a fixed "
                                  "phase", min=0.0, max=0.005)
    phase_quantile: float = parameter(0.99, "trigger timer: the share of frames whose command the tick waits for "
                                      "(0.5 = the typical frame: a slower one misses its tick and waits a period "
                                      "more; 0.99 = nearly all: a near-constant delay)", min=0.5, max=0.999)
    group_masking: str = parameter("masked", "random group masking at inference: masked (as in training: the shipped "
                                   "checkpoints succeed more often so, docs/results.md), unmasked, or checkpoint (its "
                                   "mask_at_inference)", choices=("masked", "unmasked", "checkpoint"))
    prepare_ahead: bool = parameter(True, "once a command is out, run the temporal transformer over the steps that "
                                    "will precede the next frame (Policy.prepare: exact), so the next tick passes "
                                    "only the new frame through it")
    torchscript: bool = parameter(True, "run the network's per-frame passes as frozen TorchScript traces "
                                  "(TracedInference: the same actions, less Python per tick; false = eager PyTorch)")
    history: int = parameter(0, "observations the temporal transformer reads (0 = the checkpoint's history; fewer "
                             "shortens the context)", min=0, max=100)
    sampling: str = parameter("mode", "mode: the GMM's most likely mean; sample: draw from the mixture",
                              choices=("mode", "sample"))
    max_linear_speed: float = parameter(MAX_LINEAR_SPEED, "per-axis twist limit, m/s", min=0.001,
                                        max=MAX_LINEAR_SPEED, read_only=False)
    max_angular_speed: float = parameter(MAX_ANGULAR_SPEED, "per-axis angular limit, rad/s", min=0.001,
                                         max=MAX_ANGULAR_SPEED, read_only=False)
    seed: int = parameter(0, "seed of sampling and of group masking", min=0, max=2**31 - 1)
    torch_threads: int = parameter(1, "CPU threads for inference (one is fastest for this small network beside the "
                                   "rest of the graph)", min=1, max=64)
    base_frame: str = parameter("panda_link0", "frame of the commanded twist")
    realtime_priority: int = parameter(50, "realtime: SCHED_FIFO priority (1-99) of the thread that runs the control "
                                       "timer, as ros2_control's controller manager runs its loop (needs "
                                       "CAP_SYS_NICE, else a warning and the default scheduler); 0 = the default "
                                       "scheduler", min=0, max=99)
    inference_priority: int = parameter(40, "realtime, trigger timer: SCHED_FIFO priority (1-98) of the inference "
                                        "worker thread, below realtime_priority so the timer still preempts it "
                                        "(needs CAP_SYS_NICE, else a warning); 0 = the default scheduler",
                                        min=0, max=98)

    def check(self) -> None:
        """What one field's range cannot say; refused naming the parameter."""
        if not self.checkpoint:
            raise ValueError("parameter checkpoint: expected the path of a groot_train checkpoint (.pt)")
        if self.clock_mode == "realtime" and self.inference_priority and \
                self.inference_priority >= (self.realtime_priority or 1):
            raise ValueError(f"parameter inference_priority {self.inference_priority}: expected below "
                             f"realtime_priority {self.realtime_priority}, so the control timer preempts inference "
                             "(with realtime_priority 0, inference_priority 0 too)")


# --- inputs: what the network observes, by checkpoint family -------------------------------------------------------
class PointInput:
    """GROOT: ``/groot/object_points``, one cloud per frame holding every task object: finite, inside the
    workspace (pointcloud_node crops to it; a margin for rounding), the policy's objects."""
    stream = "points"

    def __init__(self, node: "PolicyNode", num_objects: int, workspace, margin_m: float) -> None:
        self.node, self.num_objects, self.workspace, self.margin_m = node, num_objects, workspace, margin_m
        node.create_subscription(PointCloud2, topics.OBJECT_POINTS.name, self.on_points, topics.OBJECT_POINTS.qos)

    def on_points(self, msg: PointCloud2) -> None:
        received = time.monotonic()
        source = topics.OBJECT_POINTS.name
        try:
            xyz, ids = cloud_to_object_points(msg, source=source)
            points = points_by_object(xyz, ids, self.num_objects, source=source)
        except ValueError as error:
            self.node.refuse(self.stream, str(error))
            return
        problem = finite_problem(points, source) or bounds_problem(
            points, self.workspace.minimum, self.workspace.maximum, self.margin_m, source)
        if problem:
            self.node.refuse(self.stream, problem)
            return
        self.node.observe(stamp_to_ns(msg.header.stamp), received, points=points)

    def synthetic(self, config, workspace) -> dict:
        centre = (np.asarray(workspace.minimum) + np.asarray(workspace.maximum)) / 2
        points = np.random.default_rng(0).normal(centre, 0.01, (config.num_objects, 2 * config.group_size, 3))
        return {"points": points.astype(np.float32)}


class ImageInput:
    """The RGB-D baseline: model-resolution color + depth, matched by stamp (invalid depth is 0 to the network)."""
    stream = "images"

    def __init__(self, node: "PolicyNode", image_size: int) -> None:
        self.node, self.image_size = node, image_size
        self.sync = StampSynchronizer(["color", "depth"], slop=0.0, queue_size=4, on_match=self.on_images)
        for stream, spec in (("color", topics.RGBD_COLOR), ("depth", topics.RGBD_DEPTH)):
            node.create_subscription(spec.msg_type, spec.name, self.sync.header_callback(stream), spec.qos)

    def on_images(self, color_msg: Image, depth_msg: Image) -> None:
        received = time.monotonic()
        try:
            rgb = image_to_array(color_msg, source=topics.RGBD_COLOR.name, expected_encodings=("rgb8",))
            depth = depth_to_metres(image_to_array(depth_msg, source=topics.RGBD_DEPTH.name,
                                                   expected_encodings=("16UC1", "32FC1")), depth_msg.encoding)
        except ValueError as error:
            self.node.refuse(self.stream, str(error))
            return
        rgb, depth = baseline_image(rgb, depth, self.image_size)
        self.node.observe(stamp_to_ns(color_msg.header.stamp), received, rgb=rgb, depth=depth)

    def synthetic(self, config, workspace) -> dict:
        size = config.image_size
        return {"rgb": np.zeros((size, size, 3), np.uint8), "depth": np.ones((size, size), np.float32)}


# --- modes: when the network acts and a command goes out ---------------------------------------------------------
class LockstepMode:
    """Once per observation, as it arrives; simulated time stands still between steps, so nothing goes stale."""
    uses_timer = False

    def __init__(self, node: "PolicyNode") -> None:
        self.node = node

    def on_observation(self, stamp_ns: int) -> None:
        node = self.node
        if node.last_command is not None and node.last_command.stamp_ns == stamp_ns:
            node.publish(node.last_command)   # the stand-in re-sent a frame whose command it missed
            return
        node.run_tick()

    def on_timer(self) -> None:
        pass


class FrameMode:
    """Realtime, acting and publishing as each frame arrives; the timer holds the command or stops the arm."""
    uses_timer = True

    def __init__(self, node: "PolicyNode") -> None:
        self.node = node

    def on_observation(self, stamp_ns: int) -> None:
        self.node.run_tick()

    def on_timer(self) -> None:
        node = self.node
        if time.monotonic() - node.published_at >= node.period_s:
            node.run_tick()   # no frame answered within the period: hold, or stop


class TimerMode:
    """Realtime, a steady ``rate_hz`` stream: the worker acts on each frame, the timer publishes the newest
    finished command (or the watchdog's zero twist), its phase locked to when commands are ready."""
    uses_timer = True

    def __init__(self, node: "PolicyNode", p: PolicyNodeParameters) -> None:
        self.node = node
        sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)   # the worker holds the GIL between torch ops
        node.acting = BackgroundActing(node.loop, refresh=node.with_newest_state if node.newest_state_wanted else None)
        node.phase = PhaseLock(1.0 / p.rate_hz, p.phase_margin, p.phase_slew, quantile=p.phase_quantile)

    def on_observation(self, stamp_ns: int) -> None:
        self.node.acting.submit(self.node.latest[1], stamp_ns)

    def on_timer(self) -> None:
        node = self.node
        if node.acting.fault is not None:
            node.fail(node.acting.fault)
            return
        if not node.loop.enabled:
            return
        now = time.monotonic()
        stamp_ns, observation = node.latest if node.latest else (0, None)
        was_stalled = node.loop.stalled
        held = node.loop.watchdog(observation, stamp_ns, now)
        node.log_transition(held.kind if held is not None else POLICY, was_stalled)
        ready = node.acting.take()   # when stopped, a command computed before the stop is dropped
        if held is not None:
            ready = None
        command = held or (ready[0] if ready else node.last_command)   # else hold the newest command
        if command is not None:
            node.tick_times.append(now)
            node.publish(command)
        if ready is not None:
            node.phase.observe(now - ready[1])
        period_ns = int(node.phase.next_period() * 1e9)
        if period_ns != node.control_timer.timer_period_ns:
            node.control_timer.timer_period_ns = period_ns   # applies from this tick on (rcl: last call + period)


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("policy_node")
        p = declare_parameters(self, PolicyNodeParameters)
        p.check()
        self.clock_mode, self.base_frame, self.checkpoint = p.clock_mode, p.base_frame, p.checkpoint
        torch.set_num_threads(p.torch_threads)
        net, workspace, metadata = load_checkpoint(p.checkpoint)
        if p.group_masking != "checkpoint" and net.config.observation == "points":
            net.config = replace(net.config, mask_at_inference=p.group_masking == "masked")
        self.needs_ee = net.config.ee_dim > 0
        frames = ImageInput.stream if net.config.observation == "rgbd" else PointInput.stream
        streams = (frames, JOINTS) + ((EE_POSE,) if self.needs_ee else ())
        self.loop = ControlLoop(Policy(net, workspace, sample=p.sampling == "sample", seed=p.seed,
                                       history=p.history or None, torchscript=p.torchscript),
                                streams=streams, warmup_observations=p.warmup_observations,
                                stale_after_s=p.stale_after, future_tolerance_s=p.future_tolerance,
                                limits=SpeedLimits(p.max_linear_speed, p.max_angular_speed), enabled=p.enabled,
                                mode=p.sampling == "mode", prepare_ahead=p.prepare_ahead)
        self.max_stamp_skew_s = p.max_stamp_skew
        self.finished = Future()   # done with an exit code on a fault (run_node ends the process with it)
        self.acting: Optional[BackgroundActing] = None
        self.phase: Optional[PhaseLock] = None
        self.newest_joints: Optional[Tuple[np.ndarray, np.ndarray]] = None   # (arm, fingers) of the newest state
        self.newest_ee: Optional[np.ndarray] = None
        self.newest_state_wanted = p.clock_mode == "realtime" and p.robot_state == "newest"
        if p.clock_mode == "lockstep":
            self.mode = LockstepMode(self)
        elif p.trigger == "frame":
            self.mode = FrameMode(self)
        else:
            self.mode = TimerMode(self, p)
        if p.realtime_priority and p.clock_mode == "realtime":
            raise_thread_priority(self.get_logger(), p.realtime_priority, "control timer")   # this, the executor's thread
        if p.inference_priority and self.acting is not None:
            raise_thread_priority(self.get_logger(), p.inference_priority, "inference worker", self.acting.native_id)
        self.tick_times: "deque[float]" = deque(maxlen=2000)   # when the timer published (jitter, diagnostics)
        self.joints: "OrderedDict[int, Tuple[np.ndarray, np.ndarray]]" = OrderedDict()
        self.ee_positions: "OrderedDict[int, np.ndarray]" = OrderedDict()
        self.latest: Optional[Tuple[int, Observation]] = None
        self.last_command = None
        self.episode_id = None
        self.waiting_frame = None

        self.twist_pub = self.create_publisher(TwistStamped, topics.CMD_TWIST.name, topics.CMD_TWIST.qos)
        self.gripper_pub = self.create_publisher(Float32, topics.CMD_GRIPPER.name, topics.CMD_GRIPPER.qos)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QoSProfile(depth=10))
        self.create_subscription(JointState, topics.JOINT_STATES_TOPIC.name, self.on_joints,
                                 topics.JOINT_STATES_TOPIC.qos)
        if self.needs_ee:
            self.create_subscription(PoseStamped, topics.EE_POSE.name, self.on_ee_pose, topics.EE_POSE.qos)
        if net.config.observation == "rgbd":
            self.input = ImageInput(self, net.config.image_size)
        else:
            self.input = PointInput(self, net.config.num_objects, workspace, p.workspace_margin)
        self.warm_up_network(net.config, workspace)
        self.create_subscription(String, topics.EPISODE.name, self.on_episode, topics.EPISODE.qos)
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.create_service(SetBool, "~/enable", self.on_enable)
        self.period_s, self.published_at = 1.0 / p.rate_hz, 0.0
        if self.mode.uses_timer:
            self.control_timer = self.create_timer(self.period_s, self.mode.on_timer)
            self.create_timer(1.0 / p.watchdog_hz, self.on_watchdog)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f"policy from {p.checkpoint} ({net.config.name}, {net.config.observation}, "
                               f"{metadata.get('epoch', '?')} epochs), {p.clock_mode}, {p.sampling}, "
                               f"{'enabled' if p.enabled else 'disabled: call ~/enable'}")

    def warm_up_network(self, config, workspace) -> None:
        """One act on a synthetic observation, so the first real tick does not pay torch's lazy initialization
        (hundreds of ms, which would make the next observation stale); TracedInference has optimized its traces
        for every prefix length already."""
        inputs = self.input.synthetic(config, workspace)
        synthetic = Observation(inputs.get("points"), np.zeros(config.joint_dim), np.zeros(config.gripper_dim),
                                ee_position=np.zeros(3), rgb=inputs.get("rgb"), depth=inputs.get("depth"))
        self.loop.policy.act(synthetic)   # its draws stay in the seeded sequence (the published results ran so)
        self.loop.reset()

    # --- inputs: every message checked, its stream accepted or refused (the safety rule, docs/safety.md) ----------
    def refuse(self, stream: str, reason: str) -> None:
        """A message of ``stream`` failed its checks: the stream is invalid until its next valid message, and the
        arm stops now (not at the next tick)."""
        self.loop.guard.reject(stream, reason)
        self.get_logger().error(f"{reason}; refused: zero twist until valid {stream} arrive",
                                throttle_duration_sec=THROTTLE_S)
        self.on_watchdog()

    def stamp_ok(self, stream: str, stamp_ns: int) -> bool:
        """Refuses a stamp too far in the future of this node's clock."""
        problem = self.loop.guard.stamp_problem(stamp_ns, self.get_clock().now().nanoseconds)
        if problem:
            self.refuse(stream, f"{stream}: {problem}")
        return problem is None

    def on_joints(self, msg: JointState) -> None:
        received = time.monotonic()
        source = topics.JOINT_STATES_TOPIC.name
        try:
            arm = joint_positions(msg, ARM_JOINT_NAMES, source=source)
            fingers = joint_positions(msg, FINGER_JOINT_NAMES, source=source)
        except ValueError as error:   # names or count wrong, non-finite positions
            self.refuse(JOINTS, str(error))
            return
        if not self.stamp_ok(JOINTS, stamp_to_ns(msg.header.stamp)):
            return
        self.loop.guard.accept(JOINTS, received)
        self.joints[stamp_to_ns(msg.header.stamp)] = (arm, fingers)
        self.newest_joints = (arm, fingers)   # one assignment: the inference worker reads it
        while len(self.joints) > JOINT_BUFFER:
            self.joints.popitem(last=False)
        self.retry_waiting_frame()

    def on_ee_pose(self, msg: PoseStamped) -> None:
        received = time.monotonic()
        p = msg.pose.position
        position = np.array([p.x, p.y, p.z])
        problem = finite_problem(position, f"{topics.EE_POSE.name} position")
        if problem:
            self.refuse(EE_POSE, problem)
            return
        if not self.stamp_ok(EE_POSE, stamp_to_ns(msg.header.stamp)):
            return
        self.loop.guard.accept(EE_POSE, received)
        self.ee_positions[stamp_to_ns(msg.header.stamp)] = position
        self.newest_ee = position
        while len(self.ee_positions) > JOINT_BUFFER:
            self.ee_positions.popitem(last=False)
        self.retry_waiting_frame()

    def missing_states(self, stamp_ns: int) -> list:
        """The state topics a frame stamped ``stamp_ns`` still waits for. Lockstep: the state with that very
        stamp (the stand-in publishes both for every step); acting on the previous step's instead would make a
        run depend on which message the executor took first."""
        return [t.name for t, b in ((topics.JOINT_STATES_TOPIC, self.joints), (topics.EE_POSE, self.ee_positions))
                if (not b or (self.clock_mode == "lockstep" and stamp_ns not in b))
                and (t is topics.JOINT_STATES_TOPIC or self.needs_ee)]

    def retry_waiting_frame(self) -> None:
        if self.waiting_frame is not None and not self.missing_states(self.waiting_frame[0]):
            stamp_ns, received, frame = self.waiting_frame
            self.observe(stamp_ns, received, **frame)

    @staticmethod
    def state_at(buffer: "OrderedDict", stamp_ns: int):
        """(stamp, state): the state with the frame's stamp, else the newest one not after it (else the newest)."""
        if stamp_ns in buffer:
            return stamp_ns, buffer[stamp_ns]
        earlier = [s for s in buffer if s <= stamp_ns]
        stamp = max(earlier) if earlier else next(reversed(buffer))
        return stamp, buffer[stamp]

    def observe(self, stamp_ns: int, received_s: float, **frame) -> None:
        """A valid frame from the input strategy (points, or rgb + depth), received at ``received_s``, joined with
        the state stamped with it."""
        stream = self.input.stream
        if not self.stamp_ok(stream, stamp_ns):
            return
        missing = self.missing_states(stamp_ns)
        if missing:
            # Kept until the state arrives: a lockstep source re-sends its state with the frame's stamp, but the
            # re-sent frame itself stops at the first synchronizer, so this copy is the one that can be answered.
            self.waiting_frame = (stamp_ns, received_s, frame)
            self.get_logger().warning(f"no {' or '.join(missing)} for this frame yet; observation kept until it "
                                      f"arrives", throttle_duration_sec=THROTTLE_S)
            return
        self.waiting_frame = None
        _, (arm, fingers) = self.state_at(self.joints, stamp_ns)
        skew_s = abs(stamp_ns - max(self.joints)) * 1e-9   # against the robot's newest state, not a matched old one
        if self.clock_mode == "realtime" and skew_s > self.max_stamp_skew_s:
            self.refuse(stream, f"{stream} stamped {skew_s * 1e3:.0f} ms from the newest joint_states message "
                                f"(limit {self.max_stamp_skew_s * 1e3:.0f} ms): the joint states stopped, or the "
                                "camera's and the robot's clocks disagree")
            return
        ee = self.state_at(self.ee_positions, stamp_ns)[1] if self.needs_ee else None
        self.loop.guard.accept(stream, received_s)
        observation = Observation(frame.get("points"), arm, gripper_opening(fingers), ee_position=ee,
                                  rgb=frame.get("rgb"), depth=frame.get("depth"))
        self.latest = (stamp_ns, self.with_newest_state(observation) if self.newest_state_wanted else observation)
        self.mode.on_observation(stamp_ns)

    def with_newest_state(self, observation: Observation) -> Observation:
        """``observation`` with the robot's newest joint, gripper and end-effector state (``robot_state: newest``;
        the inference worker calls it again just before it acts)."""
        arm, fingers = self.newest_joints
        ee = self.newest_ee if self.needs_ee else None
        return replace(observation, joints=arm, gripper=gripper_opening(fingers), ee_position=ee)

    # --- episodes and services ------------------------------------------------------------------------------------
    def on_episode(self, msg: String) -> None:
        episode_id = new_episode_id(msg.data, self.episode_id)
        if episode_id is not None:
            self.episode_id = episode_id
            self.reset_history()
            self.get_logger().info(f"episode {self.episode_id}: history cleared")

    def change_loop(self, change) -> None:
        """``change(loop)``; with a worker acting, between two inferences, and nothing queued before survives."""
        if self.acting is None:
            change(self.loop)
            return
        with self.acting.exclusive() as loop:
            change(loop)

    def reset_history(self) -> None:
        self.change_loop(ControlLoop.reset)
        self.latest, self.last_command = None, None

    def on_reset(self, request, response):
        self.reset_history()
        response.success, response.message = True, "history cleared"
        return response

    def on_enable(self, request, response):
        self.change_loop(lambda loop: loop.set_enabled(request.data))
        self.latest, self.last_command = None, None
        self.tick_times.clear()   # the period jitter of the stream from here on, not across the gap
        response.success = True
        response.message = "enabled" if request.data else "disabled"
        self.get_logger().info(f"policy {response.message}")
        return response

    # --- control --------------------------------------------------------------------------------------------------
    def run_tick(self) -> None:
        stamp_ns, observation = self.latest if self.latest else (0, None)
        was_stalled = self.loop.stalled
        try:
            command = self.loop.tick(observation, stamp_ns, time.monotonic(), fresh=self.clock_mode == "realtime")
        except NonFiniteCommand as error:
            self.fail(error)
            return
        except ValueError as error:
            self.latest = None
            self.refuse(self.input.stream, f"the policy could not act on the frame ({error})")
            return
        if command is None:
            if self.clock_mode == "realtime" and self.loop.enabled and self.last_command is not None:
                self.publish(self.last_command)   # a steady 20 Hz stream: hold the newest frame's command
            return
        self.log_transition(command.kind, was_stalled)
        self.publish(command)
        self.loop.prepare()   # the next frame's work that does not need it, while it is on its way

    def on_watchdog(self) -> None:
        """Between control ticks (and on every refused message): the moment the safety rule says stop, a zero twist
        goes out, not at the next tick."""
        if not self.loop.enabled or self.loop.stalled or self.finished.done():
            return
        stamp_ns, observation = self.latest if self.latest else (0, None)
        held = self.loop.watchdog(observation, stamp_ns, time.monotonic(), fresh=self.clock_mode == "realtime")
        if held is not None:
            if self.acting is not None:
                self.acting.take()   # a command computed before the stop must not go out after it
            self.log_transition(held.kind, False)
            self.publish(held)

    def log_transition(self, kind: str, was_stalled: bool) -> None:
        if kind in STOPS:
            if not was_stalled:
                violation = self.loop.violation
                self.get_logger().warning(f"{violation if violation else kind}: zero twist")
        elif was_stalled:
            self.get_logger().info("fresh observations again: policy resumed")

    def fail(self, error: Exception) -> None:
        """The policy itself failed (a non-finite command): the arm stops and the node ends with FAULT_EXIT."""
        if self.finished.done():
            return
        self.loop.set_enabled(False)
        self.send(Command(np.zeros(3), np.zeros(3), self.loop.gripper, INVALID, 0))
        self.get_logger().error(f"policy fault: {error}; zero twist sent and policy_node stops (is the checkpoint "
                                f"{self.checkpoint} intact?)")
        self.finished.set_result(FAULT_EXIT)

    def publish(self, command: Command) -> None:
        """``command`` out, after the last check of every command path: finite (else :meth:`fail`)."""
        try:
            check_command(command.linear, command.angular, command.gripper, max_linear=math.inf,
                          max_angular=math.inf)
        except NonFiniteCommand as error:
            self.fail(error)
            return
        self.send(command)

    def send(self, command: Command) -> None:
        self.last_command = command
        self.published_at = time.monotonic()
        self.gripper_pub.publish(Float32(data=float(command.gripper)))
        twist = TwistStamped()
        if command.stamp_ns:
            twist.header.stamp.sec, twist.header.stamp.nanosec = divmod(int(command.stamp_ns), 10**9)
        else:
            twist.header.stamp = self.get_clock().now().to_msg()
        twist.header.frame_id = self.base_frame
        twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = (float(v) for v in command.linear)
        twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = (float(v) for v in command.angular)
        self.twist_pub.publish(twist)

    def close(self) -> None:
        if self.acting is not None:
            self.acting.close()

    def publish_diagnostics(self) -> None:
        stats = self.loop.statistics()
        status = DiagnosticStatus(name=f"{self.get_name()}: control loop", hardware_id=self.checkpoint)
        if not self.loop.enabled:
            status.level, status.message = DiagnosticStatus.OK, "disabled"
        elif self.loop.stalled:
            status.level, status.message = DiagnosticStatus.WARN, "stale or missing observations: zero twist"
        else:
            status.level, status.message = DiagnosticStatus.OK, "running"
        status.values = [KeyValue(key=k, value=f"{v:.3f}" if isinstance(v, float) else str(v))
                         for k, v in stats.items()]
        status.values.append(KeyValue(key="clock_mode", value=self.clock_mode))
        if self.phase is not None:
            status.values.append(KeyValue(key="phase_error_ms", value=f"{self.phase.error_s * 1e3:.3f}"))
        intervals_ms = np.diff(np.asarray(self.tick_times)) * 1e3
        if intervals_ms.size:   # consecutive timer publishes, as this process saw them
            jitter = np.abs(intervals_ms - self.period_s * 1e3)
            status.values += [KeyValue(key="period_jitter_ms_median", value=f"{np.median(jitter):.3f}"),
                              KeyValue(key="period_jitter_ms_p99", value=f"{np.percentile(jitter, 99):.3f}"),
                              KeyValue(key="period_jitter_ms_max", value=f"{jitter.max():.3f}"),
                              KeyValue(key="period_jitter_intervals", value=str(intervals_ms.size))]
        if self.acting is not None:
            status.values.append(KeyValue(key="observations_replaced", value=str(self.acting.dropped)))
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(array)


main = node_main(PolicyNode)

if __name__ == "__main__":
    main()
