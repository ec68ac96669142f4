"""The robosuite stand-in for a Franka + RGB-D camera, with no ROS in it (docs/simulation.md).

:class:`SimTask` wraps one robosuite environment (Panda, OSC pose controller with delta input, 20 Hz) and
returns everything in the project's conventions: images top-down (OpenCV), depth in metres, intrinsics,
``T_base_camera`` (OpenCV optical axes), poses in the robot base frame, and instance masks in the
annotation convention (0 background, k = k-th task object, the robot last).

Perturbations (:class:`Perturbation`) are parameters with magnitudes, applied at every reset on top of the
canonical scene (``hard_reset=False`` keeps the compiled model, so edits persist and reset takes ~0.03 s).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Tuple

import numpy as np

from groot_bridge.scene_camera import SceneCamera, SceneState
from groot_common.osc import ARM_JOINT_NAMES as ARM_JOINTS, CONTROL_HZ, FINGER_JOINT_NAMES as FINGER_JOINTS
from groot_common.tasks import TASKS
from groot_common.transforms import invert_transform, matrix_to_quaternion, quaternion_to_matrix, rotation_about_axis

LOG = logging.getLogger("groot.sim")

BASE_FRAME = "panda_link0"
CAMERA_FRAME = "camera_color_optical_frame"
ROBOT_INSTANCES = ("Panda0", "PandaGripper0_right", "RethinkMount0")


#: Textures robosuite ships that background perturbations may use (models/assets/textures/*.png).
#: Background textures: MuJoCo cannot load a new texture into a compiled model, so a perturbation re-assigns
#: textures the scene already holds. Name → the scene texture it is (robosuite's arena names).
BACKGROUND_TEXTURES = {"wood-tiles": "texplane", "white-bricks": "tex-light-gray-plaster", "gray-felt": "tex-steel-brushed",
                       "steel": "tex-steel-brushed", "ceramic": "tex-ceramic", "plaster": "tex-light-gray-plaster",
                       "wood": "textable"}


@dataclass(frozen=True)
class Perturbation:
    """Every generalization shift of the paper (docs/simulation.md) as a parameter with a magnitude; all zero = canonical."""

    camera_yaw_deg: float = 0.0            # agentview rotated about the vertical axis through the workspace centre
    camera_pitch_deg: float = 0.0          # ... and about the horizontal axis (positive = looking more downward)
    camera_shift: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # metres, world frame
    table_rgba: Optional[Tuple[float, float, float, float]] = None
    floor_rgba: Optional[Tuple[float, float, float, float]] = None
    wall_rgba: Optional[Tuple[float, float, float, float]] = None
    table_texture: Optional[str] = None    # one of BACKGROUND_TEXTURES (replaces the ceramic table texture)
    floor_texture: Optional[str] = None
    wall_texture: Optional[str] = None
    light_scale: float = 1.0               # multiplies the scene light's diffuse colour
    distractors: int = 0                   # extra objects placed on the table away from the task objects
    light_direction: Optional[Tuple[float, float, float]] = None
    object_scale: float = 1.0              # task objects scaled (size)
    object_aspect: float = 1.0             # boxes stretched along x, squashed along y (shape within the category)
    object_rgba: Optional[Tuple[Tuple[float, float, float, float], ...]] = None  # colours, used in turn per object
    # The camera bumped after calibration: it moves, the extrinsics the stand-in publishes (what calibration said)
    # do not. Yaw about the vertical through the camera, pitch about its image x axis (positive = looking down).
    camera_bump_shift: Tuple[float, float, float] = (0.0, 0.0, 0.0)   # metres, world frame
    camera_bump_yaw_deg: float = 0.0
    camera_bump_pitch_deg: float = 0.0
    # LIBERO: the first task object built from another LIBERO object category (another object of its kind)
    object_category: Optional[str] = None
    # Look-alikes: boxes of a task object's material and shape (copy i of object i mod K), each of its colour
    # moved by lookalike_delta_e (CIELAB ΔE, in a hue direction drawn per episode) and its size times a factor
    # drawn in 1 ± lookalike_size_spread, standing lookalike_clearance_m .. + LOOKALIKE_RING_M from the object.
    lookalikes: int = 0
    lookalike_delta_e: float = 20.0
    lookalike_size_spread: float = 0.2
    lookalike_clearance_m: float = 0.07

    def is_canonical(self) -> bool:
        return self == Perturbation()


MAX_DISTRACTORS = 4
#: Distractors: small boxes unlike the task objects in colour; unused ones are parked out of view on the floor.
DISTRACTOR_SIZES = ((0.022, 0.022, 0.022), (0.03, 0.018, 0.02), (0.018, 0.018, 0.035), (0.025, 0.025, 0.015))
DISTRACTOR_RGBA = ((0.15, 0.35, 0.9, 1.0), (0.95, 0.85, 0.1, 1.0), (0.6, 0.2, 0.7, 1.0), (0.95, 0.95, 0.95, 1.0))
#: Distractor sets (chosen when a SimTask is built): ``boxes`` — the boxes above, the same category as the stack and
#: lift cubes; ``mixed`` — cylinders and balls of similar size and the same colours, other categories (what a
#: person would call a distractor next to a box). Each entry: (kind, robosuite size), kind box | cylinder | ball.
DISTRACTOR_SETS = {
    "boxes": tuple(("box", size) for size in DISTRACTOR_SIZES),
    "mixed": (("cylinder", (0.022, 0.022)), ("ball", (0.024,)), ("cylinder", (0.018, 0.035)), ("ball", (0.02,))),
}
#: Minimum centre distance (m) between a distractor and a task object or another distractor.
DISTRACTOR_CLEARANCE = 0.09
#: Look-alikes (Perturbation.lookalikes): at most this many, built into the scene only when the stand-in is made
#: with some (the scene of every other setting stays the same model); each stands within this ring beyond its
#: clearance from the object it copies.
MAX_LOOKALIKES = 6
LOOKALIKE_RING_M = 0.08


@dataclass(frozen=True)
class HandBoard:
    """A calibration plate fixed to the Panda hand (``robot0_right_hand``): a thin box whose +z face shows
    ``texture_png`` (e.g. a ChArUco board) over ``size_m`` (width, height), at ``pos`` / ``quat_wxyz`` in the
    hand's frame. It has no collisions and next to no mass."""

    texture_png: str
    size_m: Tuple[float, float]
    pos: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: Tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


