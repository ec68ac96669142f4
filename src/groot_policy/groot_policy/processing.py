"""Observation and action processing shared by conversion (``groot_bag2dataset``), training and ``policy_node``:
the network's input units, point-group normalization, the gripper observation, the ``/groot/object_points``
layout per object and the RGB-D baseline's image input. Twist ⇄ action conversion is the robot contract's
(:mod:`groot_common.osc`). One definition each, so training and inference cannot drift apart.
"""

from __future__ import annotations

from typing import Dict, List, Tuple

import cv2
import numpy as np

from groot_perception.pointcloud import Workspace
from groot_perception.rgbd import crop_resize

#: Point units of the network's inputs. Group centres are taken relative to the workspace centre in 10 cm units and
#: neighbourhood offsets in 2 cm units, so both are of order one (scaled by the workspace size instead, the
#: offsets are ~0.03 and a trained network ignores its observations).
CENTRE_UNIT_M = 0.1
NEIGHBOURHOOD_UNIT_M = 0.02


def workspace_centre(workspace: Workspace) -> np.ndarray:
    """(3,) metres: the origin of the normalized group centres."""
    return (np.asarray(workspace.minimum, np.float32) + np.asarray(workspace.maximum, np.float32)) / 2


def normalize_groups(centres: np.ndarray, neighbourhoods: np.ndarray, workspace: Workspace
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """Centres → (c − workspace centre) / 10 cm; neighbourhood offsets → / 2 cm (the same for every axis, so
    the geometry keeps its shape)."""
    middle = workspace_centre(workspace)
    return (((np.asarray(centres, np.float32) - middle) / CENTRE_UNIT_M).astype(np.float32),
            (np.asarray(neighbourhoods, np.float32) / NEIGHBOURHOOD_UNIT_M).astype(np.float32))


def gripper_opening(finger_positions) -> np.ndarray:
    """The gripper observation: the opening between the fingers, (1,) metres. The Panda's two finger joints move
    in opposite directions (joint1 ∈ [0, 0.04], joint2 ∈ [−0.04, 0]), so it is joint1 − joint2 (their sum is ~0)."""
    first, second = np.asarray(finger_positions, np.float64).reshape(2)
    return np.asarray([first - second], np.float32)


def points_by_object(xyz: np.ndarray, ids: np.ndarray, num_objects: int, *, source: str = "object points"
                     ) -> np.ndarray:
    """A ``/groot/object_points`` cloud (xyz + object id per point) → (O, N, 3), objects in ascending id order
    (the annotation's order), each with the same number of points."""
    present = np.unique(ids)
    if present.size != num_objects:
        raise ValueError(f"{source}: objects {present.tolist()}, expected {num_objects} for this policy")
    per_object = [xyz[ids == i] for i in present]
    if len({len(p) for p in per_object}) != 1:
        raise ValueError(f"{source}: {[len(p) for p in per_object]} points per object, expected equal counts")
    return np.stack(per_object).astype(np.float32, copy=False)


def baseline_image(rgb: np.ndarray, depth_m: np.ndarray, image_size: int):
    """One model-resolution frame → the RGB-D baseline's input: (S, S, 3) uint8 (area) and (S, S) float16 m
    (nearest, so no depth is invented at edges). policy_node makes its input with this same function."""
    square = min(rgb.shape[:2])
    if rgb.shape[0] != rgb.shape[1]:
        rgb, depth_m = crop_resize(rgb, square, square), crop_resize(depth_m, square, square, nearest=True)
    return (cv2.resize(rgb, (image_size, image_size), interpolation=cv2.INTER_AREA),
            cv2.resize(np.nan_to_num(depth_m.astype(np.float32)), (image_size, image_size),
                       interpolation=cv2.INTER_NEAREST).astype(np.float16))


def baseline_images(frames: List[Dict], image_size: int) -> Dict[str, np.ndarray]:
    pairs = [baseline_image(f["rgb"], f["depth"], image_size) for f in frames]
    return {"rgb": np.stack([p[0] for p in pairs]), "depth": np.stack([p[1] for p in pairs])}
