"""Episode bags + an annotation → per-demo arrays for training (``groot_bag2dataset``'s core; no ROS).

Streams are aligned on the camera frame's header stamp: depth, camera_info, joint states and the end-effector
pose carry it, and a teleop/policy twist is stamped with the observation it answered, so each frame's action is
exactly the command computed from it (the gripper value, unstamped, is the newest one recorded before that
twist). Idle frames before the motion starts are skipped. Masks come from the configured VOS backend primed with
the annotation (memory cleared per demo), then the same back-projection and grouping as the live pipeline.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from groot_common import topics
from groot_perception.annotation import Annotation
from groot_common.bags import deserialize, header_stamp_ns, iter_messages
from groot_common.camera import CameraIntrinsics
from groot_common.messages import (camera_info_to_intrinsics, depth_to_metres, episode_event, image_to_array,
                                       pose_to_matrix, transform_to_matrix)
from groot_common.osc import ARM_JOINT_NAMES, FINGER_JOINT_NAMES, twist_to_action
from groot_perception.pointcloud import ObjectCloudState, Workspace, group_points, object_points
from groot_perception.rgbd import RgbdFrame, crop_resize, prepare_frame
from groot_perception.robot_model import gripper_in_camera, robot_mask
from groot_common.transforms import matrix_to_quaternion
from groot_perception.vos.oracle import OracleVos
from groot_perception.correspondence import Correspondence
from groot_perception.vos.priming import first_frame
from groot_perception.vos.tabletop import tabletop_from_annotation
from groot_policy.processing import baseline_images, gripper_opening

ARM_JOINTS, FINGER_JOINTS = ARM_JOINT_NAMES, FINGER_JOINT_NAMES
IDLE_THRESHOLD = 1e-3   # |action[:6]| below this before the first motion: idle (the authors' rule)
SIM_MASKS = topics.SIM_MASKS.name
EXTRINSICS_TOPICS = (topics.SOURCE_EXTRINSICS.name, topics.CAMERA_EXTRINSICS.name)


@dataclass
class Demo:
    bag: Path
    stamps: np.ndarray            # (T,) ns
    object_points: np.ndarray     # (T, O, 512, 3) base frame, m
    centres: np.ndarray           # (T, O, G, 3)
    neighbourhoods: np.ndarray    # (T, O, G, K, 3), centred
    joint_states: np.ndarray      # (T, 7)
    gripper_states: np.ndarray    # (T, 1): finger opening (policy.gripper_opening), m
    ee_pos: np.ndarray            # (T, 3)
    ee_quat: np.ndarray           # (T, 4) x, y, z, w
    actions: np.ndarray           # (T, 7) normalized OSC
    intrinsics: CameraIntrinsics
    T_base_camera: np.ndarray
    skipped_idle: int = 0
    reused_points: Dict[int, int] = field(default_factory=dict)
    bag_sha256: str = ""
    rgb: Optional[np.ndarray] = None        # (T, S, S, 3) uint8, for the image baseline (image_size > 0)
    depth: Optional[np.ndarray] = None      # (T, S, S) float16 metres, likewise
    end_event: Optional[Dict] = None        # the bag's /groot/episode end event (task, setting, success), if any


def bag_digest(bag: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(Path(bag).iterdir()):
        if path.is_file():
            with open(path, "rb") as handle:
                for block in iter(lambda: handle.read(1 << 20), b""):
                    digest.update(block)
    return digest.hexdigest()


def episode_outcome(bag: Path) -> Optional[bool]:
    """The ``success`` of the bag's ``/groot/episode`` end event; None when the bag records no outcome (a person's
    teleop without a success check)."""
    end = episode_end(bag)
    return bool(end["success"]) if end is not None and "success" in end else None


def episode_end(bag: Path) -> Optional[Dict]:
    """The bag's ``/groot/episode`` end event (its JSON), None when it has none. An end event with
    ``interrupted: true`` is one the recorder (or ``groot_bag recover``) wrote for an episode that never ended."""
    end = None
    for _, type_name, _, raw in iter_messages(bag, [topics.EPISODE.name]):
        event = episode_event(deserialize(raw, type_name).data)
        if event is not None and event.get("event") == "end":
            end = event
    return end


def left_out(end: Optional[Dict], keep_failed: bool, keep_interrupted: bool) -> Optional[str]:
    """Why an episode with end event ``end`` is not a demonstration (None: it is): behaviour cloning copies a
    failed one, and an interrupted one never ended (``--keep-failed`` / ``--keep-interrupted`` take them)."""
    if not keep_interrupted and end is not None and end.get("interrupted"):
        return f"interrupted episode ({end.get('reason', 'it never ended')}; --keep-interrupted takes what it has)"
    if not keep_failed and end is not None and end.get("success") is False:
        return "failed demonstration (its episode end reports success=false; --keep-failed takes it)"
    return None


def add_episode_options(parser) -> None:
    """The command-line options of the tools that read episode bags as demonstrations (groot_bag2dataset,
    groot_export): which episodes count, what to do with a bad bag, the model resolution."""
    parser.add_argument("--keep-failed", action="store_true", help="also take episodes whose /groot/episode end "
                        "event reports success=false (left out by default: behaviour cloning copies them)")
    parser.add_argument("--keep-interrupted", action="store_true", help="also take episodes whose recording "
                        "stopped before they ended (an end event marked interrupted; left out by default)")
    parser.add_argument("--skip-bad", action="store_true", help="skip unreadable or unusable bags and report them")
    parser.add_argument("--width", type=int, default=0, help="model resolution: crop and resize frames as rgbd_node "
                        "does (default: as recorded)")
    parser.add_argument("--height", type=int, default=0)


def read_episode(bag: Path):
    """Everything a demo needs from one bag, keyed by header stamp."""
    wanted = [topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name, topics.CAMERA_INFO.name,
              topics.JOINT_STATES_TOPIC.name, topics.EE_POSE.name, topics.CMD_TWIST.name, topics.CMD_GRIPPER.name,
              SIM_MASKS, *EXTRINSICS_TOPICS]
    frames: Dict[int, Dict] = {}
    actions: Dict[int, np.ndarray] = {}
    gripper, extrinsics = -1.0, None
    for topic, type_name, _, raw in iter_messages(bag, wanted):
        if topic == topics.CMD_GRIPPER.name:
            gripper = float(deserialize(raw, type_name).data)
            continue
        msg = deserialize(raw, type_name)
        if topic in EXTRINSICS_TOPICS:
            extrinsics = transform_to_matrix(msg, source=f"{bag}:{topic}")[0]
            continue
        stamp = header_stamp_ns(raw)
        if topic == topics.CMD_TWIST.name:
            lin, ang = msg.twist.linear, msg.twist.angular
            action = twist_to_action([lin.x, lin.y, lin.z], [ang.x, ang.y, ang.z], gripper)
            if not np.all(np.isfinite(action)):
                raise ValueError(f"{bag}:{topic}: non-finite command at stamp {stamp} (linear {[lin.x, lin.y, lin.z]}, "
                                 f"angular {[ang.x, ang.y, ang.z]}, gripper {gripper}); a demonstration cannot teach "
                                 "it (use --skip-bad to leave the bag out)")
            actions[stamp] = action
            continue
        entry = frames.setdefault(stamp, {})
        where = f"{bag}:{topic}"
        if topic == topics.CAMERA_COLOR.name:
            entry["rgb"] = image_to_array(msg, source=where, expected_encodings=("rgb8",)).copy()
        elif topic == topics.CAMERA_DEPTH.name:
            entry["depth"] = depth_to_metres(image_to_array(msg, source=where, expected_encodings=("16UC1", "32FC1")),
                                             msg.encoding)
        elif topic == topics.CAMERA_INFO.name:
            entry["intrinsics"] = camera_info_to_intrinsics(msg, source=where)
        elif topic == topics.JOINT_STATES_TOPIC.name:
            names = list(msg.name)
            index = {n: i for i, n in enumerate(names)}
            missing = [n for n in ARM_JOINTS + FINGER_JOINTS if n not in index]
            if missing:
                raise ValueError(f"{where}: joints {missing} missing, expected {ARM_JOINTS + FINGER_JOINTS}")
            position = np.asarray(msg.position, dtype=np.float64)
            if not np.all(np.isfinite(position)):
                raise ValueError(f"{where}: non-finite joint positions at stamp {stamp}")
            entry["joints"] = position[[index[n] for n in ARM_JOINTS]]
            entry["fingers"] = position[[index[n] for n in FINGER_JOINTS]]
        elif topic == topics.EE_POSE.name:
            entry["ee"] = pose_to_matrix(msg.pose)
        elif topic == SIM_MASKS:
            entry["sim_masks"] = image_to_array(msg, source=where).copy()
    if extrinsics is None:
        raise ValueError(f"bag {bag}: no T_base_camera ({' or '.join(EXTRINSICS_TOPICS)}); record it or calibrate")
    return frames, actions, extrinsics


CAMERA_KEYS, STATE_KEYS = ("rgb", "depth", "intrinsics"), (("joints", "fingers"), ("ee",))


def align_streams(frames: Dict[int, Dict], actions: Dict[int, np.ndarray], *, period_ns: int = 50_000_000,
                  state_slop_ns: int = 25_000_000, hold_ns: int = 100_000_000) -> Tuple[Dict[int, Dict], Dict]:
    """One entry per control step: camera frame + robot state + the command that answers it.

    The stand-in (and the policy in lockstep) stamps state and command with the camera frame's stamp, so they
    match exactly. A real recording has separate clocks: a 30 Hz camera, joint states at their own rate, a
    teleop's commands stamped when sent. Frames are then taken at the control rate (the camera frame nearest to
    each ``period_ns`` tick), each with the joint state and end-effector pose nearest to it (within
    ``state_slop_ns``) and the first command sent in the period after it — else the newest one before it, held
    at most ``hold_ns`` (a teleop re-sends while the user holds still). Frames left without state or command
    are left out. Returns (frames, actions) keyed by the kept camera stamps."""
    camera = sorted(s for s, e in frames.items() if all(k in e for k in CAMERA_KEYS))
    complete = [s for s in camera if s in actions and all(k in frames[s] for keys in STATE_KEYS for k in keys)]
    if camera and len(complete) >= 0.9 * len(camera):    # one clock (the stand-in): exact matches
        return {s: frames[s] for s in complete}, {s: actions[s] for s in complete}
    ticks, taken = [], set()
    if camera:
        times = np.asarray(camera, np.int64)
        for tick in range(camera[0], camera[-1] + 1, period_ns):
            nearest = int(times[np.argmin(np.abs(times - tick))])
            if abs(nearest - tick) <= period_ns // 2 and nearest not in taken:
                taken.add(nearest)
                ticks.append(nearest)
    state_stamps = [np.asarray(sorted(s for s, e in frames.items() if all(k in e for k in keys)), np.int64)
                    for keys in STATE_KEYS]
    command_stamps = np.asarray(sorted(actions), np.int64)
    out_frames, out_actions = {}, {}
    for stamp in ticks:
        entry = {k: frames[stamp][k] for k in frames[stamp]}
        for keys, stamps in zip(STATE_KEYS, state_stamps):
            if not stamps.size:
                break
            nearest = int(stamps[np.argmin(np.abs(stamps - stamp))])
            if abs(nearest - stamp) > state_slop_ns:
                break
            entry.update({k: frames[nearest][k] for k in keys})
        else:
            i = int(np.searchsorted(command_stamps, stamp))
            if i < command_stamps.size and command_stamps[i] < stamp + period_ns:
                command = int(command_stamps[i])
            elif i > 0 and stamp - command_stamps[i - 1] <= hold_ns:
                command = int(command_stamps[i - 1])
            else:
                continue
            out_frames[stamp], out_actions[stamp] = entry, actions[command]
    return out_frames, out_actions


def prepare_frames(frames: Dict[int, Dict], width: int, height: int) -> None:
    """Crop and resize every frame to the model resolution exactly as rgbd_node does (in place)."""
    for entry in frames.values():
        if not all(k in entry for k in ("rgb", "depth", "intrinsics")):
            continue
        prepared = prepare_frame(RgbdFrame(entry["rgb"], entry["depth"], entry["intrinsics"]), width, height)
        entry["rgb"], entry["depth"], entry["intrinsics"] = prepared.color, prepared.depth, prepared.intrinsics
        if "sim_masks" in entry:
            entry["sim_masks"] = crop_resize(entry["sim_masks"], width, height, nearest=True)


def episode_steps(bag: Path, size: Optional[tuple] = None):
    """A bag's control steps as a demonstration has them: (frames, actions, stamps, T_base_camera, idle steps
    skipped): the streams aligned per camera frame (:func:`align_streams`), cropped and resized to ``size`` =
    (width, height) as rgbd_node does (default: as recorded), from the first motion on (the idle frames before it
    left out). ``groot_bag2dataset`` and ``groot_export`` both read episodes through it."""
    frames, actions, T = read_episode(bag)
    if size is not None:
        prepare_frames(frames, *size)
    frames, actions = align_streams(frames, actions)
    stamps = sorted(frames)
    if not stamps:
        raise ValueError(f"bag {bag}: no frame with color, depth, camera_info, joints, ee pose and a command")
    first_motion = next((i for i, s in enumerate(stamps) if np.abs(actions[s][:6]).max() >= IDLE_THRESHOLD), None)
    if first_motion is None:
        raise ValueError(f"bag {bag}: the arm never moves (every command below {IDLE_THRESHOLD})")
    return frames, actions, stamps[first_motion:], T, first_motion


def demo_from_bag(bag: Path, annotation: Annotation, *, object_ids: List[int], workspace: Workspace,
                  backend: str = "tabletop", num_groups: int = 10, group_size: int = 64, seed: int = 0,
                  size: Optional[tuple] = None, image_size: int = 0, robot_model: str = "none") -> Demo:
    """One demo; ``size`` = (width, height) of the model resolution (default: as recorded); ``image_size`` > 0
    also keeps each model-resolution frame resized to that square (the RGB-D baseline's input); ``robot_model``
    panda: the tabletop tracker is told the arm's pixels from the recorded joint states."""
    frames, actions, stamps, T, first_motion = episode_steps(bag, size)
    first = frames[stamps[0]]
    if backend == "oracle":
        if "sim_masks" not in first:
            raise ValueError(f"bag {bag}: --vos oracle needs /sim/masks in the bag")
        vos = OracleVos()
        vos.reset(first["rgb"], first["depth"], first["sim_masks"])
    elif backend == "tabletop":
        if annotation.frame.shape[:2] != first["rgb"].shape[:2]:
            raise ValueError(f"annotation {annotation.frame.shape[1]}x{annotation.frame.shape[0]} and bag {bag} frames "
                             f"{first['rgb'].shape[1]}x{first['rgb'].shape[0]}: expected the same resolution (convert "
                             f"with --width {annotation.frame.shape[1]} --height {annotation.frame.shape[0]}, the "
                             f"annotation's size, or annotate a frame of the bags' size)")
        # another demo: its objects stand elsewhere (found by appearance first, or by shape where their colours
        # are not on the table: groot_perception.vos.priming, as vos_node primes), maybe seen from another view
        vos = tabletop_from_annotation(annotation, T)
    else:
        raise ValueError(f"VOS backend {backend!r}: expected tabletop or oracle")
    state, rng = ObjectCloudState(), np.random.default_rng(seed)
    points = []
    for s in stamps:
        f = frames[s]
        if backend == "oracle":
            vos.feed(s, f["sim_masks"])
        robot = (robot_mask(f["depth"], f["intrinsics"], T, f["joints"], f["fingers"])   # as vos_node robot_model
                 if robot_model == "panda" and backend == "tabletop" else None)      # panda does live
        if backend == "tabletop" and s == stamps[0]:
            primed = first_frame(vos, lambda: Correspondence.from_annotation(annotation), f["rgb"], f["depth"],
                                 f["intrinsics"], T_base_camera=T, robot_pixels=robot)
            vos, masks = primed.vos, primed.mask
        elif robot is not None:
            masks = vos.step(f["rgb"], f["depth"], stamp_ns=s, robot_pixels=robot,
                             gripper=gripper_in_camera(T, f["joints"], f["fingers"]))
        else:
            masks = vos.step(f["rgb"], f["depth"], stamp_ns=s)
        points.append(object_points(f["depth"], masks, f["intrinsics"], T, object_ids, workspace=workspace,
                                    state=state, rng=rng))
    points = np.stack(points)
    centres, neighbourhoods = group_points(points, num_groups, group_size)
    ee = np.stack([frames[s]["ee"] for s in stamps])
    return Demo(bag=Path(bag), stamps=np.asarray(stamps, np.int64), object_points=points, centres=centres,
                neighbourhoods=neighbourhoods,
                joint_states=np.stack([frames[s]["joints"] for s in stamps]).astype(np.float32),
                gripper_states=np.stack([gripper_opening(frames[s]["fingers"]) for s in stamps]),
                ee_pos=ee[:, :3, 3].astype(np.float32),
                ee_quat=np.stack([matrix_to_quaternion(m[:3, :3]) for m in ee]).astype(np.float32),
                actions=np.stack([actions[s] for s in stamps]).astype(np.float32), intrinsics=first["intrinsics"],
                T_base_camera=T, skipped_idle=first_motion, reused_points=dict(state.reused),
                bag_sha256=bag_digest(bag), **(baseline_images([frames[s] for s in stamps], image_size)
                                               if image_size else {}))
