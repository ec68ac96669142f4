"""``sim_bridge_node``: the robosuite Panda stand-in behind the docs/architecture.md topic contract.

Publishes the camera (color rgb8, depth 16UC1 mm, camera_info), its true ``T_base_camera`` (latched, on
``/camera/extrinsics``: what rgbd_node takes from a source that knows its pose), ``/joint_states``,
``/robot/ee_pose``, ``/groot/episode`` and, for measuring perception only, ``/sim/masks`` and
``/sim/object_poses`` (PoseArray: the task objects in annotation order, then the place target for stack and
pick_place_can). Takes ``/groot/cmd/twist`` + ``/groot/cmd/gripper``.

Clocks (docs/simulation.md): ``lockstep`` publishes an observation and ``/clock`` and steps only when the twist stamped
with that observation's stamp arrives (deterministic under any load); ``realtime`` steps physics at 20 Hz of wall
time with the newest command (zero-order hold), holds still when no command arrived within ``watchdog_timeout``,
and leaves the camera to a thread of its own (:class:`groot_bridge.camera_thread.CameraThread`) that exposes
frames of the newest state at ``camera_rate``.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import asdict, fields
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float32, String
from std_srvs.srv import Trigger

from groot_bridge.camera_faults import CameraFaults, FrameSchedule, corrupt_depth
from groot_bridge.camera_thread import CameraFrame, CameraThread
from groot_bridge.commands import check_twist_command
from groot_bridge.libero_sim import libero_installed, libero_python
from groot_bridge.settings import SETTINGS, perturbation_for_task
from groot_bridge.step_timing import StepTiming
from groot_common.osc import CONTROL_HZ
from groot_bridge.sim import (ARM_JOINTS, BASE_FRAME, CAMERA_FRAME, FINGER_JOINTS, TASKS, Observation,
                              Perturbation)
from groot_bridge.simulators import make_sim_task
from groot_common import topics
from groot_common.camera import CameraIntrinsics
from groot_common.messages import (array_to_image, intrinsics_to_camera_info, make_header, make_joint_state,
                                       matrix_to_pose, matrix_to_transform, ns_to_stamp, stamp_to_ns)
from groot_common.diagnostics import DIAGNOSTICS_TOPIC, diagnostic_array
from groot_common.safety import INVALID, StreamGuard
from groot_common.runtime import (REALTIME_SWITCH_INTERVAL_S, RunInInterpreter, describe, node_main,
                                  raise_thread_priority)
from groot_common.topics import LATCHED, SENSOR_DATA, TopicSpec

#: How each Perturbation field travels as a ROS parameter.
PERTURBATION_PARAMETERS = {
    "camera_yaw_deg": "float", "camera_pitch_deg": "float", "camera_shift": "xyz", "table_rgba": "rgba",
    "floor_rgba": "rgba", "wall_rgba": "rgba", "table_texture": "texture", "floor_texture": "texture",
    "wall_texture": "texture", "light_scale": "float", "light_direction": "xyz", "object_scale": "float",
    "object_aspect": "float", "object_rgba": "rgba list", "distractors": "int", "camera_bump_shift": "xyz",
    "camera_bump_yaw_deg": "float", "camera_bump_pitch_deg": "float", "object_category": "name",
    "lookalikes": "int", "lookalike_delta_e": "float", "lookalike_size_spread": "float",
    "lookalike_clearance_m": "float"}
PARAMETER_TYPES = {"float": Parameter.Type.DOUBLE, "int": Parameter.Type.INTEGER, "texture": Parameter.Type.STRING,
                   "name": Parameter.Type.STRING, "xyz": Parameter.Type.DOUBLE_ARRAY,
                   "rgba": Parameter.Type.DOUBLE_ARRAY, "rgba list": Parameter.Type.DOUBLE_ARRAY}
SIM_MASKS, SIM_OBJECT_POSES = topics.SIM_MASKS, topics.SIM_OBJECT_POSES
CLOCK = TopicSpec("/clock", "rosgraph_msgs/msg/Clock", topics.STATE)
#: Lockstep sim time starts here so that stamps are never zero (0 reads as "unset" in many tools).
SIM_EPOCH_NS = 1_000_000_000
PERIOD_NS = int(round(1e9 / CONTROL_HZ))


def depth_to_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """Metres → 16UC1 millimetres, 0 where invalid or beyond 65.535 m."""
    mm = np.round(np.nan_to_num(depth_m, nan=0.0, posinf=0.0, neginf=0.0) * 1000.0)
    mm[(mm < 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


class SimBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_bridge")
        p = self.declare_parameter
        self.task_name = p("task", "stack", describe(f"task: one of {', '.join(TASKS)}", read_only=True)).value
        if self.task_name in TASKS and TASKS[self.task_name].backend == "libero" and not libero_installed():
            raise RunInInterpreter(libero_python(), "groot_bridge.nodes.sim_bridge_node",
                                   f"task {self.task_name} runs in LIBERO's simulator")
        self.seed = p("seed", 0, describe("seed of the first episode; each reset uses the next",
                                          min=0, max=2**31 - 1, integer=True)).value
        camera = p("camera", "agentview", describe("robosuite camera name", read_only=True)).value
        width = p("width", 224, describe("image width", min=16, max=1280, integer=True, read_only=True)).value
        height = p("height", 224, describe("image height", min=16, max=1280, integer=True, read_only=True)).value
        self.clock_mode = p("clock_mode", "lockstep", describe("lockstep | realtime", read_only=True)).value
        self.camera_trigger = p("camera_trigger", "free", describe(
            "realtime: free exposes the newest physics state at camera_rate on the camera's own clock (stamped "
            "with the exposure); step exposes each physics state as it is reached (stamped with it: a camera "
            "triggered by the controller); lockstep renders every step",
            read_only=True)).value
        self.camera_rate = p("camera_rate", 20.0, describe(
            "realtime, camera_trigger free: frames per second", min=1.0, max=60.0, read_only=True)).value
        self.realtime_priority = p("realtime_priority", 60, describe(
            "realtime: SCHED_FIFO priority (1-99) of the physics thread, as a robot's controller runs above the "
            "policy host's work (needs CAP_SYS_NICE, else a warning and the default scheduler); 0 = the default "
            "scheduler", min=0, max=99, integer=True, read_only=True)).value
        self.camera_priority = p("camera_priority", 30, describe(
            "realtime: SCHED_FIFO priority (1-99) of the camera thread (a camera exposes on its own clock whatever "
            "the host runs), below the physics and policy_node's threads; 0 = the default scheduler",
            min=0, max=99, integer=True, read_only=True)).value
        self.watchdog_timeout = p("watchdog_timeout", 0.1, describe(
            "realtime: hold still when the newest command is older than this (s)", min=0.01, max=5.0)).value
        self.episodes = p("episodes", 0, describe(
            "episodes to run before exiting; 0 = run until stopped (reset with ~/reset)",
            min=0, max=100_000, integer=True)).value
        self.auto_reset = p("auto_reset", False, describe(
            "start the next episode when one ends (success or horizon)")).value
        self.horizon = p("horizon", 0, describe("steps before an episode times out; 0 = the task's default",
                                                min=0, max=100_000, integer=True)).value
        self.success_hold = p("success_hold_steps", 10, describe(
            "success must hold this many consecutive steps", min=1, max=100, integer=True)).value
        self.wait_for_topics = list(p("wait_for_topics", [""], describe(
            "published topics that must each have a subscriber before the first episode starts "
            "(e.g. the recorder's and the teleop's inputs)")).value)
        self.wait_for_topics = [t for t in self.wait_for_topics if t]
        self.resend_period = p("resend_period", 0.5, describe(
            "lockstep: republish the current observation (same stamp) when no command came for this long (s)",
            min=0.05, max=10.0)).value
        self.action_noise = p("action_noise", 0.0, describe(
            "std of Gaussian noise added to the executed translation (normalized OSC units, 1 = 5 cm per step); "
            "the commanded and recorded action is unchanged, so demonstrations collected with it show the expert "
            "correcting perturbed states (DART, Laskey et al. 2017)", min=0.0, max=1.0, read_only=True)).value
        self.lockstep_giveup = p("lockstep_giveup", 30.0, describe(
            "lockstep: end the episode as a failure when its current observation has had no command for this long "
            "(s), so a perception or policy failure cannot stall an evaluation; 0 = wait forever", min=0.0,
            max=3600.0)).value
        self.publish_truth = p("publish_sim_truth", True, describe(
            "publish /sim/masks and /sim/object_poses (perception measurement, the oracle VOS, the scripted expert); "
            "false also skips rendering the masks (a second render pass)")).value
        setting = p("setting", "canonical", describe(f"generalization setting: {', '.join(SETTINGS)}")).value
        self.perturbation = self._declare_perturbation(setting)
        if self.clock_mode not in ("lockstep", "realtime"):
            raise ValueError(f"clock_mode {self.clock_mode!r}: expected lockstep or realtime")
        self.faults = self._declare_faults()
        if self.faults.changes_delivery and self.clock_mode != "realtime":
            raise ValueError(f"camera faults {self.faults.active()}: dropped, late and delayed frames are realtime "
                             "faults (a lockstep stand-in waits for every frame); expected clock_mode realtime")

        self.get_logger().info(f"building {self.task_name} ({camera} {width}x{height}, {self.clock_mode}, "
                               f"setting {setting})")
        self.sim = make_sim_task(self.task_name, camera=camera, width=width, height=height, seed=self.seed,
                                 perturbation=self.perturbation, success_hold_steps=self.success_hold,
                                 action_noise=self.action_noise, render_masks=self.publish_truth)
        if self.horizon == 0:
            self.horizon = self.sim.spec.horizon
        self.setting = setting

        pub = self.create_publisher
        self.color_pub = pub(Image, topics.CAMERA_COLOR.name, SENSOR_DATA)
        self.depth_pub = pub(Image, topics.CAMERA_DEPTH.name, SENSOR_DATA)
        self.info_pub = pub(CameraInfo, topics.CAMERA_INFO.name, SENSOR_DATA)
        self.extrinsics_pub = pub(topics.SOURCE_EXTRINSICS.msg_type, topics.SOURCE_EXTRINSICS.name, LATCHED)
        self.joints_pub = pub(JointState, topics.JOINT_STATES_TOPIC.name, topics.JOINT_STATES_TOPIC.qos)
        self.ee_pub = pub(PoseStamped, topics.EE_POSE.name, topics.EE_POSE.qos)
        self.episode_pub = pub(String, topics.EPISODE.name, topics.EPISODE.qos)
        self.masks_pub = pub(Image, SIM_MASKS.name, SIM_MASKS.qos) if self.publish_truth else None
        self.poses_pub = pub(PoseArray, SIM_OBJECT_POSES.name, SIM_OBJECT_POSES.qos) if self.publish_truth else None
        self.clock_pub = pub(Clock, CLOCK.name, CLOCK.qos) if self.clock_mode == "lockstep" else None
        self.create_subscription(Float32, topics.CMD_GRIPPER.name, self.on_gripper, topics.CMD_GRIPPER.qos)
        self.create_subscription(TwistStamped, topics.CMD_TWIST.name, self.on_twist, topics.CMD_TWIST.qos)
        self.create_service(Trigger, "~/reset", self.on_reset)

        self.gripper = -1.0
        self.pending: Optional[np.ndarray] = None       # lockstep: action for the current observation
        self.latest: Optional[np.ndarray] = None        # realtime: newest accepted action
        # realtime: the project's safety rule over the command stream (docs/safety.md): by receive time, and a
        # refused command holds the arm at once
        self.commands = StreamGuard(("command",), self.watchdog_timeout)
        self.stalled = False
        self.commands_since_step = 0   # realtime: accepted commands since the last step (diagnostics)
        self.latest_stamp_ns = 0       # realtime: the stamp of the newest command (its observation's)
        self.rejected = 0
        self.episode_index = 0
        self.episode_active = False
        self.sim_time_ns = SIM_EPOCH_NS
        self.observation_stamp_ns = 0
        self.finished = Future() if self.episodes > 0 else None
        self.last_publish_time = 0.0
        self.observation_time = 0.0
        self.startup_timer = self.create_timer(0.05, self.startup_tick)
        self.model_lock = threading.Lock()     # a reset edits the model the camera thread renders
        self.schedule = None                   # late/dropped frames: realtime only
        if self.clock_mode == "lockstep":
            # Steps run in a timer, not in the twist callback, so that a gripper value published just before the
            # twist is taken in the same step whichever message the executor delivers first.
            self.timer = self.create_timer(0.002, self.lockstep_tick)
            self.camera = None
        else:
            self.sim.set_camera_rendering(False)   # physics steps alone; the camera thread renders
            # The first physics step and the first render cost 60-140 ms more than the others (set-up done on first
            # use): taken now, in an episode they would make a step late. The episode's own reset undoes the step.
            self.sim.reset(seed=self.seed)
            self.sim.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
            setup = ((lambda: raise_thread_priority(self.get_logger(), self.camera_priority, "camera"))
                     if self.camera_priority else None)
            rate = self.camera_rate if self.camera_trigger == "free" else CONTROL_HZ
            self.schedule = FrameSchedule(self.faults) if self.faults.changes_delivery else None
            self.camera = CameraThread(self.sim.make_camera, rate, self.publish_frame, self.now_ns,
                                       self.model_lock, thread_setup=setup, trigger=self.camera_trigger,
                                       schedule=self.schedule)
            self.camera.start(warm_up=self.sim.scene_state())
            sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)   # the camera thread's Python work holds the GIL
            if self.realtime_priority:
                raise_thread_priority(self.get_logger(), self.realtime_priority, "physics")
            self.timer = self.create_timer(1.0 / CONTROL_HZ, self.realtime_tick)
            self.timing = StepTiming(1.0 / CONTROL_HZ, late_after_s=2.0 / CONTROL_HZ)
            self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QoSProfile(depth=10))
            self.create_timer(1.0, self.publish_diagnostics)

    def _declare_perturbation(self, setting: str) -> Perturbation:
        """One parameter per Perturbation field; a value given overrides the named setting's magnitude."""
        overrides = {}
        for f in fields(Perturbation):
            kind = PERTURBATION_PARAMETERS[f.name]
            descriptor = describe(f"perturbation {f.name} ({kind}); unset = the setting's value")
            self.declare_parameter(f.name, PARAMETER_TYPES[kind], descriptor)
            try:
                value = self.get_parameter(f.name).value
            except ParameterUninitializedException:
                continue
            if kind == "float":
                overrides[f.name] = float(value)
            elif kind == "int":
                overrides[f.name] = int(value)
            elif kind in ("texture", "name"):
                overrides[f.name] = value or None
            else:
                values = [float(v) for v in value]
                size = {"xyz": 3, "rgba": 4, "rgba list": 4}[kind]
                if not values or len(values) % size or (kind != "rgba list" and len(values) != size):
                    raise ValueError(f"parameter {f.name}: expected {size} values"
                                     f"{' per colour' if kind == 'rgba list' else ''}, got {values}")
                chunks = tuple(tuple(values[i:i + size]) for i in range(0, len(values), size))
                overrides[f.name] = chunks if kind == "rgba list" else chunks[0]
        return perturbation_for_task(self.task_name, setting, **overrides)

    def _declare_faults(self) -> CameraFaults:
        """One parameter per CameraFaults field (docs/simulation.md); all zero = a perfect camera."""
        values = {}
        for f in fields(CameraFaults):
            values[f.name] = float(self.declare_parameter(f.name, float(f.default), describe(
                f"camera fault {f.name} (groot_bridge.camera_faults)", min=0.0, max=10.0, read_only=True)).value)
        try:
            return CameraFaults(**values)
        except ValueError as error:
            raise ValueError(f"parameter {error}") from None

    def startup_tick(self) -> None:
        """Start the first episode once every ``wait_for_topics`` entry has a subscriber (and, realtime, the camera
        is open: opening it holds the GIL for a few hundred ms, which no running episode may pay)."""
        if self.camera is not None and not self.camera.ready.is_set():
            return
        if self.camera is not None and self.camera.fault is not None:
            raise RuntimeError(f"the camera could not be opened: {self.camera.fault}")
        publishers = {p.topic_name: p for p in self.publishers}
        waiting = [t for t in self.wait_for_topics if t not in publishers or publishers[t].get_subscription_count() == 0]
        if waiting:
            self.get_logger().info(f"waiting for subscribers on {waiting}", throttle_duration_sec=5.0)
            return
        self.startup_timer.cancel()
        self.start_episode()

    # --- episodes ------------------------------------------------------------------------------------------
    def start_episode(self) -> None:
        seed = self.seed + self.episode_index
        with self.model_lock:
            observation = self.sim.reset(seed=seed)
        self.gripper, self.pending, self.latest = -1.0, None, None
        self.commands.forget("command")   # a command from the previous episode must not move this one
        self.episode_active = True
        self.episode_id = f"{self.task_name}-{self.setting}-seed{seed}"
        self.depth_rng = np.random.default_rng([seed, 13])   # the depth faults, reproducible per episode
        if self.schedule is not None:
            self.schedule.start_episode(seed, self.now_ns())
        self.publish_episode("start", seed=seed)
        # what calibration said: a camera_bump moves the camera, not these
        self.extrinsics_pub.publish(matrix_to_transform(self.sim.calibrated_camera_pose_base(), BASE_FRAME, CAMERA_FRAME,
                                                        stamp_ns=self.now_ns()))
        self.get_logger().info(f"episode {self.episode_index} started: {self.episode_id}")
        self.publish_observation(observation)

    def end_episode(self, success: bool) -> None:
        self.episode_active = False
        if self.camera is not None:
            self.camera.pause()
        # stamp_ns of the end event = the final observation's stamp: the recorder's episode window closes there.
        latency, timing = {}, ""
        if self.camera is not None:   # realtime: how old the frames were that the applied commands answered
            ages, counts = np.asarray(self.timing.command_age_ms), np.asarray(self.timing.commands)
            if ages.size and counts.size:
                latency = {"command_age_ms_median": round(float(np.median(ages)), 1),
                           "command_age_ms_p99": round(float(np.percentile(ages, 99)), 1),
                           "steps_one_command": round(float(np.mean(counts == 1)), 3)}
                timing = (f"; the applied commands answered frames {latency['command_age_ms_median']:.0f} ms old at "
                          f"the median, {latency['command_age_ms_p99']:.0f} ms at p99; one new command in "
                          f"{100 * latency['steps_one_command']:.0f} % of steps")
        self.publish_episode("end", seed=self.seed + self.episode_index, success=bool(success),
                             steps=int(self.sim.last.step), **latency)
        self.get_logger().info(f"episode {self.episode_index} ended: success={success} after "
                               f"{self.sim.last.step} steps{timing}")
        self.episode_index += 1
        if self.finished is not None and self.episode_index >= self.episodes:
            self.finished.set_result(0)
        elif self.auto_reset:
            self.start_episode()

    def publish_episode(self, event: str, **extra) -> None:
        info = {"episode_id": self.episode_id, "event": event, "task": self.task_name, "setting": self.setting,
                "perturbation": asdict(self.perturbation), "index": self.episode_index,
                "clock_mode": self.clock_mode, "camera_faults": self.faults.active(), "stamp_ns": self.now_ns(),
                **extra}
        self.episode_pub.publish(String(data=json.dumps(info)))

    def on_reset(self, request, response):
        if self.episode_active:
            self.end_episode(bool(self.sim.last.success))
        if not self.episode_active:
            self.start_episode()
        response.success, response.message = True, f"started {self.episode_id}"
        return response

    # --- time and observations --------------------------------------------------------------------------
    def now_ns(self) -> int:
        return self.sim_time_ns if self.clock_mode == "lockstep" else self.get_clock().now().nanoseconds

    def publish_observation(self, obs: Observation, advance_clock: bool = True) -> None:
        self.last_publish_time = time.monotonic()
        if advance_clock:   # a new observation (not a re-send): the lockstep give-up timer starts
            self.observation_time = self.last_publish_time
        if self.clock_mode == "lockstep" and advance_clock:
            self.sim_time_ns += PERIOD_NS
            self.clock_pub.publish(Clock(clock=ns_to_stamp(self.sim_time_ns)))
        stamp = self.now_ns()
        self.observation_stamp_ns = stamp
        if self.camera is None:
            self.publish_camera(obs.rgb, obs.depth_m, obs.masks, stamp)
        else:
            self.camera.post(self.sim.scene_state(stamp))
        self.joints_pub.publish(make_joint_state(ARM_JOINTS + FINGER_JOINTS,
                                                 np.concatenate([obs.joint_positions, obs.finger_positions]),
                                                 stamp_ns=stamp))
        ee = PoseStamped(header=make_header(stamp, BASE_FRAME), pose=matrix_to_pose(obs.ee_pose))
        self.ee_pub.publish(ee)
        if self.publish_truth:
            poses = PoseArray(header=make_header(stamp, BASE_FRAME))
            poses.poses = [matrix_to_pose(p) for p in obs.object_poses]
            if obs.target_pose is not None:
                poses.poses.append(matrix_to_pose(obs.target_pose))
            self.poses_pub.publish(poses)

    def publish_frame(self, frame: CameraFrame) -> None:
        """The camera thread's frame (realtime), in that thread: rclpy publishers may be used from any thread."""
        self.publish_camera(frame.rgb, frame.depth_m, frame.masks, frame.stamp_ns)

    def publish_camera(self, rgb: np.ndarray, depth_m: np.ndarray, masks: Optional[np.ndarray], stamp: int) -> None:
        header = make_header(stamp, CAMERA_FRAME)
        if self.faults.corrupts_depth:
            depth_m = corrupt_depth(depth_m, rgb, self.faults, self.depth_rng)
        intrinsics = CameraIntrinsics(self.sim.width, self.sim.height, self.sim.intrinsics_matrix())
        self.color_pub.publish(array_to_image(rgb, "rgb8", header=header))
        self.depth_pub.publish(array_to_image(depth_to_millimetres(depth_m), "16UC1", header=header))
        self.info_pub.publish(intrinsics_to_camera_info(intrinsics, header=header))
        if self.publish_truth and masks is not None:
            self.masks_pub.publish(array_to_image(masks, "mono8", header=header))

    # --- commands ---------------------------------------------------------------------------------------
    def on_gripper(self, msg: Float32) -> None:
        value = float(msg.data)
        if not np.isfinite(value) or abs(value) > 3.0:
            self.rejected += 1
            self.get_logger().warning(f"gripper command {value}: expected -1 (open) .. +1 (close); ignored",
                                      throttle_duration_sec=1.0)
            return
        self.gripper = float(np.clip(value, -1.0, 1.0))

    def on_twist(self, msg: TwistStamped) -> None:
        lin, ang = msg.twist.linear, msg.twist.angular
        check = check_twist_command([lin.x, lin.y, lin.z], [ang.x, ang.y, ang.z], self.gripper,
                                    msg.header.frame_id, base_frame=BASE_FRAME)
        if check.action is None:
            self.rejected += 1
            self.get_logger().warning(f"{topics.CMD_TWIST.name} rejected: {check.reason}; holding still",
                                      throttle_duration_sec=1.0)
            action = None
        else:
            if check.reason:
                self.get_logger().warning(f"{topics.CMD_TWIST.name}: {check.reason}", throttle_duration_sec=1.0)
            action = check.action
        if self.clock_mode == "lockstep":
            if stamp_to_ns(msg.header.stamp) != self.observation_stamp_ns:
                return  # a command for an older observation: the step it was meant for has passed
            self.pending = action if action is not None else self.hold_action()
        elif action is not None:
            self.latest, self.latest_stamp_ns = action, stamp_to_ns(msg.header.stamp)
            self.commands.accept("command", time.monotonic())
            self.commands_since_step += 1
        else:
            self.latest = None
            self.commands.reject("command", f"{topics.CMD_TWIST.name} rejected: {check.reason}")

    def hold_action(self) -> np.ndarray:
        return np.array([0, 0, 0, 0, 0, 0, self.gripper], dtype=np.float64)

    def lockstep_tick(self) -> None:
        if not self.episode_active:
            return
        if self.pending is None:
            waited = time.monotonic() - self.observation_time
            if self.lockstep_giveup and waited > self.lockstep_giveup:
                self.get_logger().error(
                    f"no command for the observation of step {self.sim.last.step} within {self.lockstep_giveup:.0f} s "
                    f"(re-sent every {self.resend_period} s): episode {self.episode_index} ends as a failure")
                self.end_episode(False)
            elif time.monotonic() - self.last_publish_time > self.resend_period:
                self.publish_observation(self.sim.last, advance_clock=False)  # lost, or nobody listened yet
            return
        action, self.pending = self.pending, None
        action[6] = self.gripper  # the newest gripper value, which may have arrived after the twist
        self.advance(action)

    def realtime_tick(self) -> None:
        if self.camera.fault is not None:
            raise RuntimeError(f"the camera thread failed ({self.camera.fault}): no more frames")
        if not self.episode_active:
            return
        violation = self.commands.violation(time.monotonic())
        if violation is None:
            if self.stalled:
                self.get_logger().info("commands resumed")
            self.stalled = False
            action = self.latest.copy()
            action[6] = self.gripper
        else:
            if not self.stalled:
                what = (f"no command within {self.watchdog_timeout * 1000:.0f} ms" if violation.kind != INVALID
                        else str(violation))
                self.get_logger().warning(f"{what}: holding still")
            self.stalled = True
            action = self.hold_action()
        start, episode = time.monotonic(), self.episode_index
        commands, self.commands_since_step = self.commands_since_step, 0
        age = (self.now_ns() - self.latest_stamp_ns) * 1e-9 if violation is None and self.latest_stamp_ns else None
        step_in_episode = self.sim.last.step if self.sim.last is not None else -1
        self.advance(action)
        late = self.timing.record(start, time.monotonic() - start, commands, age)
        if late is not None:   # a robot's controller logs an overrun: the command was held that much longer
            self.get_logger().warning(f"physics step {step_in_episode} of episode {episode} started "
                                      f"{late * 1e3:.0f} ms after the one before (late: > "
                                      f"{self.timing.late_after_s * 1e3:.0f} ms)", throttle_duration_sec=1.0)
        if self.episode_index != episode:   # the episode ended (and the next may have been reset) in this tick:
            self.timing.reset_gap()         # the pause before the next step is not a late step

    def publish_diagnostics(self) -> None:
        """The realtime clock as the robot would see it (achieved rate, step periods, late steps, work per step),
        for physics and for the camera."""
        statuses = [self.timing_status("realtime clock", self.timing, "steps"),
                    self.timing_status("camera", self.camera.timing, "frames")]
        statuses[1].values.append(KeyValue(key="frames_dropped_by_faults", value=str(self.camera.dropped)))
        self.diagnostics_pub.publish(diagnostic_array(statuses, self.get_clock().now().to_msg()))

    def timing_status(self, what: str, timing: StepTiming, unit: str) -> DiagnosticStatus:
        stats = timing.statistics()
        status = DiagnosticStatus(name=f"{self.get_name()}: {what}")
        late = stats["period_ms_max"] > 1e3 * timing.late_after_s
        status.level = DiagnosticStatus.WARN if late else DiagnosticStatus.OK
        status.message = (f"{stats['rate_hz']:.1f} Hz, {int(stats['late_steps'])} late {unit}"
                          if stats["rate_hz"] == stats["rate_hz"] else f"no {unit} yet")
        status.values = [KeyValue(key=k, value=f"{v:.3f}") for k, v in stats.items()]
        return status

    def advance(self, action: np.ndarray) -> None:
        observation = self.sim.step(action)
        if observation.success or observation.step >= self.horizon:
            self.publish_observation(observation)
            self.end_episode(observation.success)
            return
        self.publish_observation(observation)

    def close(self) -> None:
        if self.episode_active and self.context.ok():   # after SIGINT the context may already be shut down
            self.publish_episode("end", seed=self.seed + self.episode_index, success=bool(self.sim.last.success),
                                 steps=int(self.sim.last.step), interrupted=True)
        if self.camera is not None:
            self.camera.stop()
        self.sim.close()


main = node_main(SimBridgeNode)

if __name__ == "__main__":
    main()
