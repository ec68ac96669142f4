"""Masks + depth → per-object point clouds in the robot base frame, and Point-MAE grouping (docs/perception.md).

The same functions serve the live ``pointcloud_node``, the bag → dataset conversion and the policy, so the
points a policy is trained on and the points it sees at run time come from one code path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
from groot_common.camera import CameraIntrinsics
from groot_common.config_files import read_yaml

POINTS_PER_OBJECT = 512
NUM_GROUPS = 10
GROUP_SIZE = 64


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned bounds in the robot base frame (metres): the crop, and the policy's normalization."""

    minimum: Tuple[float, float, float]
    maximum: Tuple[float, float, float]

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.minimum, float), np.asarray(self.maximum, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(hi > lo):
            raise ValueError(f"workspace bounds: expected 3 finite minima below 3 maxima, got {self.minimum} "
                             f"and {self.maximum}")

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.all((points >= np.asarray(self.minimum)) & (points <= np.asarray(self.maximum)), axis=-1)

    def normalize(self, points: np.ndarray) -> np.ndarray:
        """Base-frame metres → [0, 1] per axis inside the workspace (the authors' min-max normalization)."""
        lo, hi = np.asarray(self.minimum, np.float32), np.asarray(self.maximum, np.float32)
        return (np.asarray(points, np.float32) - lo) / (hi - lo)


def default_workspace_path() -> Path:
    """The project's ``config/workspace.yaml`` as shipped inside this package."""
    from importlib import resources
    return Path(str(resources.files("groot_perception").joinpath("data", "workspace.yaml")))


def load_workspace(path: Optional[Path] = None) -> Workspace:
    """``config/workspace.yaml``: ``workspace: {min: [x, y, z], max: [x, y, z]}`` (base frame, metres)."""
    path = default_workspace_path() if path is None else path
    document = read_yaml(path, "workspace file")
    try:
        bounds = document["workspace"]
        return Workspace(tuple(bounds["min"]), tuple(bounds["max"]))
    except (KeyError, TypeError) as error:
        raise ValueError(f"workspace file {path}: expected 'workspace: {{min: [x, y, z], max: [x, y, z]}}' "
                         f"({error})") from None


def backproject(depth_m: np.ndarray, intrinsics: CameraIntrinsics, pixels: Optional[np.ndarray] = None
                ) -> np.ndarray:
    """Camera-frame points (OpenCV optical axes) of the pixels ``(v, u)`` (all pixels when ``None``)."""
    if depth_m.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth image {depth_m.shape[1]}x{depth_m.shape[0]} does not match the camera intrinsics "
                         f"{intrinsics.width}x{intrinsics.height}")
    if pixels is None:
        v, u = np.indices(depth_m.shape)
        v, u = v.reshape(-1), u.reshape(-1)
    else:
        v, u = pixels
    z = depth_m[v, u].astype(np.float32)
    x = (u.astype(np.float32) - np.float32(intrinsics.cx)) * z / np.float32(intrinsics.fx)
    y = (v.astype(np.float32) - np.float32(intrinsics.cy)) * z / np.float32(intrinsics.fy)
    return np.stack([x, y, z], axis=-1)


_RAYS: Dict[Tuple, np.ndarray] = {}


