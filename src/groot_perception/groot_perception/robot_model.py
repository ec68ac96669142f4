"""The robot's own body from its joint states: which pixels of a depth frame are the arm (no ROS).

A tracker that tells objects apart by appearance alone can take a silver arm for a silver moka pot; the arm
never needs to be recognised, because its pose is known. :class:`PandaBody` places a Franka Panda's links with
forward kinematics (Franka's published modified Denavit-Hartenberg parameters) as capsules — segments with a
radius, fitted against the stand-ins' own robot masks (docs/perception.md) — and
:func:`robot_mask` marks every depth pixel whose 3-D point lies inside one of them. The grasped object touches
the fingers, so the fingers' capsules are thin and the margin small: an object pixel taken for the arm costs a
policy more than an arm pixel left to the tracker.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence, Tuple

import numpy as np

from groot_common.camera import CameraIntrinsics
from groot_perception.pointcloud import pixel_rays

#: Franka Panda, modified DH (Craig): a, d, alpha per joint 1..7, then the flange (d = 0.107 m).
DH_A = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0)
DH_D = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107)
DH_ALPHA = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0)
#: The hand is turned -45° about the flange's z; its fingertips' centre (the grip site) 0.0965 m out.
HAND_YAW = -np.pi / 4
FINGER_BASE_Z, FINGER_TIP_Z = 0.058, 0.105
GRIP_SITE_Z = 0.0965
#: The fingers' full opening (both finger joints together, 0.04 m each).
FINGERS_OPEN_M = 0.08


def dh_transform(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca],
                     [0.0, 0.0, 0.0, 1.0]])


def link_frames(joints: Sequence[float]) -> np.ndarray:
    """(10, 4, 4) base-frame poses: the base, links 1..7, the flange, the hand (flange turned by HAND_YAW)."""
    joints = np.asarray(joints, np.float64)
    if joints.shape != (7,) or not np.all(np.isfinite(joints)):
        raise ValueError(f"robot joints {joints.tolist()}: expected 7 finite arm joint angles (rad)")
    frames = [np.eye(4)]
    for i in range(8):
        frames.append(frames[-1] @ dh_transform(DH_A[i], DH_D[i], DH_ALPHA[i], joints[i] if i < 7 else 0.0))
    hand = np.eye(4)
    hand[:2, :2] = [[np.cos(HAND_YAW), -np.sin(HAND_YAW)], [np.sin(HAND_YAW), np.cos(HAND_YAW)]]
    frames.append(frames[-1] @ hand)
    return np.stack(frames)


@dataclass(frozen=True)
class Gripper:
    """Where the hand grips and how far open it is: what a tracker needs to follow an object it carries."""
    position: np.ndarray   # (3,) the grip site (between the fingertips) in the camera frame, m
    opening_m: float       # both fingers' joint positions together, m (FINGERS_OPEN_M: fully open)

    @property
    def closed(self) -> bool:
        """Closed on something or on nothing: below 90 % of the full opening."""
        return self.opening_m < 0.9 * FINGERS_OPEN_M


def gripper_in_camera(T_base_camera: np.ndarray, joints, fingers) -> Gripper:
    """The grip site in the camera frame (forward kinematics and the extrinsics) and the fingers' opening."""
    fingers = np.asarray(fingers, np.float64)
    if fingers.shape != (2,) or not np.all(np.isfinite(fingers)):
        raise ValueError(f"robot fingers {fingers.tolist()}: expected 2 finite finger joint positions (m)")
    site = link_frames(joints)[9] @ np.array([0.0, 0.0, GRIP_SITE_Z, 1.0])
    T = np.asarray(T_base_camera, np.float64)
    position = T[:3, :3].T @ (site[:3] - T[:3, 3])
    return Gripper(position.astype(np.float32), float(np.abs(fingers).sum()))


@dataclass(frozen=True)
class Capsule:
    frame: int                          # index into link_frames
    start: Tuple[float, float, float]   # in that frame, m
    end: Tuple[float, float, float]
    radius: float                       # m


