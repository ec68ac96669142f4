"""The hand-eye calibration checked in the stand-in: a ChArUco plate on the Panda hand, the arm driven through
a set of poses, ``groot_perception.calibration`` solving ``T_base_camera``, compared with the simulator's truth.

The plate is fixed in front of the fingers, facing the agentview camera at the home pose; each pose moves the hand
by up to ~10 cm and tilts it by 10–25° about a random axis, so the board stays in view while the rotations span
the axes hand-eye needs.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import cv2
import numpy as np
from tqdm import tqdm

from groot_bridge.expert import rotation_to_axis_angle
from groot_bridge.sim import HAND_BODY, HandBoard, SimTask
from groot_perception.calibration import (BoardSpec, BoardView, HandEyeResult, check_intrinsics, find_board,
                                          pose_difference, solve_hand_eye)
from groot_common.camera import CameraIntrinsics
from groot_common.osc import OSC_OUTPUT_MAX
from groot_common.transforms import matrix_to_quaternion, rotation_about_axis

PIXELS_PER_SQUARE = 100
#: The plate's centre relative to the hand at the home pose (world axes: towards the camera, and below the hand).
PLATE_OFFSET = np.array([0.08, 0.0, -0.12])


@dataclass
class SimCalibration:
    result: HandEyeResult
    truth: np.ndarray                  # T_base_camera from the simulator
    error_mm: float
    error_deg: float
    intrinsics: dict                   # check_intrinsics against the simulator's camera matrix
    views_found: int
    poses: int


def hand_board(spec: BoardSpec, folder: Path, task: str = "lift") -> HandBoard:
    """The plate texture written into ``folder`` and its mounting, computed at the home pose."""
    import mujoco
    image = spec.image(PIXELS_PER_SQUARE)
    texture = Path(folder) / "charuco.png"
    cv2.imwrite(str(texture), image)
    probe = SimTask(task, render=False)
    try:
        probe.reset(0)
        m, d = probe.model._model, probe.sim.data
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)
        hand_p, hand_R = d.xpos[body].copy(), d.xmat[body].reshape(3, 3).copy()
        camera = d.cam_xpos[probe.camera_id].copy()
    finally:
        probe.close()
    centre = hand_p + PLATE_OFFSET
    normal = (camera - centre) / np.linalg.norm(camera - centre)      # the printed face looks at the camera
    x = np.cross([0.0, 0.0, 1.0], normal)
    x /= np.linalg.norm(x)
    R_world_plate = np.column_stack([x, np.cross(normal, x), normal])
    q = matrix_to_quaternion(hand_R.T @ R_world_plate)
    h, w = image.shape
    size = (w / PIXELS_PER_SQUARE * spec.square_m, h / PIXELS_PER_SQUARE * spec.square_m)
    return HandBoard(str(texture), size, tuple(float(v) for v in hand_R.T @ (centre - hand_p)),
                     (float(q[3]), float(q[0]), float(q[1]), float(q[2])))


def drive_to(sim: SimTask, position: np.ndarray, rotation: np.ndarray, steps: int = 40, settle: int = 4):
    """P-control of the OSC delta towards a pose (base frame), then a few still steps; the last observation."""
    obs = sim.last
    for _ in range(steps):
        ee = obs.ee_pose
        error_p = position - ee[:3, 3]
        error_r = rotation_to_axis_angle(rotation @ ee[:3, :3].T)
        if np.linalg.norm(error_p) < 0.002 and np.linalg.norm(error_r) < np.radians(0.5):
            break
        action = np.zeros(7)
        action[:3] = np.clip(error_p / OSC_OUTPUT_MAX[:3], -1, 1)
        action[3:6] = np.clip(error_r / OSC_OUTPUT_MAX[3:], -1, 1)
        action[6] = -1.0
        obs = sim.step(action)
    sim.set_camera_rendering(True)     # the picture is taken after the arm settled
    for _ in range(settle):
        obs = sim.step(np.r_[np.zeros(6), -1.0])
    sim.set_camera_rendering(False)
    return obs


#: A 4 x 5 board of 4 cm squares (16 x 20 cm): large in the image, so each view's tilt is well measured.
SIM_BOARD = BoardSpec(squares_x=4, squares_y=5, square_m=0.04, marker_m=0.03)


def simulate_hand_eye(poses: int = 20, seed: int = 0, spec: BoardSpec = SIM_BOARD, width: int = 1280,
                      height: int = 960, task: str = "lift", progress: bool = True,
                      views_out: Optional[List[BoardView]] = None) -> SimCalibration:
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as folder:
        sim = SimTask(task, width=width, height=height, hand_board=hand_board(spec, Path(folder), task))
        try:
            home = sim.reset(seed).ee_pose.copy()
            sim.set_camera_rendering(False)
            intrinsics = CameraIntrinsics(width, height, sim.intrinsics_matrix())
            ee_poses, views = [], []
            for _ in tqdm(range(poses), desc="poses", disable=not progress):
                position = home[:3, 3] + rng.uniform([-0.06, -0.10, -0.12], [0.08, 0.10, 0.02])
                axis = rng.normal(size=3)
                tilt = rotation_about_axis(axis / np.linalg.norm(axis), np.radians(rng.uniform(10, 25)))
                obs = drive_to(sim, position, tilt @ home[:3, :3])
                ee_poses.append(obs.ee_pose.copy())
                views.append(find_board(obs.rgb, intrinsics, spec))
            truth = sim.camera_pose_base()
        finally:
            sim.close()
    if views_out is not None:
        views_out.extend(views)
    result = solve_hand_eye(ee_poses, views, "eye_to_hand")
    error_mm, error_deg = pose_difference(result.transform, truth)
    return SimCalibration(result, truth, error_mm * 1e3, error_deg, check_intrinsics(views, intrinsics),
                          sum(v is not None for v in views), poses)