HAND_BODY = "robot0_right_hand"


#: The robosuite tasks whose objects are boxes (look-alikes copy them).
BOX_TASKS = ("Lift", "Stack")


def colour_at_delta_e(rgb: Sequence[float], delta_e: float, rng: np.random.Generator, tries: int = 32) -> np.ndarray:
    """An sRGB colour (components 0..1) ``delta_e`` from ``rgb`` in CIELAB, moved in the a*b* plane in a direction
    drawn from ``rng``; of directions whose colour the sRGB gamut clips, the one that stays nearest ``delta_e``."""
    import cv2
    lab = cv2.cvtColor(np.asarray(rgb, np.float32).reshape(1, 1, 3), cv2.COLOR_RGB2LAB).reshape(3)
    best, best_error = np.asarray(rgb, np.float32), np.inf
    for angle in rng.uniform(0, 2 * np.pi, tries):
        moved = lab + delta_e * np.array([0.0, np.cos(angle), np.sin(angle)], np.float32)
        candidate = np.clip(cv2.cvtColor(moved.reshape(1, 1, 3), cv2.COLOR_LAB2RGB).reshape(3), 0.0, 1.0)
        achieved = np.linalg.norm(cv2.cvtColor(candidate.reshape(1, 1, 3), cv2.COLOR_RGB2LAB).reshape(3) - lab)
        if abs(achieved - delta_e) < best_error:
            best, best_error = candidate, abs(achieved - delta_e)
        if best_error < 0.1 * delta_e + 0.5:
            break
    return best


def distractor_half_height(kind: str, size: Sequence[float]) -> float:
    return float(size[0] if kind == "ball" else size[1] if kind == "cylinder" else size[2])


def _with_distractors(base_cls, hand_board: Optional[HandBoard] = None, distractor_set: str = "boxes",
                      lookalike_of: Tuple[str, ...] = ()):
    """``base_cls`` with MAX_DISTRACTORS extra free objects (``DISTRACTOR_SETS[distractor_set]``) merged into its
    model (robosuite scenes cannot gain bodies at run time, so they are always built and parked when a setting
    does not use them), optionally MAX_LOOKALIKES copies of the box objects named ``lookalike_of`` (in turn), and
    optionally a calibration plate on the hand."""
    from robosuite.models.objects import BallObject, BoxObject, CylinderObject
    classes = {"box": BoxObject, "cylinder": CylinderObject, "ball": BallObject}

    def _load_model(self):
        base_cls._load_model(self)
        # Sizes are fixed, so the generator robosuite draws random ones from is not needed (and not every
        # primitive takes it).
        self.distractor_objects = [classes[kind](name=f"distractor{i}", size=list(size),
                                                 rgba=list(DISTRACTOR_RGBA[i]))
                                   for i, (kind, size) in enumerate(DISTRACTOR_SETS[distractor_set])]
        self.model.merge_objects(self.distractor_objects)
        self.lookalike_objects, self.lookalike_sources = [], []
        if lookalike_of:
            sources = {obj.name: obj for obj in self.model.mujoco_objects if obj.name in lookalike_of}
            for i in range(MAX_LOOKALIKES):
                source = sources[lookalike_of[i % len(lookalike_of)]]
                self.lookalike_objects.append(BoxObject(name=f"lookalike{i}", size=list(source.size),
                                                        rgba=list(source.rgba), material=source.material))
                self.lookalike_sources.append(source.name)
            self.model.merge_objects(self.lookalike_objects)
        if hand_board is not None:
            _add_hand_board(self.model, hand_board)

    # robosuite's metaclass registers every subclass by name; the name says what it is.
    suffix = ("WithDistractors" if distractor_set == "boxes" else f"With{distractor_set.title()}Distractors") + (
        "AndLookalikes" if lookalike_of else "") + ("AndHandBoard" if hand_board is not None else "")
    return type(f"{base_cls.__name__}{suffix}", (base_cls,), {"_load_model": _load_model})


