"""``policy_node``: ``/groot/object_points`` + ``/joint_states`` (+ ``/robot/ee_pose`` for configurations that use
the end-effector position) → ``/groot/cmd/twist`` + ``/groot/cmd/gripper``.

(A checkpoint of the RGB-D baseline takes ``/groot/rgbd/color`` + ``/groot/rgbd/depth`` instead of the points.)

A thin adapter around :class:`groot_policy.control.ControlLoop`. ``clock_mode: realtime`` runs a ``rate_hz``
timer that publishes the command for the newest observation (zero twist when it is stale or missing); the
network runs on a worker thread as each observation arrives (:class:`~groot_policy.control.BackgroundActing`),
so the command period does not depend on how long one inference takes. ``lockstep`` acts once per observation
as it arrives and stamps the twist with it, which is what the simulated stand-in steps on. The
twist carries the stamp of the camera frame it answers in both modes. ``~/enable`` (std_srvs/SetBool) gates
the output (off by default: outside simulation a person turns the policy on); ``~/reset`` and every
``/groot/episode`` start clear the history. Per-tick timing and command counts go out on ``/diagnostics``.
"""

from __future__ import annotations

import os
import sys
import time
from collections import OrderedDict, deque
from typing import Optional, Tuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import Float32, String
from std_srvs.srv import SetBool, Trigger

from groot_perception import topics
from groot_perception.messages import (cloud_to_object_points, depth_to_metres, image_to_array, joint_positions,
                                       new_episode_id, stamp_to_ns)
from groot_perception.sync import StampSynchronizer
from groot_perception.osc import ARM_JOINT_NAMES, CONTROL_HZ, FINGER_JOINT_NAMES
from groot_perception.runtime import describe, node_main
from groot_policy.checkpoint import load_checkpoint
from groot_policy.control import (MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED, MISSING, POLICY, STALE, BackgroundActing,
                                  ControlLoop, PhaseLock, SpeedLimits)
from groot_policy.dataset import baseline_image
from groot_policy.policy import Observation, Policy, gripper_opening, points_by_object

