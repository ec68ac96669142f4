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

import os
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
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import Float32, String
from std_srvs.srv import SetBool, Trigger

from groot_common import topics
from groot_common.messages import (cloud_to_object_points, depth_to_metres, image_to_array, joint_positions,
                                   new_episode_id, stamp_to_ns)
from groot_common.osc import ARM_JOINT_NAMES, CONTROL_HZ, FINGER_JOINT_NAMES
from groot_common.runtime import declare_parameters, node_main, parameter
from groot_common.sync import StampSynchronizer
from groot_policy.checkpoint import load_checkpoint
from groot_policy.control import (MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED, MISSING, POLICY, STALE, BackgroundActing,
                                  ControlLoop, PhaseLock, SpeedLimits)
from groot_policy.policy import Observation, Policy
from groot_policy.processing import baseline_image, gripper_opening, points_by_object

THROTTLE_S = 2.0
JOINT_BUFFER = 64   # joint states kept to match a frame's stamp (the arm publishes faster than the camera)
DIAGNOSTICS_TOPIC = "/diagnostics"
# The worker thread's inference holds the GIL between torch ops; at CPython's default 5 ms switch interval the
# control timer could wait that long for it (command period jitter).
SWITCH_INTERVAL_S = 0.0005


@dataclass(frozen=True)
class PolicyNodeParameters:
    checkpoint: str = parameter("", "policy checkpoint (.pt from groot_train)")
    clock_mode: str = parameter("realtime", "realtime: act at rate_hz on the newest observation; lockstep: act once "
                                "per observation", choices=("realtime", "lockstep"))
    rate_hz: float = parameter(CONTROL_HZ, "control rate in realtime mode", min=1.0, max=100.0)
    enabled: bool = parameter(False, "publish commands from the start (simulation); otherwise call ~/enable")
    warmup_observations: int = parameter(0, "observations that only fill the history (zero twist) before the first "
                                         "command", min=0, max=100, read_only=False)
    stale_after: float = parameter(0.15, "an observation older than this (s) is stale: zero twist until fresh input "
                                   "arrives", min=0.01, max=5.0, read_only=False)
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
    """GROOT: ``/groot/object_points``, one cloud per frame holding every task object."""

    def __init__(self, node: "PolicyNode", num_objects: int) -> None:
        self.node, self.num_objects = node, num_objects
        node.create_subscription(PointCloud2, topics.OBJECT_POINTS.name, self.on_points, topics.OBJECT_POINTS.qos)

    def on_points(self, msg: PointCloud2) -> None:
        try:
            xyz, ids = cloud_to_object_points(msg, source=topics.OBJECT_POINTS.name)
            points = points_by_object(xyz, ids, self.num_objects, source=topics.OBJECT_POINTS.name)
        except ValueError as error:
            self.node.get_logger().error(f"{error}; observation dropped", throttle_duration_sec=THROTTLE_S)
            return
        self.node.observe(stamp_to_ns(msg.header.stamp), points=points)

    def synthetic(self, config, workspace) -> dict:
        centre = (np.asarray(workspace.minimum) + np.asarray(workspace.maximum)) / 2
        points = np.random.default_rng(0).normal(centre, 0.01, (config.num_objects, 2 * config.group_size, 3))
        return {"points": points.astype(np.float32)}


class ImageInput:
    """The RGB-D baseline: model-resolution color + depth, matched by stamp."""

    def __init__(self, node: "PolicyNode", image_size: int) -> None:
        self.node, self.image_size = node, image_size
        self.sync = StampSynchronizer(["color", "depth"], slop=0.0, queue_size=4, on_match=self.on_images)
        for stream, spec in (("color", topics.RGBD_COLOR), ("depth", topics.RGBD_DEPTH)):
            node.create_subscription(spec.msg_type, spec.name, self.sync.header_callback(stream), spec.qos)

    def on_images(self, color_msg: Image, depth_msg: Image) -> None:
        try:
            rgb = image_to_array(color_msg, source=topics.RGBD_COLOR.name, expected_encodings=("rgb8",))
            depth = depth_to_metres(image_to_array(depth_msg, source=topics.RGBD_DEPTH.name,
                                                   expected_encodings=("16UC1", "32FC1")), depth_msg.encoding)
        except ValueError as error:
            self.node.get_logger().error(f"{error}; observation dropped", throttle_duration_sec=THROTTLE_S)
            return
        rgb, depth = baseline_image(rgb, depth, self.image_size)
        self.node.observe(stamp_to_ns(color_msg.header.stamp), rgb=rgb, depth=depth)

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
        node.run_tick(age_s=0.0)

    def on_timer(self) -> None:
        pass