def _add_hand_board(model, board: HandBoard) -> None:
    from xml.etree import ElementTree as ET
    if not Path(board.texture_png).is_file():
        raise ValueError(f"hand board texture {board.texture_png}: not found")
    hand = next((b for b in model.worldbody.iter("body") if b.get("name") == HAND_BODY), None)
    if hand is None:
        raise ValueError(f"hand board: no body {HAND_BODY!r} in the scene")
    ET.SubElement(model.asset, "texture", name="groot_board_texture", type="2d", file=str(board.texture_png))
    ET.SubElement(model.asset, "material", name="groot_board_material", texture="groot_board_texture",
                  texrepeat="1 1", texuniform="false", specular="0", shininess="0", reflectance="0")
    plate = ET.SubElement(hand, "body", name="groot_board", pos=" ".join(map(str, board.pos)),
                          quat=" ".join(map(str, board.quat_wxyz)))
    ET.SubElement(plate, "geom", name="groot_board_geom", type="box", material="groot_board_material",
                  size=f"{board.size_m[0] / 2} {board.size_m[1] / 2} 0.001", contype="0", conaffinity="0",
                  group="1", mass="0.0001")


def _robosuite():
    """Import robosuite with OpenCV image convention (must be set before ``suite.make``)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import robosuite
    robosuite.macros.IMAGE_CONVENTION = "opencv"
    import robosuite as suite
    return suite


@dataclass
class Observation:
    """One control step's observation, in the project's conventions."""

    step: int
    rgb: np.ndarray                  # (H, W, 3) uint8
    depth_m: np.ndarray              # (H, W) float32 metres along the optical axis
    masks: np.ndarray                # (H, W) uint8: 0 background, k = task object k, K+1 = robot
    joint_positions: np.ndarray      # 7 arm joints
    finger_positions: np.ndarray     # 2 finger joints (m)
    ee_pose: np.ndarray              # 4x4 T_base_ee
    object_poses: np.ndarray         # (K, 4, 4) T_base_object for each task object
    target_pose: Optional[np.ndarray]  # 4x4 T_base_target for place tasks (stack: cubeB; can: its bin), else None
    success: bool                    # task success held for ``success_hold_steps`` consecutive steps
    raw_success: bool                # this step's success check


class SimTask:
    BACKEND = "robosuite"   # the TaskSpec.backend this class simulates

    def __init__(self, task: str = "stack", *, camera: str = "agentview", width: int = 224, height: int = 224,
                 seed: int = 0, perturbation: Perturbation = Perturbation(), success_hold_steps: int = 10,
                 render: bool = True, action_noise: float = 0.0, hand_board: Optional[HandBoard] = None,
                 distractor_set: str = "boxes", render_masks: bool = True) -> None:
        """``action_noise``: std of Gaussian noise added to the executed translation (normalized units; 1 = 5 cm per
        step), drawn reproducibly per episode seed. Demonstrations collected with it show the expert correcting
        perturbed states while its recorded commands stay clean (DART, Laskey et al. 2017). ``render_masks``: also
        render the instance segmentation (the ground-truth masks), a second render pass, so a stand-in nobody
        measures perception against leaves it out (the masks are then zero). The camera is a
        :class:`~groot_bridge.scene_camera.SceneCamera` sampled where robosuite samples its own sensors (the 24th
        of the step's 25 physics substeps); :meth:`make_camera` builds another one for rendering elsewhere, e.g. a
        camera thread of its own."""
        if task not in TASKS:
            raise ValueError(f"task {task!r}: expected one of {', '.join(TASKS)}")
        if TASKS[task].backend != self.BACKEND:
            raise ValueError(f"task {task!r} runs in the {TASKS[task].backend} simulator, not in {self.BACKEND}: "
                             f"build it with groot_bridge.simulators.make_sim_task")
        if not (16 <= width <= 1280 and 16 <= height <= 1280):
            raise ValueError(f"camera resolution {width}x{height}: expected 16..1280 pixels per side")
        self.task_name, self.spec = task, TASKS[task]
        self.camera, self.width, self.height = camera, int(width), int(height)
        self.render = bool(render)
        self.render_masks = bool(render and render_masks)
        if not 0.0 <= float(action_noise) <= 1.0:
            raise ValueError(f"action noise {action_noise}: expected a standard deviation in [0, 1]")
        self.action_noise = float(action_noise)
        self._noise_rng: Optional[np.random.Generator] = None   # seeded per episode in reset()
        self.success_hold_steps = int(success_hold_steps)
        self.seed = int(seed)
        if distractor_set not in DISTRACTOR_SETS:
            raise ValueError(f"distractor set {distractor_set!r}: expected one of {', '.join(DISTRACTOR_SETS)}")
        self.distractor_set = distractor_set
        # Look-alike bodies only when asked for: every other setting's scene stays the model it always was.
        self._lookalike_slots = MAX_LOOKALIKES if perturbation.lookalikes else 0
        self.env = self._make_env(hand_board)
        self.sim = self.env.sim
        self.model = self.sim.model
        self._mujoco_names()
        self._canonical = self._snapshot_canonical()
        self.perturbation = Perturbation()
        self.set_perturbation(perturbation)
        self._step = 0
        self._hold = 0
        self._start_heights: Optional[np.ndarray] = None
        self.last: Optional[Observation] = None
        self.camera_sensor: Optional[SceneCamera] = None
        if render:
            self.camera_sensor = self.make_camera()
            self._add_camera_observables()

    # --- set-up ------------------------------------------------------------------------------------------
    def _make_env(self, hand_board: Optional[HandBoard]):
        """The robosuite environment: no renderer of robosuite's own (the camera is a SceneCamera), no reset of
        the model between episodes, no horizon (the stand-in ends episodes)."""
        _robosuite()
        from robosuite.controllers import load_composite_controller_config
        from robosuite.environments.base import REGISTERED_ENVS
        controller = load_composite_controller_config(robot="Panda")
        kwargs = dict(robots="Panda", controller_configs=controller, has_renderer=False,
                      has_offscreen_renderer=False, use_camera_obs=False, control_freq=int(CONTROL_HZ),
                      hard_reset=False, horizon=100_000, ignore_done=True, reward_shaping=False, seed=self.seed)
        return _with_distractors(REGISTERED_ENVS[self.spec.env_name], hand_board, self.distractor_set,
                                 self._lookalike_sources())(**kwargs)

    def _lookalike_sources(self) -> Tuple[str, ...]:
        """The task objects look-alikes copy (its boxes); none unless the stand-in was made with look-alikes."""
        if not self._lookalike_slots:
            return ()
        boxes = tuple(name for name in self.spec.objects if self.spec.env_name in BOX_TASKS)
        if not boxes:
            raise ValueError(f"lookalikes: the {self.task_name} stand-in's objects are not boxes (look-alikes are "
                             f"copies of box objects: tasks {', '.join(t for t, s in TASKS.items() if s.env_name in BOX_TASKS)})")
        return boxes

    def _robot_instances(self) -> Tuple[str, ...]:
        """The robosuite instance names that make up the robot (arm, gripper, mount)."""
        return ROBOT_INSTANCES

    def _mujoco_names(self) -> None:
        import mujoco
        self._mj = mujoco
        m = self.model._model
        self.camera_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if self.camera_id < 0:
            raise ValueError(f"camera {self.camera!r}: not in the {self.spec.env_name} scene")
        self.base_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0_base")
        self._find_objects()

    def _find_objects(self) -> None:
        """The task objects' bodies and geoms."""
        objects = [self.mujoco_object(name) for name in self.spec.objects]
        self._object_bodies = [self.sim.model.body_name2id(obj.root_body) for obj in objects]
        self._object_geoms = [[self.model.geom_name2id(g) for g in obj.contact_geoms + obj.visual_geoms]
                              for obj in objects]
        # PickPlace draws a translucent copy of each object in its target bin (visual only). No real scene has
        # them, and the instance masks label a can seen through its 30 %-alpha copy as that copy, i.e.
        # background (43 of 192 can pixels once it is placed): hidden, with alpha 0 MuJoCo renders them nowhere.
        for ghost in getattr(self.env, "visual_objects", []):
            for geom in ghost.visual_geoms + ghost.contact_geoms:
                self.model.geom_rgba[self.model.geom_name2id(geom), 3] = 0.0

    def mujoco_object(self, name: str):
        """The robosuite object (MujocoObject) of instance ``name``."""
        for obj in self.env.model.mujoco_objects:
            if obj.name == name:
                return obj
        raise ValueError(f"object {name!r}: not in the {self.spec.env_name} scene")

    def _snapshot_canonical(self) -> dict:
        m = self.model
        return {
            "cam_pos": m.cam_pos[self.camera_id].copy(), "cam_quat": m.cam_quat[self.camera_id].copy(),
            "mat_rgba": m.mat_rgba.copy(), "mat_texid": m.mat_texid.copy(),
            "light_diffuse": m.light_diffuse.copy(), "light_dir": m.light_dir.copy(),
            "geom_size": m.geom_size.copy(), "geom_rgba": m.geom_rgba.copy(), "geom_matid": m.geom_matid.copy(),
            "geom_rbound": m.geom_rbound.copy(), "geom_aabb": m._model.geom_aabb.copy(),
        }

    def geom_labels(self) -> np.ndarray:
        """Annotation label of every geom (0 background, k = task object k, the robot last), from robosuite's
        geom → instance map."""
        labels = np.zeros(self.model._model.ngeom, np.uint8)
        robot_id, robot = len(self.spec.objects) + 1, self._robot_instances()
        for geom, instance in self.env.model.geom_ids_to_instances.items():
            if instance in self.spec.objects:
                labels[geom] = self.spec.objects.index(instance) + 1
            elif instance in robot:
                labels[geom] = robot_id
        return labels

    def make_camera(self, masks: Optional[bool] = None) -> SceneCamera:
        """A camera of this scene's ``camera`` (with instance masks when ``masks``, default ``render_masks``). It
        renders in the thread that uses it first; the model it shares must not change while it renders."""
        masks = self.render_masks if masks is None else masks
        return SceneCamera(self.model._model, self.camera_id, self.width, self.height,
                           self.geom_labels() if masks else None)

    def _add_camera_observables(self) -> None:
        """The camera as robosuite observables (one render for color, depth and masks), so images are sampled on
        robosuite's schedule, at the same physics substep as the joint states."""
        from robosuite.utils.observables import Observable, sensor
        name = self.camera

        @sensor(modality="image")
        def camera_image(obs_cache):
            rgb, depth, labels = self.camera_sensor.render(self.sim.data._data)
            obs_cache[f"{name}_depth_m"] = depth
            obs_cache[f"{name}_labels"] = labels if labels is not None else np.zeros((self.height, self.width), np.uint8)
            return rgb

        def cached(key, dtype):
            @sensor(modality="image")
            def read(obs_cache):
                return obs_cache[key] if key in obs_cache else np.zeros((self.height, self.width), dtype)
            return read

        for observable_name, fn in ((f"{name}_image", camera_image),
                                    (f"{name}_depth_m", cached(f"{name}_depth_m", np.float32)),
                                    (f"{name}_labels", cached(f"{name}_labels", np.uint8))):
            self.env.add_observable(Observable(observable_name, fn, sampling_rate=self.env.control_freq))

    # --- perturbations -----------------------------------------------------------------------------------
    def workspace_centre(self) -> np.ndarray:
        """World position the camera perturbations rotate about: the table top below the objects' area."""
        offset = getattr(self.env, "table_offset", None)
        if offset is None:  # PickPlace: between the two bins
            offset = (np.asarray(self.env.bin1_pos) + np.asarray(self.env.bin2_pos)) / 2
        return np.asarray(offset, dtype=np.float64)

    def set_perturbation(self, perturbation: Perturbation) -> None:
        """Apply ``perturbation`` on top of the canonical scene (takes effect now and persists over resets)."""
        m, c, mujoco = self.model, self._canonical, self._mj
        self._check_textures(perturbation)
        self._check_object_category(perturbation)
        if perturbation.object_rgba is not None and (
                not perturbation.object_rgba or any(len(c) != 4 for c in perturbation.object_rgba)):
            raise ValueError(f"object_rgba: expected one or more RGBA colours (used in turn for {self.spec.objects})")
        if not 0 <= perturbation.distractors <= self.max_distractors():
            raise ValueError(f"distractors: expected 0..{self.max_distractors()}, got {perturbation.distractors}")
        if not 0 <= perturbation.lookalikes <= self.max_lookalikes():
            raise ValueError(f"lookalikes: expected 0..{self.max_lookalikes()} (the look-alikes this stand-in was "
                             f"built with: build it with the perturbation that asks for them), got "
                             f"{perturbation.lookalikes}")
        if not (0.0 <= perturbation.lookalike_delta_e <= 100.0 and 0.0 <= perturbation.lookalike_size_spread <= 0.5
                and 0.0 <= perturbation.lookalike_clearance_m <= 0.3):
            raise ValueError(f"lookalike_delta_e {perturbation.lookalike_delta_e}, lookalike_size_spread "
                             f"{perturbation.lookalike_size_spread}, lookalike_clearance_m "
                             f"{perturbation.lookalike_clearance_m}: expected 0..100, 0..0.5 and 0..0.3 m")
        if not 0.5 <= perturbation.object_scale <= 2.0 or not 0.5 <= perturbation.object_aspect <= 2.0:
            raise ValueError("object_scale and object_aspect: expected values in 0.5..2.0")
        camera_moved = (perturbation.camera_yaw_deg or perturbation.camera_pitch_deg or any(perturbation.camera_shift)
                        or perturbation.camera_bump_yaw_deg or perturbation.camera_bump_pitch_deg
                        or any(perturbation.camera_bump_shift))
        if camera_moved and self.model._model.cam_bodyid[self.camera_id] != 0:
            raise ValueError(f"camera perturbations: camera {self.camera!r} is mounted on the robot; only a fixed "
                             f"(world) camera can be moved about the workspace")
        # Camera: rotate the canonical world pose about the workspace centre.
        m.cam_pos[self.camera_id], m.cam_quat[self.camera_id] = c["cam_pos"], c["cam_quat"]
        self._calibrated_camera = self._rotated_camera(perturbation)
        m.cam_pos[self.camera_id], m.cam_quat[self.camera_id] = self._bumped_camera(*self._calibrated_camera,
                                                                                      perturbation)
        # Background: materials, textures, lights.
        m.mat_rgba[:], m.mat_texid[:] = c["mat_rgba"], c["mat_texid"]
        for materials, rgba, texture in zip(self.background_materials(),
                                            (perturbation.table_rgba, perturbation.floor_rgba, perturbation.wall_rgba),
                                            (perturbation.table_texture, perturbation.floor_texture,
                                             perturbation.wall_texture)):
            for material in materials:
                mid = mujoco.mj_name2id(m._model, mujoco.mjtObj.mjOBJ_MATERIAL, material)
                if mid < 0:
                    continue
                if rgba is not None:
                    m.mat_rgba[mid] = rgba
                if texture is not None:
                    self._retexture(mid, texture)
        m.light_diffuse[:] = np.clip(c["light_diffuse"] * perturbation.light_scale, 0.0, 1.0)
        m.light_dir[:] = c["light_dir"]
        if perturbation.light_direction is not None:
            d = np.asarray(perturbation.light_direction, dtype=np.float64)
            m.light_dir[:] = d / np.linalg.norm(d)
        # Objects: size, shape within the category, colour.
        m.geom_size[:], m.geom_rgba[:], m.geom_matid[:], m.geom_rbound[:] = (
            c["geom_size"], c["geom_rgba"], c["geom_matid"], c["geom_rbound"])
        m._model.geom_aabb[:] = c["geom_aabb"]
        for k, geoms in enumerate(self._object_geoms):
            for g in geoms:
                scale = np.array([perturbation.object_aspect, 1.0 / perturbation.object_aspect, 1.0])
                if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
                    scale = np.ones(3)  # cylinders/meshes: scale uniformly only
                m.geom_size[g] = c["geom_size"][g] * scale * perturbation.object_scale
                m.geom_rbound[g] = c["geom_rbound"][g] * perturbation.object_scale * max(scale)
                # The collision midphase reads the geom's bounding box: it must grow with the geom.
                m._model.geom_aabb[g, 3:] = c["geom_aabb"][g, 3:] * scale * perturbation.object_scale
                if perturbation.object_rgba is not None:
                    m.geom_matid[g] = -1
                    m.geom_rgba[g] = perturbation.object_rgba[k % len(perturbation.object_rgba)]
        self.perturbation = perturbation
        self._place_distractors()
        self._place_lookalikes()
        self.sim.forward()

    def background_materials(self) -> Tuple[Tuple[str, ...], Tuple[str, ...], Tuple[str, ...]]:
        """The scene's table, floor and wall materials (what the background fields recolour and retexture)."""
        return (("table_ceramic",), ("floorplane",), ("walls_mat",))

    def max_distractors(self) -> int:
        return MAX_DISTRACTORS

    def max_lookalikes(self) -> int:
        return self._lookalike_slots

    def _check_textures(self, perturbation: Perturbation) -> None:
        for name in (perturbation.table_texture, perturbation.floor_texture, perturbation.wall_texture):
            if name is not None and name not in BACKGROUND_TEXTURES:
                raise ValueError(f"background texture {name!r}: expected one of {sorted(BACKGROUND_TEXTURES)}")

    def _check_object_category(self, perturbation: Perturbation) -> None:
        if perturbation.object_category is not None:
            raise ValueError(f"object_category {perturbation.object_category!r}: a LIBERO object category; the "
                             f"robosuite stand-in's new objects are its boxes resized and recoloured (object_scale, "
                             f"object_aspect, object_rgba)")

    def _retexture(self, material_id: int, name: str) -> None:
        self.model.mat_texid[material_id, self._mj.mjtTextureRole.mjTEXROLE_RGB] = self._texture_id(name)

    def _texture_id(self, name: str) -> int:
        """Id of the scene texture ``name`` stands for; a scene without it (another arena) is an error."""
        mujoco = self._mj
        tid = mujoco.mj_name2id(self.model._model, mujoco.mjtObj.mjOBJ_TEXTURE, BACKGROUND_TEXTURES[name])
        if tid < 0:
            raise ValueError(f"background texture {name!r}: the {self.spec.env_name} scene has no "
                             f"{BACKGROUND_TEXTURES[name]!r} texture to use")
        return tid

    def _rotated_camera(self, p: Perturbation) -> Tuple[np.ndarray, np.ndarray]:
        pos = self._canonical["cam_pos"].astype(np.float64)
        w, x, y, z = self._canonical["cam_quat"]
        rot = quaternion_to_matrix([x, y, z, w])
        centre = self.workspace_centre()
        offset = pos - centre
        if p.camera_pitch_deg:
            axis = np.cross(offset, [0.0, 0.0, 1.0])
            if np.linalg.norm(axis) > 1e-9:
                r = rotation_about_axis(axis, np.deg2rad(p.camera_pitch_deg))
                offset, rot = r @ offset, r @ rot
        if p.camera_yaw_deg:
            r = rotation_about_axis([0.0, 0.0, 1.0], np.deg2rad(p.camera_yaw_deg))
            offset, rot = r @ offset, r @ rot
        new_pos = centre + offset + np.asarray(p.camera_shift, dtype=np.float64)
        qx, qy, qz, qw = matrix_to_quaternion(rot)
        return new_pos, np.array([qw, qx, qy, qz])

    @staticmethod
    def _bumped_camera(pos: np.ndarray, quat_wxyz: np.ndarray, p: Perturbation) -> Tuple[np.ndarray, np.ndarray]:
        w, x, y, z = quat_wxyz
        rot = quaternion_to_matrix([x, y, z, w])   # world <- MuJoCo camera (x right, y up, looking along -z)
        if p.camera_bump_pitch_deg:   # about the camera's own x axis; looking down is a negative turn there
            rot = rot @ rotation_about_axis([1.0, 0.0, 0.0], -np.deg2rad(p.camera_bump_pitch_deg))
        if p.camera_bump_yaw_deg:
            rot = rotation_about_axis([0.0, 0.0, 1.0], np.deg2rad(p.camera_bump_yaw_deg)) @ rot
        qx, qy, qz, qw = matrix_to_quaternion(rot)
        return np.asarray(pos, np.float64) + np.asarray(p.camera_bump_shift, np.float64), np.array([qw, qx, qy, qz])

    def distractor_region(self) -> Tuple[np.ndarray, np.ndarray]:
        """World xy rectangle (low, high) where distractors may stand: the free table, or the source bin."""
        if self.spec.env_name == "PickPlaceCan":
            centre, half = np.asarray(self.env.bin1_pos[:2]), np.asarray(self.env.bin_size[:2]) / 2 - 0.04
        else:
            centre, half = np.asarray(self.env.table_offset[:2]) + [0.05, 0.0], np.array([0.22, 0.3])
        return centre - half, centre + half

    def _place_distractors(self) -> None:
        """Put the first ``distractors`` boxes on the table, clear of the task objects; park the rest."""
        count = self.perturbation.distractors
        rng = np.random.default_rng(self.seed + 7919)  # per episode, independent of the task's own sampling
        taken = [self.sim.data.xpos[b][:2].copy() for b in self._object_bodies]
        low, high = self.distractor_region()
        table_z = (self.env.bin1_pos[2] if self.spec.env_name == "PickPlaceCan" else self.env.table_offset[2])
        for i, obj in enumerate(self.env.distractor_objects):
            if i < count:
                for _ in range(200):
                    xy = rng.uniform(low, high)
                    if all(np.linalg.norm(xy - other) > DISTRACTOR_CLEARANCE for other in taken):
                        break
                taken.append(xy)
                z = table_z + distractor_half_height(*DISTRACTOR_SETS[self.distractor_set][i]) + 0.005
                yaw = rng.uniform(0, np.pi)
                quat = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]  # MuJoCo order w, x, y, z
                position = [xy[0], xy[1], z]
            else:
                position, quat = [10.0 + i, 10.0, 0.05], [1.0, 0.0, 0.0, 0.0]  # on the floor, out of view
            self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([position, quat]))
            self.sim.data.set_joint_qvel(obj.joints[0], np.zeros(6))

    def _place_lookalikes(self) -> None:
        """Stand the first ``lookalikes`` copies near the objects they copy, resized and recoloured for this
        episode; park the rest (after the distractors, which keep their spots)."""
        objects = getattr(self.env, "lookalike_objects", [])
        if not objects:
            return
        p, m = self.perturbation, self.model
        rng = np.random.default_rng([self.seed, 104729])   # per episode, independent of the distractors' draws
        taken = [self.sim.data.xpos[b][:2].copy() for b in self._object_bodies] + [
            self.sim.data.get_joint_qpos(obj.joints[0])[:2].copy() for obj in self.env.distractor_objects[
                :p.distractors]]
        low, high = self.distractor_region()
        table_z = self.env.table_offset[2]
        for i, (obj, source) in enumerate(zip(objects, self.env.lookalike_sources)):
            k = self.spec.objects.index(source)
            source_geom = m.geom_name2id(self.mujoco_object(source).visual_geoms[0])
            factor = 1.0 + rng.uniform(-p.lookalike_size_spread, p.lookalike_size_spread)
            rgba = np.ones(4)
            rgba[:3] = colour_at_delta_e(self._geom_colour(source_geom), p.lookalike_delta_e, rng)
            half_height = float(m.geom_size[source_geom][2] * factor)
            for name in obj.contact_geoms + obj.visual_geoms:
                g = m.geom_name2id(name)
                m.geom_size[g] = m.geom_size[source_geom] * factor
                m.geom_rbound[g] = m.geom_rbound[source_geom] * factor
                m._model.geom_aabb[g, 3:] = m._model.geom_aabb[source_geom, 3:] * factor
            for name in obj.visual_geoms:   # flat: the copy's texture cannot be recoloured, its mean colour can
                g = m.geom_name2id(name)
                m.geom_matid[g], m.geom_rgba[g] = -1, rgba
            position, quat = [20.0 + i, 10.0, 0.05], [1.0, 0.0, 0.0, 0.0]   # on the floor, out of view
            if i < p.lookalikes:
                centre = taken[k]
                for _ in range(500):
                    angle = rng.uniform(0, 2 * np.pi)
                    xy = centre + rng.uniform(p.lookalike_clearance_m, p.lookalike_clearance_m + LOOKALIKE_RING_M
                                              ) * np.array([np.cos(angle), np.sin(angle)])
                    inside = np.all(xy >= low) and np.all(xy <= high)
                    if inside and all(np.linalg.norm(xy - other) >= p.lookalike_clearance_m for other in taken):
                        break
                taken.append(xy)
                yaw = rng.uniform(0, np.pi)
                position, quat = [xy[0], xy[1], table_z + half_height + 0.005], [np.cos(yaw / 2), 0.0, 0.0,
                                                                                np.sin(yaw / 2)]
            self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([position, quat]))
            self.sim.data.set_joint_qvel(obj.joints[0], np.zeros(6))

    def _geom_colour(self, geom: int) -> np.ndarray:
        """A geom's mean colour as rendered unlit (sRGB 0..1): its material's texture mean times the material's
        colour, else its own colour."""
        m, mujoco = self.model._model, self._mj
        material = m.geom_matid[geom]
        if material < 0:
            return m.geom_rgba[geom, :3].astype(np.float64)
        colour = m.mat_rgba[material, :3].astype(np.float64)
        texture = m.mat_texid[material, mujoco.mjtTextureRole.mjTEXROLE_RGB]
        if texture >= 0:
            size = m.tex_width[texture] * m.tex_height[texture] * m.tex_nchannel[texture]
            data = m.tex_data[m.tex_adr[texture]:m.tex_adr[texture] + size].reshape(-1, m.tex_nchannel[texture])
            colour = colour * data[:, :3].mean(0) / 255.0
        return colour

    # --- episode -----------------------------------------------------------------------------------------
    def reset(self, seed: Optional[int] = None) -> Observation:
        if seed is not None:
            self.seed = int(seed)
        # Object placement is drawn from env.rng by the placement samplers, which hold their own reference.
        self.env.rng = np.random.default_rng(self.seed)
        self._noise_rng = np.random.default_rng([self.seed, 7])
        stack = [getattr(self.env, "placement_initializer", None)]
        while stack:
            sampler = stack.pop()
            if sampler is not None:
                sampler.rng = self.env.rng
                stack.extend(getattr(sampler, "samplers", {}).values())
        self.env.reset()
        self.set_perturbation(self.perturbation)
        return self._begin_episode()

    def _begin_episode(self) -> Observation:
        """Step count, success hold and the objects' start heights from the scene as it is now; its observation."""
        self._step, self._hold = 0, 0
        self._start_heights = np.array([self.sim.data.xpos[b][2] for b in self._object_bodies])
        return self.observe()

    def step(self, action: np.ndarray) -> Observation:
        """One 20 Hz control step with a 7-D normalized OSC action (clipped to [-1, 1])."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (7,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected 7 finite values, got {action!r}")
        if self.action_noise > 0:
            a = a.copy()
            a[:3] += self._noise_rng.normal(0.0, self.action_noise, 3)
        raw, _, _, _ = self.env.step(np.clip(a, -1.0, 1.0))
        self._step += 1
        self.last = self._observe(raw)
        return self.last

    def observe(self) -> Observation:
        """The observation of the current state, rendered now (after setting the state directly, e.g. qpos +
        ``sim.forward()``); the step count is unchanged."""
        self.last = self._observe(raw=self.env._get_observations(force_update=True))
        return self.last

    def scene_state(self, stamp_ns: int = 0) -> SceneState:
        """A copy of what a picture of the scene now depends on, for a camera rendering elsewhere."""
        return SceneState.of(self.sim.data._data, stamp_ns=stamp_ns, step=self._step)

    def set_camera_rendering(self, enabled: bool) -> None:
        """Stop rendering the camera (moving the arm many steps between pictures) or start again; the observation
        holds zero images while it is off. Needs a task built with ``render=True``."""
        if self.camera_sensor is None:
            raise ValueError("camera rendering: this SimTask was built with render=False")
        for suffix in ("image", "depth_m", "labels"):
            self.env.modify_observable(f"{self.camera}_{suffix}", "enabled", bool(enabled))
        self.render = bool(enabled)

    def _check_success(self) -> bool:
        if self.task_name == "lift":
            return bool(self.sim.data.xpos[self._object_bodies[0]][2] - self._start_heights[0] > 0.04)
        return bool(self.env._check_success())

    def _observe(self, raw: dict) -> Observation:
        raw_success = self._check_success()
        self._hold = self._hold + 1 if raw_success else 0
        T_world_base = self.base_pose_world()
        T_base_world = invert_transform(T_world_base)
        ee = np.eye(4)
        ee[:3, 3] = raw["robot0_eef_pos"]
        ee[:3, :3] = quaternion_to_matrix(raw["robot0_eef_quat"])
        objects = np.stack([T_base_world @ self._body_pose_world(b) for b in self._object_bodies])
        if self.render:
            rgb = raw[f"{self.camera}_image"]
            depth = raw[f"{self.camera}_depth_m"]
            masks = raw[f"{self.camera}_labels"]
        else:
            rgb = np.zeros((self.height, self.width, 3), np.uint8)
            depth = np.zeros((self.height, self.width), np.float32)
            masks = np.zeros((self.height, self.width), np.uint8)
        return Observation(step=self._step, rgb=rgb, depth_m=depth, masks=masks,
                           joint_positions=np.asarray(raw["robot0_joint_pos"], dtype=np.float64),
                           finger_positions=np.asarray(raw["robot0_gripper_qpos"], dtype=np.float64),
                           ee_pose=T_base_world @ ee, object_poses=objects, target_pose=self._target_pose(T_base_world),
                           success=self._hold >= self.success_hold_steps, raw_success=raw_success)

    def _target_pose(self, T_base_world: np.ndarray) -> Optional[np.ndarray]:
        if self.task_name == "stack":
            return T_base_world @ self._body_pose_world(self._object_bodies_by_name("cubeB"))
        if self.task_name == "pick_place_can":
            target = np.eye(4)
            target[:3, 3] = self.env.target_bin_placements[self.env.object_to_id["can"]]
            return T_base_world @ target
        return None

    def _object_bodies_by_name(self, name: str) -> int:
        return self._object_bodies[self.spec.objects.index(name)]

    def _body_pose_world(self, body: int) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, 3] = self.sim.data.xpos[body]
        pose[:3, :3] = self.sim.data.xmat[body].reshape(3, 3)
        return pose

    def base_pose_world(self) -> np.ndarray:
        return self._body_pose_world(self.base_body)

    # --- camera model ------------------------------------------------------------------------------------
    def intrinsics_matrix(self) -> np.ndarray:
        fovy = float(self.model.cam_fovy[self.camera_id])
        f = 0.5 * self.height / np.tan(np.deg2rad(fovy) / 2)
        # Pixel centres at integer coordinates: the image centre is at (W-1)/2, (H-1)/2.
        return np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2], [0.0, 0.0, 1.0]])

    def camera_pose_base(self) -> np.ndarray:
        """``T_base_camera`` with OpenCV optical axes (x right, y down, z forward)."""
        return self._optical_pose_base(self.sim.data.cam_xpos[self.camera_id],
                                       self.sim.data.cam_xmat[self.camera_id].reshape(3, 3))

    def calibrated_camera_pose_base(self) -> np.ndarray:
        """``T_base_camera`` as calibrated: the camera's pose before a ``camera_bump_*`` moved it (= the true pose
        without one). What the stand-in publishes as the extrinsics."""
        if self.model._model.cam_bodyid[self.camera_id] != 0:
            return self.camera_pose_base()   # a camera on the robot is never perturbed
        pos, (w, x, y, z) = self._calibrated_camera
        return self._optical_pose_base(pos, quaternion_to_matrix([x, y, z, w]))

    def _optical_pose_base(self, position: np.ndarray, rotation_world_camera: np.ndarray) -> np.ndarray:
        """``T_base_camera`` (OpenCV optical axes) of a MuJoCo camera at ``position`` / ``rotation`` in the world."""
        world = np.eye(4)
        world[:3, 3] = position
        # MuJoCo cameras look along -z with y up; the optical frame flips y and z.
        world[:3, :3] = np.asarray(rotation_world_camera) @ np.diag([1.0, -1.0, -1.0])
        return invert_transform(self.base_pose_world()) @ world

    def close(self) -> None:
        if self.camera_sensor is not None:
            self.camera_sensor.close()
        self.env.close()