THROTTLE_S = 2.0
JOINT_BUFFER = 64   # joint states kept to match a frame's stamp (the arm publishes faster than the camera)
DIAGNOSTICS_TOPIC = "/diagnostics"
# The worker thread's inference holds the GIL between torch ops; at CPython's default 5 ms switch interval the
# control timer could wait that long for it (command period jitter).
SWITCH_INTERVAL_S = 0.0005


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("policy_node")
        p = self.declare_parameter
        checkpoint = p("checkpoint", "", describe("policy checkpoint (.pt from groot_train)", read_only=True)).value
        self.clock_mode = p("clock_mode", "realtime", describe(
            "realtime: act at rate_hz on the newest observation; lockstep: act once per observation",
            read_only=True)).value
        rate_hz = p("rate_hz", CONTROL_HZ, describe("control rate in realtime mode", min=1.0, max=100.0,
                                                   read_only=True)).value
        enabled = p("enabled", False, describe(
            "publish commands from the start (simulation); otherwise call ~/enable", read_only=True)).value
        warmup = p("warmup_observations", 0, describe(
            "observations that only fill the history (zero twist) before the first command", min=0, max=100,
            integer=True)).value
        stale_after = p("stale_after", 0.15, describe(
            "an observation older than this (s) is stale: zero twist until fresh input arrives", min=0.01,
            max=5.0)).value
        self.trigger = p("trigger", "timer", describe(
            "realtime: timer = a steady rate_hz command stream, the network acting on a worker thread as frames "
            "arrive; frame = act and publish as each frame arrives (the timer then only holds the command or stops "
            "the arm when frames stop)",
            read_only=True)).value
        if self.trigger not in ("timer", "frame"):
            raise ValueError(f"parameter trigger {self.trigger!r}: expected 'timer' or 'frame'")
        phase_margin = p("phase_margin", 0.003, describe(
            "trigger timer: the tick is kept this long (s) after the moment frames' commands are typically ready, "
            "so a command waits about this long for it (latency)", min=0.0, max=0.04, read_only=True)).value
        phase_slew = p("phase_slew", 0.001, describe(
            "trigger timer: the most (s) one period may differ from 1/rate_hz while the tick follows the frames' "
            "phase (bounds the command period jitter); 0 = a fixed phase", min=0.0, max=0.005,
            read_only=True)).value
        phase_quantile = p("phase_quantile", 0.99, describe(
            "trigger timer: the share of frames whose command the tick waits for (0.5 = the typical frame: a "
            "slower one misses its tick and waits a period more; 0.99 = nearly all: a near-constant delay)",
            min=0.5, max=0.999, read_only=True)).value
        group_masking = p("group_masking", "masked", describe(
            "random group masking at inference: masked (as in training: the shipped checkpoints succeed more "
            "often so, README closed-loop results), unmasked, or checkpoint (its mask_at_inference)",
            read_only=True)).value
        if group_masking not in ("checkpoint", "masked", "unmasked"):
            raise ValueError(f"parameter group_masking {group_masking!r}: expected checkpoint, masked or unmasked")
        prepare_ahead = p("prepare_ahead", True, describe(
            "once a command is out, run the temporal transformer over the steps that will precede the next frame "
            "(Policy.prepare: exact), so the next tick passes only the new frame through it", read_only=True)).value
        torchscript = p("torchscript", True, describe(
            "run the network's per-frame passes as frozen TorchScript traces (TracedInference: the same "
            "actions, less Python per tick; false = eager PyTorch)", read_only=True)).value
        history = p("history", 0, describe(
            "observations the temporal transformer reads (0 = the checkpoint's history; fewer shortens the context)",
            min=0, max=100, integer=True, read_only=True)).value
        sampling = p("sampling", "mode", describe(
            "mode: the GMM's most likely mean; sample: draw from the mixture", read_only=True)).value
        max_linear = p("max_linear_speed", MAX_LINEAR_SPEED, describe(
            "per-axis twist limit, m/s", min=0.001, max=MAX_LINEAR_SPEED)).value
        max_angular = p("max_angular_speed", MAX_ANGULAR_SPEED, describe(
            "per-axis angular limit, rad/s", min=0.001, max=MAX_ANGULAR_SPEED)).value
        seed = p("seed", 0, describe("seed of sampling and of group masking", min=0, max=2**31 - 1,
                                     integer=True, read_only=True)).value
        threads = p("torch_threads", 1, describe(
            "CPU threads for inference (one is fastest for this small network beside the rest of the graph)",
            min=1, max=64, integer=True, read_only=True)).value
        self.base_frame = p("base_frame", "panda_link0", describe("frame of the commanded twist",
                                                                  read_only=True)).value
        realtime_priority = p("realtime_priority", 50, describe(
            "realtime: SCHED_FIFO priority (1-99) of the thread that runs the control timer, as ros2_control's "
            "controller manager runs its loop (50 there too; needs CAP_SYS_NICE, else a warning and the default "
            "scheduler; the inference worker: inference_priority); 0 = the default scheduler", min=0, max=99,
            integer=True, read_only=True)).value
        inference_priority = p("inference_priority", 40, describe(
            "realtime, trigger timer: SCHED_FIFO priority (1-98) of the inference worker thread, below "
            "realtime_priority so the timer still preempts it (Policy.act and prepare then never wait for a CPU "
            "behind the rest of the graph; needs CAP_SYS_NICE, else a warning and the default scheduler); "
            "0 = the default scheduler", min=0, max=98, integer=True, read_only=True)).value
        if self.clock_mode not in ("realtime", "lockstep"):
            raise ValueError(f"parameter clock_mode {self.clock_mode!r}: expected 'realtime' or 'lockstep'")
        if sampling not in ("mode", "sample"):
            raise ValueError(f"parameter sampling {sampling!r}: expected 'mode' or 'sample'")
        if not checkpoint:
            raise ValueError("parameter checkpoint: expected the path of a groot_train checkpoint (.pt)")
        if self.clock_mode == "realtime" and inference_priority and inference_priority >= (realtime_priority or 1):
            raise ValueError(f"parameter inference_priority {inference_priority}: expected below realtime_priority "
                             f"{realtime_priority}, so the control timer preempts inference (with realtime_priority "
                             "0, inference_priority 0 too)")
        import torch
        torch.set_num_threads(threads)
        net, workspace, metadata = load_checkpoint(checkpoint)
        if group_masking != "checkpoint":   # the authors also mask groups at inference; measured in README
            from dataclasses import replace
            net.config = replace(net.config, mask_at_inference=group_masking == "masked")
        self.num_objects = net.config.num_objects
        self.loop = ControlLoop(Policy(net, workspace, sample=sampling == "sample", seed=seed, history=history or None,
                                       torchscript=torchscript),
                                warmup_observations=warmup, stale_after_s=stale_after,
                                limits=SpeedLimits(max_linear, max_angular), enabled=enabled,
                                mode=sampling == "mode", prepare_ahead=prepare_ahead)
        self.checkpoint = checkpoint
        self.warm_up_network(workspace)
        self.acting, self.phase = None, None
        if self.clock_mode == "realtime" and self.trigger == "timer":
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            self.acting = BackgroundActing(self.loop)
            self.phase = PhaseLock(1.0 / rate_hz, phase_margin, phase_slew, quantile=phase_quantile)
        if realtime_priority and self.clock_mode == "realtime":
            self.raise_priority(realtime_priority, 0, "control timer")   # 0: this (the executor's) thread
        if inference_priority and self.acting is not None:
            self.raise_priority(inference_priority, self.acting.native_id, "inference worker")
        self.tick_times: "deque[float]" = deque(maxlen=2000)   # when the timer published (jitter, diagnostics)
        self.joints: "OrderedDict[int, Tuple[np.ndarray, np.ndarray]]" = OrderedDict()
        self.latest: Optional[Tuple[int, Observation]] = None
        self.last_command = None
        self.episode_id = None
        self.waiting_frame = None

        self.twist_pub = self.create_publisher(TwistStamped, topics.CMD_TWIST.name, topics.CMD_TWIST.qos)
        self.gripper_pub = self.create_publisher(Float32, topics.CMD_GRIPPER.name, topics.CMD_GRIPPER.qos)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QoSProfile(depth=10))
        self.create_subscription(JointState, topics.JOINT_STATES_TOPIC.name, self.on_joints,
                                 topics.JOINT_STATES_TOPIC.qos)
        self.needs_ee = net.config.ee_dim > 0
        self.ee_positions: "OrderedDict[int, np.ndarray]" = OrderedDict()
        if self.needs_ee:
            self.create_subscription(PoseStamped, topics.EE_POSE.name, self.on_ee_pose, topics.EE_POSE.qos)
        self.image_input = net.config.observation == "rgbd"
        if self.image_input:   # the end-to-end baseline: model-resolution color + depth instead of object points
            self.image_sync = StampSynchronizer(["color", "depth"], slop=0.0, queue_size=4, on_match=self.on_images)
            for stream, spec in (("color", topics.RGBD_COLOR), ("depth", topics.RGBD_DEPTH)):
                self.create_subscription(spec.msg_type, spec.name, self.image_sync.header_callback(stream), spec.qos)
        else:
            self.create_subscription(PointCloud2, topics.OBJECT_POINTS.name, self.on_points, topics.OBJECT_POINTS.qos)
        self.create_subscription(String, topics.EPISODE.name, self.on_episode, topics.EPISODE.qos)
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.create_service(SetBool, "~/enable", self.on_enable)
        self.period_s, self.published_at = 1.0 / rate_hz, 0.0
        if self.clock_mode == "realtime":
            self.control_timer = self.create_timer(1.0 / rate_hz, self.on_timer)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f"policy from {checkpoint} ({net.config.name}, {self.num_objects} objects, "
                               f"{metadata.get('epoch', '?')} epochs), {self.clock_mode}, {sampling}, "
                               f"{'enabled' if enabled else 'disabled: call ~/enable'}")

    def raise_priority(self, priority: int, thread_id: int, what: str) -> None:
        try:
            os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as error:
            self.get_logger().warning(f"{what} thread: SCHED_FIFO priority {priority} refused ({error}); it runs "
                                      "on the default scheduler")
            return
        self.get_logger().info(f"{what} thread at SCHED_FIFO priority {priority}")

    def warm_up_network(self, workspace) -> None:
        """One act on a synthetic observation, so the first real tick does not pay torch's lazy initialization
        (hundreds of ms, which would make the next observation stale); TracedInference has optimized its traces
        for every prefix length already."""
        c = self.loop.policy.net.config
        centre = (np.asarray(workspace.minimum) + np.asarray(workspace.maximum)) / 2
        points = np.random.default_rng(0).normal(centre, 0.01, (c.num_objects, 2 * c.group_size, 3))
        size = c.image_size
        synthetic = Observation(points.astype(np.float32), np.zeros(c.joint_dim), np.zeros(c.gripper_dim),
                                ee_position=np.zeros(3), rgb=np.zeros((size, size, 3), np.uint8),
                                depth=np.ones((size, size)))
        self.loop.policy.act(synthetic)   # its draws stay in the seeded sequence (the results were measured so)
        self.loop.reset()

    # --- inputs -------------------------------------------------------------------------------------------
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

    def missing_states(self, stamp_ns: int) -> list:
        """The state topics a frame stamped ``stamp_ns`` still waits for. Lockstep: the state with that very
        stamp (the stand-in publishes both for every step); acting on the previous step's instead would make a
        run depend on which message the executor took first."""
        return [t.name for t, b in ((topics.JOINT_STATES_TOPIC, self.joints), (topics.EE_POSE, self.ee_positions))
                if (not b or (self.clock_mode == "lockstep" and stamp_ns not in b))
                and (t is topics.JOINT_STATES_TOPIC or self.needs_ee)]

    def retry_waiting_frame(self) -> None:
        if self.waiting_frame is not None and not self.missing_states(self.waiting_frame[0]):
            stamp_ns, points, rgb, depth = self.waiting_frame
            self.observe(stamp_ns, points=points, rgb=rgb, depth=depth)

    def on_ee_pose(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        position = np.array([p.x, p.y, p.z])
        if not np.all(np.isfinite(position)):
            self.get_logger().error(f"{topics.EE_POSE.name}: non-finite position; ignored", throttle_duration_sec=THROTTLE_S)
            return
        self.ee_positions[stamp_to_ns(msg.header.stamp)] = position
        while len(self.ee_positions) > JOINT_BUFFER:
            self.ee_positions.popitem(last=False)
        self.retry_waiting_frame()

    @staticmethod
    def state_at(buffer: "OrderedDict", stamp_ns: int):
        """The state with the frame's stamp, else the newest one not after it (else the newest)."""
        if stamp_ns in buffer:
            return buffer[stamp_ns]
        earlier = [s for s in buffer if s <= stamp_ns]
        return buffer[max(earlier)] if earlier else next(reversed(buffer.values()))

    def on_points(self, msg: PointCloud2) -> None:
        try:
            xyz, ids = cloud_to_object_points(msg, source=topics.OBJECT_POINTS.name)
            points = points_by_object(xyz, ids, self.num_objects, source=topics.OBJECT_POINTS.name)
        except ValueError as error:
            self.get_logger().error(f"{error}; observation dropped", throttle_duration_sec=THROTTLE_S)
            return
        self.observe(stamp_to_ns(msg.header.stamp), points=points)

    def on_images(self, color_msg: Image, depth_msg: Image) -> None:
        try:
            rgb = image_to_array(color_msg, source=topics.RGBD_COLOR.name, expected_encodings=("rgb8",))
            depth = depth_to_metres(image_to_array(depth_msg, source=topics.RGBD_DEPTH.name,
                                                   expected_encodings=("16UC1", "32FC1")), depth_msg.encoding)
        except ValueError as error:
            self.get_logger().error(f"{error}; observation dropped", throttle_duration_sec=THROTTLE_S)
            return
        rgb, depth = baseline_image(rgb, depth, self.loop.policy.net.config.image_size)
        self.observe(stamp_to_ns(color_msg.header.stamp), rgb=rgb, depth=depth)

    def observe(self, stamp_ns: int, points=None, rgb=None, depth=None) -> None:
        missing = self.missing_states(stamp_ns)
        if missing:
            # Kept until the state arrives: a lockstep source re-sends its state with the frame's stamp, but the
            # re-sent frame itself stops at the first synchronizer, so this copy is the one that can be answered.
            self.waiting_frame = (stamp_ns, points, rgb, depth)
            self.get_logger().warning(f"no {' or '.join(missing)} for this frame yet; observation kept until it "
                                      f"arrives", throttle_duration_sec=THROTTLE_S)
            return
        self.waiting_frame = None
        arm, fingers = self.state_at(self.joints, stamp_ns)
        ee = self.state_at(self.ee_positions, stamp_ns) if self.needs_ee else None
        self.latest = (stamp_ns, Observation(points, arm, gripper_opening(fingers), ee_position=ee, rgb=rgb,
                                             depth=depth))
        if self.acting is not None:
            self.acting.submit(self.latest[1], stamp_ns)
            return
        if self.clock_mode == "realtime":   # trigger: frame
            self.run_tick(age_s=max(0.0, (self.get_clock().now().nanoseconds - stamp_ns) * 1e-9))
            return
        if self.clock_mode == "lockstep":
            if self.last_command is not None and self.last_command.stamp_ns == stamp_ns:
                self.publish(self.last_command)   # the stand-in re-sent a frame whose command it missed
                return
            self.run_tick(age_s=0.0)   # simulated time stands still between steps: nothing goes stale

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

    # --- control ------------------------------------------------------------------------------------------
    def on_timer(self) -> None:
        age = (self.get_clock().now().nanoseconds - self.latest[0]) * 1e-9 if self.latest else float("inf")
        if self.acting is None:   # trigger: frame
            if time.monotonic() - self.published_at >= self.period_s:
                self.run_tick(age_s=age)   # no frame answered within the period: hold the command, or stop
            return
        if not self.loop.enabled:
            return
        now = time.monotonic()
        stamp_ns, observation = self.latest if self.latest else (0, None)
        was_stalled = self.loop.stalled
        held = self.loop.watchdog(observation, stamp_ns, age)
        self.log_transition(held.kind if held is not None else POLICY, was_stalled, age)
        ready = self.acting.take() if held is None else None
        command = held or (ready[0] if ready else self.last_command)   # else hold the newest command: a steady stream
        if command is not None:
            self.tick_times.append(now)
            self.publish(command)
        if ready is not None:
            self.phase.observe(now - ready[1])
        period_ns = int(self.phase.next_period() * 1e9)
        if period_ns != self.control_timer.timer_period_ns:
            self.control_timer.timer_period_ns = period_ns   # applies from this tick on (rcl: last call + period)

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