def pixel_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) float32 camera-frame rays at unit depth (OpenCV optical axes): ``rays * depth[..., None]`` is
    :func:`backproject` of every pixel. Kept (read-only) for the newest camera model."""
    key = (intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    if key not in _RAYS:
        v, u = np.indices((intrinsics.height, intrinsics.width))
        rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                         np.ones((intrinsics.height, intrinsics.width))], -1).astype(np.float32)
        rays.flags.writeable = False
        _RAYS.clear()   # one camera at a time in practice; never grows
        _RAYS[key] = rays
    return _RAYS[key]


@dataclass
class ObjectCloudState:
    """Per-stream memory: the previous points of each object (reused when its mask is empty)."""

    previous: Dict[int, np.ndarray] = field(default_factory=dict)
    reused: Dict[int, int] = field(default_factory=dict)   # frames each object's points were reused


def frame_rng(seed: int, stamp_ns: int) -> np.random.Generator:
    """The subsampling generator of one frame: drawn from ``seed`` and the frame's stamp, so a frame gets the same
    points whether or not another frame was processed before it (a re-sent or dropped frame shifts nothing)."""
    if stamp_ns < 0:
        raise ValueError(f"frame stamp {stamp_ns} ns: expected a non-negative stamp")
    return np.random.default_rng([int(seed), int(stamp_ns)])


def resample(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Exactly ``count`` points: a random subset, or all points plus random duplicates when fewer."""
    n = len(points)
    if n >= count:
        return points[rng.choice(n, count, replace=False)]
    return np.concatenate([points, points[rng.integers(0, n, count - n)]])


#: The share of a depth image's pixels that must be valid for the frame to give points at all (a RealSense has
#: holes at edges and on dark or shiny surfaces, but not over most of the image).
MIN_VALID_DEPTH = 0.2


def object_points(depth_m: np.ndarray, masks: np.ndarray, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
                  object_ids: Sequence[int], *, points_per_object: int = POINTS_PER_OBJECT,
                  workspace: Optional[Workspace] = None, state: Optional[ObjectCloudState] = None,
                  rng: Optional[np.random.Generator] = None) -> np.ndarray:
    """(K, points_per_object, 3) float32 base-frame points, one row per id in ``object_ids``.

    Pixels with invalid depth (NaN, ≤ 0) are dropped, then points outside ``workspace``; ids not in
    ``object_ids`` (the robot, by convention the last annotated id) are ignored. An object whose mask is empty
    (hidden behind the gripper) reuses its previous points from ``state`` (counted); with no previous points it is
    an error. Invalid depth is an error, never a reuse: a frame with less than ``MIN_VALID_DEPTH`` of its pixels
    valid, or an object whose mask pixels all lack depth, gives no points (the policy's watchdog then stops the
    arm), not the previous points under a new stamp.
    """
    if masks.shape != depth_m.shape:
        raise ValueError(f"mask {masks.shape[1]}x{masks.shape[0]} and depth {depth_m.shape[1]}x{depth_m.shape[0]}: "
                         f"expected the same size")
    rng = rng if rng is not None else np.random.default_rng()
    state = state if state is not None else ObjectCloudState()
    rotation = np.asarray(T_base_camera[:3, :3], np.float32)
    translation = np.asarray(T_base_camera[:3, 3], np.float32)
    valid_depth = np.isfinite(depth_m) & (depth_m > 0)
    share = float(valid_depth.mean()) if valid_depth.size else 0.0
    if share < MIN_VALID_DEPTH:
        raise ValueError(f"depth: {100 * share:.0f} % of its pixels valid (NaN, inf or 0 elsewhere), expected at "
                         f"least {100 * MIN_VALID_DEPTH:.0f} %: no points for this frame")
    out = np.empty((len(object_ids), points_per_object, 3), np.float32)
    for row, object_id in enumerate(object_ids):
        in_mask = masks == object_id
        pixels = np.nonzero(in_mask & valid_depth)
        if not len(pixels[0]) and in_mask.any():
            raise ValueError(f"object {object_id}: none of its {int(in_mask.sum())} mask pixels has valid depth: no "
                             "points for this frame")
        points = backproject(depth_m, intrinsics, pixels) @ rotation.T + translation if len(pixels[0]) else None
        if points is not None and workspace is not None:
            points = points[workspace.contains(points)]
        if points is None or len(points) == 0:
            if object_id not in state.previous:
                raise ValueError(f"object {object_id}: no valid points in this frame and none before it (is the "
                                 f"object visible, and its depth valid, in the first frame?)")
            out[row] = state.previous[object_id]
            state.reused[object_id] = state.reused.get(object_id, 0) + 1
            continue
        out[row] = resample(points, points_per_object, rng)
        state.previous[object_id] = out[row].copy()
    return out


