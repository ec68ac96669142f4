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

#: Franka Panda, modified DH (Craig): a, d, alpha per joint 1..7, then the flange (d = 0.107 m).
DH_A = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0)
DH_D = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107)
DH_ALPHA = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0)
#: The hand is turned -45° about the flange's z; its fingertips' centre (the grip site) 0.0965 m out.
HAND_YAW = -np.pi / 4
FINGER_BASE_Z, FINGER_TIP_Z = 0.058, 0.105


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
    """Capsules of a Panda placed by its joint states; ``scale`` grows or shrinks every radius (fitting)."""

    def __init__(self, capsules: Sequence[Capsule] = PANDA_ARM, scale: float = 1.0) -> None:
        self.capsules = tuple(capsules)
        self.scale = float(scale)

    def segments(self, joints: Sequence[float], fingers: Sequence[float]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(starts (C, 3), ends (C, 3), radii (C,)) in the base frame, both fingers included."""
        frames = link_frames(joints)
        starts, ends, radii = [], [], []
        for c in self.capsules:
            pose = frames[c.frame]
            starts.append(pose[:3, :3] @ c.start + pose[:3, 3])
            ends.append(pose[:3, :3] @ c.end + pose[:3, 3])
            radii.append(c.radius * self.scale)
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

    def contains(self, points: np.ndarray, joints, fingers, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: which base-frame points lie within ``margin`` of the body."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        inside = np.zeros(len(points), bool)
        if not len(points):
            return inside
        starts, ends, radii = self.segments(joints, fingers)
        fingers_from = len(radii) - 2
        for c, (a, b, r) in enumerate(zip(starts, ends, radii)):
            reach = r + (margin if c < fingers_from else 0.0)   # a grasped object touches the fingers' inside
            # only the points in the capsule's bounding box need the distance to its segment
            box = np.all((points >= np.minimum(a, b) - reach) & (points <= np.maximum(a, b) + reach), axis=1)
            near = np.flatnonzero(box & ~inside)
            if not len(near):
                continue
            axis, p = b - a, points[near]
            t = np.clip((p - a) @ axis / max(float(axis @ axis), 1e-12), 0.0, 1.0)
            d = p - (a + t[:, None] * axis)
            inside[near[np.einsum("ij,ij->i", d, d) <= reach ** 2]] = True
        return inside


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
    boxes = [pixel_box(a, b, r + (margin if c < fingers_from else 0.0), camera_from_base, intrinsics)
             for c, (a, b, r) in enumerate(zip(starts, ends, radii))]
    mask = np.zeros((height, width), bool)
    if all(box is None for box in boxes):
        return mask
    # The capsules in the camera frame (a few points) rather than every pixel in the base frame; no depth: a
    # point no capsule reaches.
    starts = starts @ camera_from_base[:3, :3].T + camera_from_base[:3, 3]
    ends = ends @ camera_from_base[:3, :3].T + camera_from_base[:3, 3]
    z = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, np.float32(1e6))
    points = pixel_rays(intrinsics) * z[..., None]
    for c, (a, b, r, box) in enumerate(zip(starts, ends, radii, boxes)):
        if box is None:
            continue
        reach = r + (margin if c < fingers_from else 0.0)   # a grasped object touches the fingers' inside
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


_RAYS: dict = {}


def pixel_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame rays at unit depth (OpenCV optical axes), kept per camera model."""
    key = (intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    if key not in _RAYS:
        v, u = np.indices((intrinsics.height, intrinsics.width), dtype=np.float32)
        _RAYS.clear()   # one camera at a time in practice; never grows
        _RAYS[key] = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                               np.ones_like(u)], axis=-1).astype(np.float32)
    return _RAYS[key]


def pixel_box(a: np.ndarray, b: np.ndarray, reach: float, camera_from_base: np.ndarray,
              intrinsics: CameraIntrinsics):
    """(v0, v1, u0, u1): the image rows and columns a capsule can cover (its 3-D bounding box projected); None
    when it is behind the camera or outside the image. A box that reaches behind the camera: the whole image."""
    corners = np.array([[x, y, z] for x in (min(a[0], b[0]) - reach, max(a[0], b[0]) + reach)
                        for y in (min(a[1], b[1]) - reach, max(a[1], b[1]) + reach)
                        for z in (min(a[2], b[2]) - reach, max(a[2], b[2]) + reach)])
    camera = corners @ camera_from_base[:3, :3].T + camera_from_base[:3, 3]
    if np.all(camera[:, 2] <= 0):
        return None
    if np.any(camera[:, 2] <= 1e-3):
        return 0, intrinsics.height, 0, intrinsics.width
    u = intrinsics.fx * camera[:, 0] / camera[:, 2] + intrinsics.cx
    v = intrinsics.fy * camera[:, 1] / camera[:, 2] + intrinsics.cy
    u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, intrinsics.width)
    v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, intrinsics.height)
    return None if u0 >= u1 or v0 >= v1 else (v0, v1, u0, u1)


def capsules_in_camera(joints, fingers, T_base_camera: np.ndarray, body: PandaBody = PandaBody()) -> List[np.ndarray]:
    """The body's segment end points in the camera frame (for drawing)."""
    starts, ends, _ = body.segments(joints, fingers)
    T = np.linalg.inv(T_base_camera)
    return [np.stack([T[:3, :3] @ s + T[:3, 3], T[:3, :3] @ e + T[:3, 3]]) for s, e in zip(starts, ends)]
