"""``vos_node``: streams ``/groot/masks`` (mono8 ids, the color stamp) from ``/groot/rgbd/*`` (docs/architecture.md).

Primed, as the authors do, with the annotation folder's frame, depth and mask at start, on ``~/reset`` and on every
``/groot/episode`` start (carried into the live camera pose from ``/groot/camera_extrinsics``); then
each synchronized color + depth frame is segmented by the configured backend: ``tabletop`` (weight-free
default), ``cutie`` (learned, from ``cutie_checkpoint``; :mod:`groot_perception.vos.cutie`) or ``oracle`` (the
simulator's ``/sim/masks``, for ablations and measurement only). The backend in use and the per-frame time are
logged.

``robot_model: panda`` tells the tracker which pixels the arm covers, placed by its newest ``/joint_states`` and the
camera extrinsics (:mod:`groot_perception.robot_model`): never an object's, so a silver arm is not taken for a silver
moka pot, and where the hand grips, so an object it carries is followed with it (tabletop backend; ``none`` leaves
the arm to the tracker's colour class).

New object instances (:mod:`groot_perception.correspondence`): ``~/correspond`` (``std_srvs/Trigger``) finds the
annotation's objects in the latest frame, re-primes the tracker on that frame and saves the result as an annotation
folder beside the original (``<annotation>_correspond_<stamp>``, with ``correspondence.png``); an ambiguous
result is refused with both candidates named and nothing changes. With ``correspond_on_episode`` every episode
is primed that way on its first frame (an ambiguous object is then logged as a warning and the best guess used).
Primed on the annotation, the tabletop tracker searches each episode's first frame for every object on colour
distribution, height over the table and position, and an object a look-alike nearly matches is logged as a warning;
where an object's colours are nowhere on the table (another instance of it), ``correspond_new_instances`` (default)
primes that episode through the correspondence model instead (:mod:`groot_perception.vos.priming`).
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from groot_common import topics
from groot_perception.annotation import load_annotation
from groot_common.camera import CameraIntrinsics
from groot_perception.correspondence import Correspondence, correspondence_folder, write_correspondence
from groot_perception.matchers import MATCHERS, make_matcher
from groot_common.messages import (array_to_image, camera_info_to_intrinsics, depth_to_metres, image_to_array,
                                       joint_positions, new_episode_id, stamp_to_ns, transform_to_matrix)
from groot_common.osc import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from groot_perception.rgbd import crop_resize
from groot_perception.robot_model import gripper_in_camera, robot_mask
from groot_common.runtime import describe, node_main
from groot_common.diagnostics import SyncMonitor
from groot_perception.vos.oracle import OracleVos
from groot_perception.vos.cutie import MODELS as CUTIE_MODELS
from groot_perception.vos.priming import first_frame
from groot_perception.vos.tabletop import TabletopVos, tabletop_from_annotation
from groot_perception.vos.cutie import CutieVos

SIM_MASKS = topics.SIM_MASKS
BACKENDS = ("tabletop", "oracle", "cutie")
ROBOT_MODELS = ("none", "panda")
THROTTLE_S = 2.0


class VosNode(Node):
    def __init__(self) -> None:
        super().__init__("vos_node")
        p = self.declare_parameter
        self.backend_name = p("backend", "tabletop", describe(f"VOS backend: {' | '.join(BACKENDS)}",
                                                              read_only=True)).value
        folder = p("annotation", "", describe("annotation folder (groot_annotate)", read_only=True)).value
        if self.backend_name not in BACKENDS:
            raise ValueError(f"vos_node backend {self.backend_name!r}: expected one of {', '.join(BACKENDS)}")
        if not folder:
            raise ValueError("vos_node: parameter 'annotation' is required (a folder written by groot_annotate)")
        self.annotation = load_annotation(folder)
        if self.annotation.depth_mm is None or self.annotation.camera_k is None:
            raise ValueError(f"annotation {folder}: no depth.png / camera_k; re-run groot_annotate on the bag")
        self.correspond_on_episode = p("correspond_on_episode", False, describe(
            "prime each episode on its first frame through the correspondence model (new object instances) "
            "instead of on the annotation frame", read_only=True)).value
        if self.correspond_on_episode and self.backend_name == "oracle":
            raise ValueError("vos_node: correspond_on_episode needs a tracking backend (tabletop or cutie), not oracle")
        self.correspond_new_instances = p("correspond_new_instances", True, describe(
            "backend tabletop: where an object's colours are nowhere on an episode's first frame (another instance "
            "of it), prime that episode through the correspondence model instead of on the annotation's colours",
            read_only=True)).value
        self.matcher_name = p("correspondence_matcher", "geometry", describe(
            f"correspondence matching: {' | '.join(MATCHERS)} (dinov2 needs dinov2_checkpoint)", read_only=True)).value
        self.dinov2_checkpoint = p("dinov2_checkpoint", "", describe(
            "local DINOv2 checkpoint (facebookresearch/dinov2 state dict) for correspondence_matcher dinov2",
            read_only=True)).value
        if self.matcher_name not in MATCHERS:
            raise ValueError(f"vos_node correspondence_matcher {self.matcher_name!r}: expected one of "
                             f"{', '.join(MATCHERS)}")
        self.folder = folder
        # Built when first needed (an annotation it cannot measure must not stop plain tracking), at start when
        # every episode needs it.
        self._correspondence = self.correspondence_model() if self.correspond_on_episode else None
        self.latest = None   # (color, depth m, intrinsics, stamp ns) of the last segmented frame, for ~/correspond
        cutie_checkpoint = p("cutie_checkpoint", "", describe(
            "backend cutie: local Cutie checkpoint (cutie-base-mega.pth / cutie-small-mega.pth)", read_only=True)).value
        cutie_model = p("cutie_model", "base", describe(f"backend cutie: {' | '.join(CUTIE_MODELS)}",
                                                        read_only=True)).value
        if self.backend_name == "cutie":
            if not cutie_checkpoint:
                raise ValueError("vos_node backend cutie: parameter 'cutie_checkpoint' is required (a local file)")
            self.backend = CutieVos(cutie_checkpoint, model=cutie_model)
        else:
            self.backend = TabletopVos() if self.backend_name == "tabletop" else OracleVos()
        self.gripper = None   # robot_model: the grip site of the joint state the frame is tracked with
        self.robot_model = p("robot_model", "none", describe(
            f"the arm's pixels and grip site from its joint states and the extrinsics (its pixels never an object's, "
            f"what it carries followed with it): {' | '.join(ROBOT_MODELS)} "
            "(tabletop backend)", read_only=True)).value
        if self.robot_model not in ROBOT_MODELS:
            raise ValueError(f"vos_node robot_model {self.robot_model!r}: expected one of {', '.join(ROBOT_MODELS)}")
        if self.robot_model != "none" and self.backend_name != "tabletop":
            raise ValueError(f"vos_node robot_model {self.robot_model}: the tabletop backend's (backend is "
                             f"{self.backend_name!r}); expected robot_model none")
        self.joint_states = deque(maxlen=64)   # (stamp ns, arm, fingers), newest last
        if self.robot_model != "none":
            self.create_subscription(JointState, topics.JOINT_STATES_TOPIC.name, self.on_joint_states,
                                     topics.JOINT_STATES_TOPIC.qos)
        self.primed = False
        self.frame_ms = deque(maxlen=1000)
        self.publisher = self.create_publisher(Image, topics.MASKS.name, topics.MASKS.qos)
        self.sync = SyncMonitor(self, ["color", "depth", "info"], 0.0, self.on_frame, topics={
            "color": topics.RGBD_COLOR.name, "depth": topics.RGBD_DEPTH.name, "info": topics.RGBD_CAMERA_INFO.name}).sync
        for stream, spec in (("color", topics.RGBD_COLOR), ("depth", topics.RGBD_DEPTH),
                             ("info", topics.RGBD_CAMERA_INFO)):
            self.create_subscription(spec.msg_type, spec.name, self.sync.header_callback(stream), spec.qos)
        self.waiting_frame = None   # oracle: a frame whose /sim/masks mask has not arrived yet
        if self.backend_name == "oracle":
            self.create_subscription(Image, SIM_MASKS.name, self.on_sim_mask, SIM_MASKS.qos)
        self.T_base_camera = None
        self.episode_id = None
        self.create_subscription(TransformStamped, topics.CAMERA_EXTRINSICS.name, self.on_extrinsics,
                                 topics.CAMERA_EXTRINSICS.qos)
        self.create_subscription(String, topics.EPISODE.name, self.on_episode, topics.EPISODE.qos)
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.create_service(Trigger, "~/correspond", self.on_correspond)
        self.get_logger().info(f"VOS backend '{self.backend_name}', annotation {folder} "
                               f"({', '.join(self.annotation.names)})"
                               + (f", robot model {self.robot_model}" if self.robot_model != "none" else ""))

    def prime(self) -> None:
        """Prime on the annotation; the tabletop tracker is carried into the live camera's view (from the latched
        extrinsics) and searches for the objects by appearance, since they stand elsewhere in a new episode."""
        a = self.annotation
        if self.backend_name == "tabletop":
            self.backend = tabletop_from_annotation(a, self.T_base_camera)
        else:
            intrinsics = CameraIntrinsics(a.frame.shape[1], a.frame.shape[0], a.camera_k)
            self.backend.reset(a.frame, depth_to_metres(a.depth_mm, "16UC1"), a.labels, intrinsics=intrinsics)
        self.primed = True

    def prime_on(self, color: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics, labels: np.ndarray) -> None:
        """Prime the tracker on a live frame and its correspondence mask (objects where they stand)."""
        if self.backend_name == "tabletop":
            self.backend = TabletopVos(robot_id=self.annotation.robot_id)
        self.backend.reset(color, depth, labels, intrinsics=intrinsics)
        self.primed = True

    def segment_first_frame(self, color: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics, robot) -> np.ndarray:
        """An episode's first frame, the tracker primed on the annotation: searched by colour, primed through the
        correspondence model where an object's colours are not on the table (:mod:`groot_perception.vos.priming`);
        a look-alike that nearly matches an object, and which way the episode was primed, are logged."""
        log = self.get_logger()
        result = first_frame(self.backend, self.cached_correspondence if self.correspond_new_instances else None,
                             color, depth, intrinsics, T_base_camera=self.T_base_camera, robot_pixels=robot)
        self.backend = result.vos
        names = ", ".join(repr(self.annotation.names[i - 1]) for i in result.new_instances)
        if result.correspondence is not None:
            log.info(f"{names}: none of their colours on the table (another instance?): primed through the "
                     f"correspondence model ({result.correspondence.timings_ms['total']:.0f} ms): "
                     f"{result.correspondence.describe()}")
            if result.correspondence.ambiguous:
                log.warning(f"correspondence ambiguous for {', '.join(result.correspondence.ambiguous)}; using the "
                            f"best guess")
        elif result.new_instances:
            log.warning(f"{names}: none of their colours on the table; tracking the colour search's best guess"
                        + (f" (correspondence failed: {result.error})" if result.error else ""))
        for obj in self.backend.unsure():
            log.warning(f"{self.annotation.names[obj.object_id - 1]!r} (id {obj.object_id}): a look-alike "
                        f"scores within {100 * (1 - obj.search_margin):.0f} % of it on colour, height and "
                        f"position; tracking the best guess (check the overlay, or move the look-alike)")
        return result.mask

    def correspondence_model(self) -> Correspondence:
        return Correspondence.from_annotation(self.annotation,
                                              matcher=make_matcher(self.matcher_name, self.dinov2_checkpoint))

    def cached_correspondence(self) -> Correspondence:
        if self._correspondence is None:
            self._correspondence = self.correspondence_model()
        return self._correspondence

    def correspond(self, color: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics):
        result = self.cached_correspondence().find(color, depth, intrinsics, T_base_camera=self.T_base_camera)
        self.get_logger().info(f"correspondence ({result.timings_ms['total']:.0f} ms): {result.describe()}")
        return result

    def on_correspond(self, request, response):
        if self.backend_name == "oracle":
            response.success, response.message = False, "correspondence needs a tracking backend (tabletop or " \
                                                        "cutie), not oracle"
            return response
        if self.latest is None:
            response.success, response.message = False, "no frame segmented yet; call again once frames arrive"
            return response
        color, depth, intrinsics, stamp = self.latest
        try:
            result = self.correspond(color, depth, intrinsics)
            if result.ambiguous:
                response.success = False
                response.message = (f"ambiguous: {', '.join(result.ambiguous)} each have two equally good candidates "
                                    f"({result.describe()}); VOS not re-primed")
                return response
            base = folder = correspondence_folder(self.folder, stamp)
            for n in range(1, 1000):   # asked again on the same frame (a simulator restarts its clock): keep both
                if not folder.exists():
                    break
                folder = base.with_name(f"{base.name}_{n}")
            folder = write_correspondence(folder, self.folder,
                                          self.annotation, result, color, depth, intrinsics, stamp_ns=stamp,
                                          T_base_camera=self.T_base_camera)
        except (ValueError, FileExistsError) as error:
            response.success, response.message = False, f"correspondence failed: {error}; VOS not re-primed"
            return response
        self.prime_on(color, depth, intrinsics, result.labels)
        response.success, response.message = True, f"VOS re-primed on frame {stamp}; annotation saved to {folder}"
        return response

    def on_extrinsics(self, msg: TransformStamped) -> None:
        try:
            T, _, _ = transform_to_matrix(msg, source=topics.CAMERA_EXTRINSICS.name)
        except ValueError as error:
            self.get_logger().error(str(error), throttle_duration_sec=THROTTLE_S)
            return
        if self.T_base_camera is None or not np.allclose(T, self.T_base_camera):
            self.T_base_camera = T
            self.primed = False   # re-prime in the new view on the next frame

    def on_joint_states(self, msg: JointState) -> None:
        try:
            arm = joint_positions(msg, ARM_JOINT_NAMES, source=topics.JOINT_STATES_TOPIC.name)
            fingers = joint_positions(msg, FINGER_JOINT_NAMES, source=topics.JOINT_STATES_TOPIC.name)
        except ValueError as error:
            self.get_logger().error(f"{error}; not used", throttle_duration_sec=THROTTLE_S)
            return
        self.joint_states.append((stamp_to_ns(msg.header.stamp), arm, fingers))

    def robot_pixels(self, depth: np.ndarray, intrinsics: CameraIntrinsics, stamp_ns: int):
        """The arm's pixels for the frame stamped ``stamp_ns`` (its joint state, else the newest one before it);
        None without a robot model, or while no joint state or extrinsics arrived yet (the frame is tracked
        without: a frame must never go unanswered, a lockstep source waits for it)."""
        if self.robot_model == "none":
            return None
        if self.T_base_camera is None or not self.joint_states:
            self.get_logger().warning(f"robot_model {self.robot_model}: no {topics.JOINT_STATES_TOPIC.name} or "
                                      f"{topics.CAMERA_EXTRINSICS.name} yet; this frame is tracked without it",
                                      throttle_duration_sec=THROTTLE_S)
            return None
        earlier = [state for state in self.joint_states if state[0] <= stamp_ns]
        _, arm, fingers = earlier[-1] if earlier else self.joint_states[0]
        self.gripper = gripper_in_camera(self.T_base_camera, arm, fingers)   # the same state's grip site
        return robot_mask(depth, intrinsics, self.T_base_camera, arm, fingers)

    def on_episode(self, msg: String) -> None:
        episode_id = new_episode_id(msg.data, self.episode_id)
        if episode_id is not None:
            self.episode_id = episode_id
            # Not sync.reset(): the episode's first frame may already be half-matched, and dropping it would stall
            # a lockstep source (its re-sends carry a stamp rgbd_node has already passed on).
            self.primed = False

    def on_reset(self, request, response):
        self.primed = False
        self.sync.reset()
        response.success, response.message = True, f"VOS '{self.backend_name}' re-primed from the annotation"
        return response

    def on_sim_mask(self, msg: Image) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        self.backend.feed(stamp, image_to_array(msg, source=SIM_MASKS.name).copy())
        waiting, self.waiting_frame = self.waiting_frame, None
        if waiting is not None and stamp_to_ns(waiting[0].header.stamp) == stamp:
            self.on_frame(*waiting)

    def on_frame(self, color_msg, depth_msg, info_msg) -> None:
        log = self.get_logger()
        if self.backend_name == "oracle" and not self.backend.has_mask(stamp_to_ns(color_msg.header.stamp)):
            # /sim/masks and the rgbd topics come from different nodes: the frame may arrive first. It waits for
            # its mask (the newest frame only; a lockstep source sends nothing else until it is answered).
            if self.waiting_frame is not None:
                log.warning(f"oracle VOS: no {SIM_MASKS.name} mask arrived for the frame stamped "
                            f"{stamp_to_ns(self.waiting_frame[0].header.stamp)} ns; it is dropped",
                            throttle_duration_sec=THROTTLE_S)
            self.waiting_frame = (color_msg, depth_msg, info_msg)
            return
        try:
            color = image_to_array(color_msg, source=topics.RGBD_COLOR.name, expected_encodings=("rgb8",))
            depth = depth_to_metres(image_to_array(depth_msg, source=topics.RGBD_DEPTH.name,
                                                   expected_encodings=("16UC1", "32FC1")), depth_msg.encoding)
            intrinsics = camera_info_to_intrinsics(info_msg, source=topics.RGBD_CAMERA_INFO.name)
            if (intrinsics.width, intrinsics.height) != (self.annotation.frame.shape[1], self.annotation.frame.shape[0]):
                raise ValueError(f"frames are {intrinsics.width}x{intrinsics.height} but the annotation is "
                                 f"{self.annotation.frame.shape[1]}x{self.annotation.frame.shape[0]}: annotate "
                                 f"at the model resolution")
            if not self.primed and self.correspond_on_episode:
                try:
                    result = self.correspond(color, depth, intrinsics)
                    if result.ambiguous:
                        log.warning(f"correspondence ambiguous for {', '.join(result.ambiguous)}; using the best "
                                    f"guess")
                    self.prime_on(color, depth, intrinsics, result.labels)
                except ValueError as error:
                    log.error(f"correspondence failed ({error}); primed on the annotation instead")
            first_frame = not self.primed
            if first_frame:
                self.prime()
            start = time.perf_counter()
            stamp_ns = stamp_to_ns(color_msg.header.stamp)
            robot = self.robot_pixels(depth, intrinsics, stamp_ns)
            if first_frame and isinstance(self.backend, TabletopVos) and not self.correspond_on_episode:
                mask = self.segment_first_frame(color, depth, intrinsics, robot)
            else:
                mask = (self.backend.step(color, depth, stamp_ns=stamp_ns) if robot is None else
                        self.backend.step(color, depth, stamp_ns=stamp_ns, robot_pixels=robot, gripper=self.gripper))
            if mask.shape != color.shape[:2]:   # the simulator's masks are at the camera resolution
                mask = crop_resize(mask, color.shape[1], color.shape[0], nearest=True)
            self.frame_ms.append((time.perf_counter() - start) * 1e3)
            self.latest = (color, depth, intrinsics, stamp_to_ns(color_msg.header.stamp))
        except (ValueError, LookupError) as error:
            log.error(f"{error}; no mask for this frame", throttle_duration_sec=THROTTLE_S)
            return
        self.publisher.publish(array_to_image(np.ascontiguousarray(mask, np.uint8), "mono8", header=color_msg.header))
        if len(self.frame_ms) % 200 == 0:
            log.info(f"{self.backend_name}: median {np.median(self.frame_ms):.1f} ms per frame "
                     f"(p99 {np.percentile(self.frame_ms, 99):.1f} ms)")


main = node_main(VosNode)

if __name__ == "__main__":
    main()