def extent_centre(points: np.ndarray, trim_percent: float = 2.0) -> np.ndarray:
    """An object's centre from its visible surface: the midpoint of its (trimmed) extent along each base axis.

    The points' mean sits towards the camera (only the near faces are seen) by up to half the object's size; the
    extent does not: an upright object's top face spans its footprint and its sides reach down to the table, so
    the midpoint of the per-axis extent is the centre. ``trim_percent`` of the points at each end are ignored
    (stray edge pixels). ``points`` (..., N, 3) → (..., 3).
    """
    p = np.asarray(points, np.float64)
    if p.ndim < 2 or p.shape[-1] != 3 or p.shape[-2] == 0:
        raise ValueError(f"extent centre: points of shape {p.shape}, expected (..., N, 3) with N ≥ 1")
    if not 0.0 <= trim_percent < 50.0:
        raise ValueError(f"extent centre: trim_percent {trim_percent}, expected 0 ≤ trim < 50")
    low, high = np.percentile(p, [trim_percent, 100.0 - trim_percent], axis=-2)
    return ((low + high) / 2).astype(np.float32)


def farthest_point_sample(points: np.ndarray, count: int) -> np.ndarray:
    """Indices (B, count) of farthest-point samples of (B, N, 3) points, starting at index 0 (as pointnet2)."""
    batch, n, _ = points.shape
    if count > n:
        raise ValueError(f"farthest point sampling: {count} centres from {n} points")
    chosen = np.zeros((batch, count), np.int64)
    distance = np.full((batch, n), np.inf, np.float32)
    rows = np.arange(batch)
    for i in range(1, count):
        last = points[rows, chosen[:, i - 1]]
        np.minimum(distance, squared_distances(last[:, None, :], points)[:, 0], out=distance)
        chosen[:, i] = np.argmax(distance, axis=1)
    return chosen


def squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B, M, N) squared distances between (B, M, 3) and (B, N, 3) points: the same numbers as
    ``((a[:, :, None] - b[:, None]) ** 2).sum(-1)``, summed coordinate by coordinate in that order, ~10x faster
    (no (B, M, N, 3) temporary; the policy groups every frame inside its tick)."""
    total = (a[:, :, None, 0] - b[:, None, :, 0]) ** 2
    total += (a[:, :, None, 1] - b[:, None, :, 1]) ** 2
    total += (a[:, :, None, 2] - b[:, None, :, 2]) ** 2
    return total


def group_points(points: np.ndarray, num_groups: int = NUM_GROUPS, group_size: int = GROUP_SIZE
                 ) -> Tuple[np.ndarray, np.ndarray]:
    """Point-MAE grouping of (..., N, 3) points: centres (..., G, 3) by FPS and neighbourhoods
    (..., G, group_size, 3) of the kNN of each centre, centred on it."""
    p = np.asarray(points, np.float32)
    lead, (n, _) = p.shape[:-2], p.shape[-2:]
    if group_size > n:
        raise ValueError(f"grouping: {group_size} neighbours from {n} points")
    flat = p.reshape(-1, n, 3)
    rows = np.arange(flat.shape[0])[:, None]
    centres = flat[rows, farthest_point_sample(flat, num_groups)]                      # (B, G, 3)
    d2 = squared_distances(centres, flat)                                              # (B, G, N)
    nearest = np.argpartition(d2, group_size - 1, axis=-1)[..., :group_size]           # (B, G, k) unordered
    order = np.take_along_axis(d2, nearest, axis=-1).argsort(axis=-1)
    nearest = np.take_along_axis(nearest, order, axis=-1)                               # nearest first
    neighbourhoods = flat[rows[:, :, None], nearest] - centres[:, :, None, :]
    return (centres.reshape(*lead, num_groups, 3),
            neighbourhoods.reshape(*lead, num_groups, group_size, 3))