class FrameMode:
    """Realtime, acting and publishing as each frame arrives; the timer holds the command or stops the arm."""
    uses_timer = True

    def __init__(self, node: "PolicyNode") -> None:
        self.node = node

    def on_observation(self, stamp_ns: int) -> None:
        self.node.run_tick(age_s=max(0.0, (self.node.get_clock().now().nanoseconds - stamp_ns) * 1e-9))

    def on_timer(self) -> None:
        node = self.node
        if time.monotonic() - node.published_at >= node.period_s:
            node.run_tick(age_s=node.newest_age_s())   # no frame answered within the period: hold, or stop


class TimerMode:
    """Realtime, a steady ``rate_hz`` stream: the worker acts on each frame, the timer publishes the newest
    finished command (or the watchdog's zero twist), its phase locked to when commands are ready."""
    uses_timer = True

    def __init__(self, node: "PolicyNode", p: PolicyNodeParameters) -> None:
        self.node = node
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        node.acting = BackgroundActing(node.loop)
        node.phase = PhaseLock(1.0 / p.rate_hz, p.phase_margin, p.phase_slew, quantile=p.phase_quantile)

    def on_observation(self, stamp_ns: int) -> None:
        self.node.acting.submit(self.node.latest[1], stamp_ns)

    def on_timer(self) -> None:
        node = self.node
        if not node.loop.enabled:
            return
        now, age = time.monotonic(), node.newest_age_s()
        stamp_ns, observation = node.latest if node.latest else (0, None)
        was_stalled = node.loop.stalled
        held = node.loop.watchdog(observation, stamp_ns, age)
        node.log_transition(held.kind if held is not None else POLICY, was_stalled, age)
        ready = node.acting.take() if held is None else None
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
        self.loop = ControlLoop(Policy(net, workspace, sample=p.sampling == "sample", seed=p.seed,
                                       history=p.history or None, torchscript=p.torchscript),
                                warmup_observations=p.warmup_observations, stale_after_s=p.stale_after,
                                limits=SpeedLimits(p.max_linear_speed, p.max_angular_speed), enabled=p.enabled,
                                mode=p.sampling == "mode", prepare_ahead=p.prepare_ahead)
        self.acting: Optional[BackgroundActing] = None
        self.phase: Optional[PhaseLock] = None
        if p.clock_mode == "lockstep":
            self.mode = LockstepMode(self)
        elif p.trigger == "frame":
            self.mode = FrameMode(self)
        else:
            self.mode = TimerMode(self, p)
        if p.realtime_priority and p.clock_mode == "realtime":
            self.raise_priority(p.realtime_priority, 0, "control timer")   # 0: this (the executor's) thread
        if p.inference_priority and self.acting is not None:
            self.raise_priority(p.inference_priority, self.acting.native_id, "inference worker")
        self.tick_times: "deque[float]" = deque(maxlen=2000)   # when the timer published (jitter, diagnostics)
        self.joints: "OrderedDict[int, Tuple[np.ndarray, np.ndarray]]" = OrderedDict()
        self.ee_positions: "OrderedDict[int, np.ndarray]" = OrderedDict()
        self.latest: Optional[Tuple[int, Observation]] = None
        self.last_command = None
        self.episode_id = None
        self.waiting_frame = None
        self.needs_ee = net.config.ee_dim > 0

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
            self.input = PointInput(self, net.config.num_objects)
        self.warm_up_network(net.config, workspace)
        self.create_subscription(String, topics.EPISODE.name, self.on_episode, topics.EPISODE.qos)
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.create_service(SetBool, "~/enable", self.on_enable)
        self.period_s, self.published_at = 1.0 / p.rate_hz, 0.0
        if self.mode.uses_timer:
            self.control_timer = self.create_timer(self.period_s, self.mode.on_timer)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f"policy from {p.checkpoint} ({net.config.name}, {net.config.observation}, "
                               f"{metadata.get('epoch', '?')} epochs), {p.clock_mode}, {p.sampling}, "
                               f"{'enabled' if p.enabled else 'disabled: call ~/enable'}")

    def raise_priority(self, priority: int, thread_id: int, what: str) -> None:
        try:
            os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as error:
            self.get_logger().warning(f"{what} thread: SCHED_FIFO priority {priority} refused ({error}); it runs "
                                      "on the default scheduler")
            return
        self.get_logger().info(f"{what} thread at SCHED_FIFO priority {priority}")

    def warm_up_network(self, config, workspace) -> None:
        """One act on a synthetic observation, so the first real tick does not pay torch's lazy initialization
        (hundreds of ms, which would make the next observation stale); TracedInference has optimized its traces
        for every prefix length already."""
        inputs = self.input.synthetic(config, workspace)
        synthetic = Observation(inputs.get("points"), np.zeros(config.joint_dim), np.zeros(config.gripper_dim),
                                ee_position=np.zeros(3), rgb=inputs.get("rgb"), depth=inputs.get("depth"))
        self.loop.policy.act(synthetic)   # its draws stay in the seeded sequence (the published results ran so)
        self.loop.reset()

    # --- state inputs ---------------------------------------------------------------------------------------------
    def on_joints(self, msg: JointState) -> None:
        try:
            arm = joint_positions(msg, ARM_JOINT_NAMES, source=topics.JOINT_STATES_TOPIC.name)
            fingers = joint_positions(msg, FINGER_JOINT_NAMES, source=topics.JOINT_STATES_TOPIC.name)
        except ValueError as error:
            self.get_logger().error(f"{error}; ignored", throttle_duration_sec=THROTTLE_S)
            return
        self.joints[stamp_to_ns(msg.header.stamp)] = (arm, fingers)
        while len(self.joints) > JOINT_BUFFER:
            self.joints.popitem(last=False)
        self.retry_waiting_frame()

    def on_ee_pose(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        position = np.array([p.x, p.y, p.z])
        if not np.all(np.isfinite(position)):
            self.get_logger().error(f"{topics.EE_POSE.name}: non-finite position; ignored",
                                    throttle_duration_sec=THROTTLE_S)
            return
        self.ee_positions[stamp_to_ns(msg.header.stamp)] = position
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
            stamp_ns, frame = self.waiting_frame
            self.observe(stamp_ns, **frame)

    @staticmethod
    def state_at(buffer: "OrderedDict", stamp_ns: int):
        """The state with the frame's stamp, else the newest one not after it (else the newest)."""
        if stamp_ns in buffer:
            return buffer[stamp_ns]
        earlier = [s for s in buffer if s <= stamp_ns]
        return buffer[max(earlier)] if earlier else next(reversed(buffer.values()))

    def observe(self, stamp_ns: int, **frame) -> None:
        """A frame from the input strategy (points, or rgb + depth) joined with the state stamped with it."""
        missing = self.missing_states(stamp_ns)
        if missing:
            # Kept until the state arrives: a lockstep source re-sends its state with the frame's stamp, but the
            # re-sent frame itself stops at the first synchronizer, so this copy is the one that can be answered.
            self.waiting_frame = (stamp_ns, frame)
            self.get_logger().warning(f"no {' or '.join(missing)} for this frame yet; observation kept until it "
                                      f"arrives", throttle_duration_sec=THROTTLE_S)
            return
        self.waiting_frame = None
        arm, fingers = self.state_at(self.joints, stamp_ns)
        ee = self.state_at(self.ee_positions, stamp_ns) if self.needs_ee else None
        self.latest = (stamp_ns, Observation(frame.get("points"), arm, gripper_opening(fingers), ee_position=ee,
                                             rgb=frame.get("rgb"), depth=frame.get("depth")))
        self.mode.on_observation(stamp_ns)

    def newest_age_s(self) -> float:
        return (self.get_clock().now().nanoseconds - self.latest[0]) * 1e-9 if self.latest else float("inf")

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
    def run_tick(self, age_s: float) -> None:
        stamp_ns, observation = self.latest if self.latest else (0, None)
        was_stalled = self.loop.stalled
        try:
            command = self.loop.tick(observation, stamp_ns, age_s)
        except ValueError as error:
            self.get_logger().error(f"policy: {error}; observation dropped", throttle_duration_sec=THROTTLE_S)
            self.latest = None
            return
        if command is None:
            if self.clock_mode == "realtime" and self.loop.enabled and self.last_command is not None:
                self.publish(self.last_command)   # a steady 20 Hz stream: hold the newest frame's command
            return
        self.log_transition(command.kind, was_stalled, age_s)
        self.publish(command)
        self.loop.prepare()   # the next frame's work that does not need it, while it is on its way

    def log_transition(self, kind: str, was_stalled: bool, age_s: float) -> None:
        if kind in (STALE, MISSING):
            if not was_stalled:
                what = "no observation yet" if kind == MISSING else f"observation {age_s * 1e3:.0f} ms old"
                self.get_logger().warning(f"{what} (limit {self.loop.stale_after_s * 1e3:.0f} ms): zero twist")
        elif was_stalled:
            self.get_logger().info("fresh observations again: policy resumed")

    def publish(self, command) -> None:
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