#: The arm as capsules in its link frames (frame k is the pose after joint k; 8 the flange, 9 the hand): the base
#: and shoulder column, the upper arm, the elbow, the forearm, the wrist, the hand. Radii fitted on the stand-ins'
#: robot masks (docs/perception.md).
PANDA_ARM: Tuple[Capsule, ...] = (
    Capsule(0, (-0.05, 0.0, -0.6), (-0.05, 0.0, -0.02), 0.17),  # the mount the base stands on
    Capsule(0, (0.0, 0.0, 0.03), (0.0, 0.0, 0.333), 0.075),     # base and link 1
    Capsule(2, (0.0, 0.0, -0.06), (0.0, 0.0, 0.06), 0.07),      # shoulder housing (joint 2's axis)
    Capsule(2, (0.0, 0.0, 0.0), (0.0, -0.316, 0.0), 0.065),     # upper arm, joint 2 to joint 3
    Capsule(4, (0.0, 0.0, -0.06), (0.0, 0.0, 0.06), 0.065),     # elbow housing (joint 4's axis)
    Capsule(3, (0.0, 0.0, 0.0), (0.0825, 0.0, 0.0), 0.065),     # elbow offset
    Capsule(4, (0.0, 0.0, 0.0), (-0.0825, 0.384, 0.0), 0.06),   # forearm, joint 4 to joint 5
    Capsule(5, (0.0, 0.0, -0.06), (0.0, 0.0, 0.0), 0.06),       # wrist column below joint 5
    Capsule(5, (-0.02, 0.08, -0.19), (-0.02, 0.08, -0.03), 0.045),   # the forearm's lower half, beside it
    Capsule(6, (0.0, 0.0, -0.05), (0.0, 0.0, 0.05), 0.06),      # wrist housing (joint 6's axis)
    Capsule(6, (0.0, 0.0, 0.0), (0.088, 0.0, 0.0), 0.055),      # wrist offset to joint 7
    Capsule(7, (0.0, 0.0, -0.03), (0.0, 0.0, 0.107), 0.05),     # link 7 to the flange
    Capsule(7, (0.02, -0.13, -0.015), (0.02, -0.05, -0.015), 0.04),  # joint 6's housing seen from link 7
    Capsule(8, (0.0, 0.0, -0.03), (0.06, 0.05, -0.03), 0.035),  # link 7's side bump at the flange
    Capsule(9, (0.0, -0.085, 0.035), (0.0, 0.085, 0.035), 0.035),   # the hand, across the fingers' travel
)
FINGER_RADIUS = 0.012
#: Capsules at least this thick are tested on every second pixel (the arm's links); thinner ones on every pixel.
COARSE_RADIUS = 0.045


class PandaBody:
    """Capsules of a Panda placed by its joint states."""

    def __init__(self, capsules: Sequence[Capsule] = PANDA_ARM) -> None:
        self.capsules = tuple(capsules)

    def segments(self, joints: Sequence[float], fingers: Sequence[float]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(starts (C, 3), ends (C, 3), radii (C,)) in the base frame, both fingers included."""
        frames = link_frames(joints)
        starts, ends, radii = [], [], []
        for c in self.capsules:
            pose = frames[c.frame]
            starts.append(pose[:3, :3] @ c.start + pose[:3, 3])
            ends.append(pose[:3, :3] @ c.end + pose[:3, 3])
            radii.append(c.radius)
        hand = frames[9]
        fingers = np.asarray(fingers, np.float64)
        if fingers.shape != (2,) or not np.all(np.isfinite(fingers)):
            raise ValueError(f"robot fingers {fingers.tolist()}: expected 2 finite finger joint positions (m)")
        for side, offset in ((1.0, abs(fingers[0])), (-1.0, abs(fingers[1]))):
            y = side * (offset + FINGER_RADIUS)
            starts.append(hand[:3, :3] @ (0.0, y, FINGER_BASE_Z) + hand[:3, 3])
            ends.append(hand[:3, :3] @ (0.0, y, FINGER_TIP_Z) + hand[:3, 3])
            radii.append(FINGER_RADIUS)
        return np.asarray(starts), np.asarray(ends), np.asarray(radii)


def robot_mask(depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray, joints, fingers, *,
               body: PandaBody = PandaBody(), margin: float = 0.01) -> np.ndarray:
    """(H, W) bool: the pixels whose depth puts them inside the robot's body, within ``margin`` of the arm (the
    fingers: no margin; no depth: never). Each capsule tests only the pixels of its image bounding box."""
    depth_m = np.asarray(depth_m, np.float32)
    height, width = depth_m.shape
    if (width, height) != (intrinsics.width, intrinsics.height):
        raise ValueError(f"depth image {width}x{height} does not match the camera intrinsics "
                         f"{intrinsics.width}x{intrinsics.height}")
    camera_from_base = np.eye(4)   # the inverse of a rigid transform
    camera_from_base[:3, :3] = T_base_camera[:3, :3].T
    camera_from_base[:3, 3] = -T_base_camera[:3, :3].T @ T_base_camera[:3, 3]
    starts, ends, radii = body.segments(joints, fingers)
    fingers_from = len(radii) - 2
    reaches = radii + np.where(np.arange(len(radii)) < fingers_from, margin, 0.0)   # fingers: no margin
    # The capsules in the camera frame (a few points) rather than every pixel in the base frame; no depth: a
    # point no capsule reaches.
    starts = starts @ camera_from_base[:3, :3].T + camera_from_base[:3, 3]
    ends = ends @ camera_from_base[:3, :3].T + camera_from_base[:3, 3]
    boxes = pixel_boxes(starts, ends, reaches, intrinsics)
    mask = np.zeros((height, width), bool)
    if all(box is None for box in boxes):
        return mask
    z = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, np.float32(1e6))
    points = pixel_rays(intrinsics) * z[..., None]
    for c, (a, b, r, box) in enumerate(zip(starts, ends, radii, boxes)):
        if box is None:
            continue
        reach = reaches[c]
        v0, v1, u0, u1 = box
        step = 2 if r >= COARSE_RADIUS else 1   # a thick link's edge: 2 px blocks; the hand and fingers exact
        p = points[v0:v1:step, u0:u1:step] - a.astype(np.float32)
        axis = (b - a).astype(np.float32)
        s = np.clip(p @ (axis / max(float(axis @ axis), 1e-12)), 0.0, 1.0)
        d = p - s[..., None] * axis
        inside = np.einsum("ijk,ijk->ij", d, d) <= reach ** 2
        if step > 1:
            inside = np.repeat(np.repeat(inside, step, axis=0), step, axis=1)[:v1 - v0, :u1 - u0]
        mask[v0:v1, u0:u1] |= inside
    return mask


def pixel_boxes(starts: np.ndarray, ends: np.ndarray, reaches: np.ndarray, intrinsics: CameraIntrinsics) -> List:
    """Per capsule (camera frame), (v0, v1, u0, u1): the image rows and columns it can cover — its end points'
    projections widened by its radius at its nearest depth, times (1 + the widest ray slope) for the off-axis
    stretch — or None when it is behind the camera or outside the image; one reaching behind the camera: the whole
    image."""
    near = np.minimum(starts[:, 2], ends[:, 2]) - reaches
    far = np.maximum(starts[:, 2], ends[:, 2]) + reaches
    safe = np.maximum(near, 1e-3)
    ends_z = np.maximum(np.stack([starts[:, 2], ends[:, 2]], 1), 1e-3)
    u = intrinsics.fx * np.stack([starts[:, 0], ends[:, 0]], 1) / ends_z + intrinsics.cx
    v = intrinsics.fy * np.stack([starts[:, 1], ends[:, 1]], 1) / ends_z + intrinsics.cy
    slope = np.max(np.abs(np.stack([starts[:, :2] / ends_z[:, :1], ends[:, :2] / ends_z[:, 1:]], 1)), axis=(1, 2))
    ru = intrinsics.fx * reaches * (1.0 + slope) / safe
    rv = intrinsics.fy * reaches * (1.0 + slope) / safe
    boxes = []
    for c in range(len(reaches)):
        if far[c] <= 0:
            boxes.append(None)
            continue
        if near[c] <= 1e-3:
            boxes.append((0, intrinsics.height, 0, intrinsics.width))
            continue
        u0 = max(int(np.floor(u[c].min() - ru[c])), 0)
        u1 = min(int(np.ceil(u[c].max() + ru[c])) + 1, intrinsics.width)
        v0 = max(int(np.floor(v[c].min() - rv[c])), 0)
        v1 = min(int(np.ceil(v[c].max() + rv[c])) + 1, intrinsics.height)
        boxes.append(None if u0 >= u1 or v0 >= v1 else (v0, v1, u0, u1))
    return boxes
