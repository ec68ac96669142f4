"""``tabletop``: the weight-free default VOS for RGB-D tabletop scenes (colour + depth + motion).

At reset the table plane is fitted to the depth of the annotated frame's background (RANSAC), and a
chromaticity histogram (Lab a, b) is learned per annotated id, plus one for the unannotated clutter standing on
the table (distractors) and one for the table itself. Each step:

1. **Depth**: pixels standing above the table plane whose foot on the plane lies on the table seen at reset
   (an occupancy grid in plane coordinates) are foreground; everything else is background. Lighting and texture
   changes of the background cannot leak in.
2. **Colour**: each foreground pixel is given to the class (object k, the robot, clutter) whose histogram
   explains it best, weighted by
3. **Motion**: a 3-D Gaussian around each object's predicted position (last centroid + damped velocity).
   Pixels of object k are kept only within a gate around the prediction, as connected parts near it.
   The arm keeps what its colour wins only near where it was the frame before or joined to such a part (it
   is one body), so a can's silver rim or white label away from the gripper does not go to it. And inside a visible
   object's own extent (its reset size about its predicted position) even a weak match of its colour
   (OWN_COLOUR_RATIO of the arm's likelihood) beats the arm's: the shaded side and rim of a can held between
   the fingers.
4. **Rim**: each object's region grows 2 px into unclaimed foreground of continuous depth and takes what it
   encloses, because the shaded rim and pale label of a small object lose the colour vote.
5. **Carried**: told where the gripper is (``gripper``: the grip site from the joint states and the extrinsics,
   :func:`groot_perception.robot_model.gripper_in_camera`), an object that moves with the closed gripper — or is
   lost next to it while it is closed — is *carried*: its prediction moves as the gripper does, visible or hidden,
   and while hidden it is searched for only about there (a carried pan is in the hand, not a dark bowl across the
   table). Opening the fingers, or the object seen away from the hand, ends it.

An object with too few pixels is *hidden* (held by the gripper, behind the arm): its prediction stays put and the
gate widens every frame until, when it reappears, its colour is found again anywhere on the table. Memory is
the histograms and a few vectors per object: bounded for any episode length.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

import cv2
import numpy as np

from groot_common.camera import CameraIntrinsics
from groot_perception.vos.protocol import VosNotPrimedError, check_reset_inputs
from groot_perception.pointcloud import pixel_rays
from groot_common.messages import depth_to_metres

BINS = 32                     # per chroma axis
L_BINS = 4                    # coarse lightness: tells a dark face of a coloured object from the black arm
ABOVE_TABLE_M = 0.003         # foreground threshold over the fitted plane
TABLE_SIGMA_M = 0.004         # the table class only explains pixels this close to the plane
MAX_HEIGHT_M = 0.6
SUPPORT_RADIUS_M = 0.25
GRID_CELL_M = 0.01            # table extent grid
TABLE_MARGIN_M = 0.03       # background within this distance of the objects holds the supporting plane
GATE_M = 0.06                 # motion gate radius around a visible object's prediction
GATE_GROWTH_M = 0.02          # per frame while hidden
GATE_MAX_M = 0.15
PRIOR_EXTENT_SHARE = 1.3      # a large object's position prior spreads over this share of its extent (the pan, the stove)
REFIND_FRACTION = 0.03        # a hidden object is found again by a part of at least this share of its reset size
HIDDEN_FRACTION = 0.15        # below this fraction of its reset pixel count an object is hidden
VELOCITY_DAMPING = 0.5
OPEN_MIN_PIXELS = 150
GROW_PIXELS = 2               # an object's region grows this far into unclaimed foreground of continuous depth
GROW_DEPTH_M = 0.01           # ... whose depth is within this of the neighbouring object pixel
FILL_HOLES = True             # ... and takes the unclaimed foreground it encloses (a can's pale label)
ROBOT_GATE_PX = 15            # the arm claims pixels only this near (image) to where it was the frame before
ROBOT_LOST_FRACTION = 0.1     # ... unless it shows less than this share of its reset size (found again anywhere)
ROBOT_MODEL_GATE_PX = 3       # told the arm's pixels: it claims only pixels this near them (the model's edge error)
OWN_COLOUR_RATIO = 0.25       # inside a visible object's extent its colour wins over the arm's at this likelihood ratio
UNIFORM_COLOUR = 1.0 / (L_BINS * BINS * BINS)   # a colour histogram's value no better than any colour's
EXTENT_PERCENTILE = 95        # an object's extent: this percentile of its reset points' distance to their centroid
VISIBLE_GATE_M = 0.02         # a visible object keeps the surfaces that lie within its extent + this
SURFACE_PERCENTILE = 90       # ... this share of their points (a look-alike's side face beside it reaches farther)
SIZE_TOLERANCE = 0.15         # a candidate's height over the table vs the object's: relative spread of the size score
AMBIGUOUS_MARGIN = 0.25       # a search whose runner-up scores within this share of the winner is not sure
COLOUR_MATCH = 0.8            # a lost object is found again only in colours this close (Bhattacharyya, relative
                              # to its first find's): a look-alike 20 ΔE off scores 0.4-0.7 of it, itself 0.95-1
CARRY_REACH_M = 0.04          # carried: the closed grip site within the object's extent + this of its centroid ...
FOLLOW_MIN_M = 0.005          # ... and, visible, moved with a gripper that moved at least this far in the frame:
FOLLOW_TOLERANCE_M = 0.01     # its displacement within this (+ half the gripper's) of the gripper's


def lab_chroma_index(rgb: np.ndarray) -> np.ndarray:
    """Flat histogram bin of each pixel's (coarse L, a, b): mostly chroma, so lighting changes matter little."""
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)
    lightness = lab[..., 0].astype(np.int32) * L_BINS // 256
    a = lab[..., 1].astype(np.int32) * BINS // 256
    b = lab[..., 2].astype(np.int32) * BINS // 256
    return (lightness * BINS + a) * BINS + b


def histogram(indices: np.ndarray) -> np.ndarray:
    counts = np.bincount(indices, minlength=L_BINS * BINS * BINS).astype(np.float32).reshape(L_BINS, BINS, BINS)
    counts = np.stack([cv2.GaussianBlur(c, (3, 3), 0.8) for c in counts])  # neighbouring chroma bins share
    counts = counts + 0.5 * (np.roll(counts, 1, 0) + np.roll(counts, -1, 0))  # ... and neighbouring lightness
    total = counts.sum()
    return ((counts / total) if total else counts).reshape(-1) + 1e-5


def fit_plane(points: np.ndarray, rng: np.random.Generator, iterations: int = 200, tolerance: float = 0.004,
              up: Optional[np.ndarray] = None, max_tilt_deg: float = 30.0):
    """RANSAC plane (unit normal n, offset d with n·p + d = 0) of (N, 3) points, normal towards the camera.
    ``up``: when known (the base frame's z in camera coordinates), planes tilted more than ``max_tilt_deg`` from
    it (a wall, the robot's side) are not candidates."""
    best, best_count = None, -1
    min_alignment = np.cos(np.radians(max_tilt_deg))
    triples = rng.integers(0, len(points), (iterations, 3))  # a repeated index gives a degenerate triple: skipped
    for triple in triples:
        sample = points[triple]
        normal = np.cross(sample[1] - sample[0], sample[2] - sample[0])
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            continue
        normal /= norm
        if up is not None and abs(normal @ up) < min_alignment:
            continue
        offset = -normal @ sample[0]
        count = int((np.abs(points @ normal + offset) < tolerance).sum())
        if count > best_count:
            best, best_count = (normal, offset), count
    if best is None:
        raise ValueError("table plane: no plane found in the depth" + (" within "
                         f"{max_tilt_deg:.0f}° of the base frame's up axis" if up is not None else ""))
    normal, offset = best
    inliers = points[np.abs(points @ normal + offset) < tolerance]
    centre = inliers.mean(0)
    normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]   # least-squares refit on the inliers
    offset = -normal @ centre
    if offset < 0:  # the camera (origin) must be on the positive side: heights above the table are positive
        normal, offset = -normal, -offset
    return normal.astype(np.float32), np.float32(offset)


@dataclass
class TableExtent:
    """The table as an occupancy grid in plane coordinates (1 cm cells), holes filled and grown by a margin: a
    point is over the table when its foot on the plane falls in it — wherever it shows in the image, so an object
    lifted in front of the wall still counts."""

    e1: np.ndarray
    e2: np.ndarray
    origin: np.ndarray
    grid: np.ndarray

    @classmethod
    def from_points(cls, normal: np.ndarray, table_points: np.ndarray) -> "TableExtent":
        helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(normal, helper).astype(np.float32)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(normal, e1).astype(np.float32)
        uv = np.stack([table_points @ e1, table_points @ e2], -1)
        origin = uv.min(0) - TABLE_MARGIN_M
        size = np.ceil((uv.max(0) + TABLE_MARGIN_M - origin) / GRID_CELL_M).astype(int) + 1
        grid = np.zeros((size[1], size[0]), np.uint8)
        cells = ((uv - origin) / GRID_CELL_M).astype(int)
        grid[cells[:, 1], cells[:, 0]] = 1
        margin = int(round(TABLE_MARGIN_M / GRID_CELL_M)) * 2 + 1
        grid = cv2.morphologyEx(grid, cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8))
        contours, _ = cv2.findContours(grid, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(grid, contours, -1, 1, thickness=-1)
        return cls(e1, e2, origin, cv2.dilate(grid, np.ones((margin, margin), np.uint8)) > 0)

    def plane_coordinates(self, points: np.ndarray) -> np.ndarray:
        return np.stack([points @ self.e1, points @ self.e2], -1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        cells = ((self.plane_coordinates(points) - self.origin) / GRID_CELL_M).astype(int)
        h, w = self.grid.shape
        inside = (cells[..., 0] >= 0) & (cells[..., 0] < w) & (cells[..., 1] >= 0) & (cells[..., 1] < h)
        out = np.zeros(points.shape[:-1], bool)
        out[inside] = self.grid[cells[..., 1][inside], cells[..., 0][inside]]
        return out

    def moved(self, R: np.ndarray, t: np.ndarray) -> "TableExtent":
        """The same extent seen from a camera moved by (R, t) (a point in the new frame → the old one)."""
        origin = (self.origin - np.array([t @ self.e1, t @ self.e2])).astype(self.origin.dtype)
        return TableExtent((R.T @ self.e1).astype(np.float32), (R.T @ self.e2).astype(np.float32), origin, self.grid)


def depth_continuity(depth_m: np.ndarray):
    """[((dy, dx), mask)] for the 8 neighbour offsets: where a pixel's depth is within GROW_DEPTH_M of its
    neighbour's at (dy, dx) (invalid depth continues nothing valid). Computed once per frame, shared by every
    object's rim step."""
    h, w = depth_m.shape
    depth = np.pad(np.where(np.isfinite(depth_m), depth_m, -1.0), 1, constant_values=-1.0)
    centre = depth[1:-1, 1:-1]
    return [((dy, dx), np.abs(centre - depth[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]) < GROW_DEPTH_M)
            for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def with_surface_edges(chosen: np.ndarray, region: np.ndarray, surface_edge: np.ndarray) -> np.ndarray:
    """``chosen`` surfaces plus the pixels of ``region`` on a depth jump next to them (cut away to part the
    surfaces; they belong to the ones they border)."""
    grown = cv2.dilate(chosen.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return chosen | (grown & (region > 0) & surface_edge)


@dataclass
class TrackedObject:
    object_id: int
    histogram: np.ndarray
    reset_pixels: int
    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    hidden_frames: int = 0
    radius: float = 0.0           # m: its extent about its centroid at reset (0 = unknown)
    top: float = 0.0              # m: its height over the table at reset (EXTENT_PERCENTILE of its points')
    search_margin: Optional[float] = None   # how clearly the last search found it (1 - runner-up / winner)
    colour_match: float = 0.0     # its colours' Bhattacharyya coefficient when first found in this episode
    carried: bool = False         # moves with the gripper (told where the gripper is)


class TabletopVos:
    name = "tabletop"

    def __init__(self, robot_id: Optional[int] = None, seed: int = 0) -> None:
        """``robot_id``: the annotation id of the robot (tracked as a class, never as an object); by the
        annotation convention the last id. ``None`` = the last id of the reset mask when there are several."""
        self.robot_id_setting = robot_id
        self.rng = np.random.default_rng(seed)
        self.objects: List[TrackedObject] = []
        self.primed = False

    # --- reset ---------------------------------------------------------------------------------------
    def reset(self, frame: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, *,
              intrinsics: Optional[CameraIntrinsics] = None) -> None:
        ids = check_reset_inputs(frame, depth_m, mask)
        if intrinsics is None:
            raise ValueError("tabletop VOS: reset needs the camera intrinsics (depth is back-projected)")
        if (intrinsics.width, intrinsics.height) != (frame.shape[1], frame.shape[0]):
            raise ValueError(f"tabletop VOS: intrinsics {intrinsics.width}x{intrinsics.height} do not match the "
                             f"{frame.shape[1]}x{frame.shape[0]} frame")
        self.intrinsics = intrinsics
        self._rays = pixel_rays(intrinsics)
        self.robot_id = self.robot_id_setting if self.robot_id_setting is not None else (
            ids[-1] if len(ids) > 1 else None)
        points, valid = self._points(depth_m)
        background = valid & (mask == 0)
        # The supporting surface is the background near the objects (not the room's floor or a far wall).
        centroids = [points[(mask == i) & valid].mean(0) for i in ids if i != self.robot_id and
                     np.any((mask == i) & valid)]
        if centroids:
            near = np.min([np.linalg.norm(points - c, axis=-1) for c in centroids], axis=0) < SUPPORT_RADIUS_M
            background &= near
        candidates = points[background]
        if len(candidates) < 100:
            raise ValueError("tabletop VOS: too little valid background depth to find the table plane")
        sample = candidates[self.rng.choice(len(candidates), min(5000, len(candidates)), replace=False)]
        self.normal, self.offset = fit_plane(sample, self.rng)
        height = points @ self.normal + self.offset
        table = valid & (np.abs(height) < 0.006) & (mask == 0)
        self.table = TableExtent.from_points(self.normal, points[table])
        chroma = lab_chroma_index(frame)
        above = valid & (height > ABOVE_TABLE_M) & (height < MAX_HEIGHT_M)
        self.clutter_histogram = histogram(chroma[above & (mask == 0)]) if np.any(above & (mask == 0)) else None
        self.table_histogram = histogram(chroma[table])
        self.robot_histogram = histogram(chroma[mask == self.robot_id]) if self.robot_id in ids else None
        self.robot_region = (mask == self.robot_id) if self.robot_id in ids else None
        self.robot_reset_pixels = int(self.robot_region.sum()) if self.robot_region is not None else 0
        self.objects = []
        self.gripper = None           # the last frame's (groot_perception.robot_model.Gripper), when told
        for object_id in ids:
            if object_id == self.robot_id:
                continue
            region = mask == object_id
            own = region & valid
            position = points[own].mean(0) if own.any() else np.zeros(3, np.float32)
            radius = float(np.percentile(np.linalg.norm(points[own] - position, axis=1), EXTENT_PERCENTILE)
                           ) if own.any() else 0.0
            top = float(np.percentile(height[own], EXTENT_PERCENTILE)) if own.any() else 0.0
            self.objects.append(TrackedObject(object_id, histogram(chroma[region]), int(region.sum()),
                                              position.astype(np.float32), radius=radius, top=top,
                                              colour_match=1.0))
        self.primed = True

    def _points(self, depth_m: np.ndarray):
        valid = np.isfinite(depth_m) & (depth_m > 0)
        points = self._rays * np.where(valid, depth_m, 0.0)[..., None].astype(np.float32)
        return points, valid

    # --- step ----------------------------------------------------------------------------------------
    def step(self, frame: np.ndarray, depth_m: np.ndarray, *, stamp_ns: Optional[int] = None,
             robot_pixels: Optional[np.ndarray] = None, gripper=None) -> np.ndarray:
        """``robot_pixels``: (H, W) bool, the pixels the robot's body covers as its joint states place it
        (:func:`groot_perception.robot_model.robot_mask`): never an object's, the robot's when it is tracked.
        ``gripper``: where the hand grips and how far open (:class:`groot_perception.robot_model.Gripper`, camera
        frame): an object it carries is predicted to move with it."""
        if not self.primed:
            raise VosNotPrimedError("tabletop VOS: reset() with the annotation frame and mask first")
        if frame.shape[:2] != depth_m.shape or depth_m.shape != self._rays.shape[:2]:
            raise ValueError(f"tabletop VOS: frame {frame.shape[:2]} and depth {depth_m.shape}: expected "
                             f"{self._rays.shape[:2]} as at reset")
        gripper_moved = self._follow_gripper(gripper)
        points, valid = self._points(depth_m)
        height = points @ self.normal + self.offset
        foreground = valid & (height > ABOVE_TABLE_M) & (height < MAX_HEIGHT_M)
        foreground[foreground] = self.table.contains(points[foreground])
        if robot_pixels is not None:
            if robot_pixels.shape != depth_m.shape:
                raise ValueError(f"tabletop VOS: robot pixels {robot_pixels.shape}: expected {depth_m.shape}")
            foreground &= ~robot_pixels
        out = np.zeros(depth_m.shape, np.uint8)
        if not foreground.any():
            for obj in self.objects:
                self._hide(obj, stop=False)
            if robot_pixels is not None and self.robot_id is not None:
                out[robot_pixels] = self.robot_id
            return out
        rows, cols = np.nonzero(foreground)
        chroma = lab_chroma_index(frame)[rows, cols]
        fg_points = points[rows, cols]
        fg_height = height[rows, cols]
        scores, labels, fallbacks = [], [], []
        distances = [np.sum((fg_points - (obj.position + obj.velocity)) ** 2, axis=1) for obj in self.objects]
        inside = [d2 <= obj.radius ** 2 if obj.hidden_frames == 0 else np.zeros(d2.shape, bool)
                  for obj, d2 in zip(self.objects, distances)]
        # Near the arm as last seen (not told where it is), a large object's prior stays narrow: the arm's dark links
        # reaching over the pan are not its far side.
        by_arm = None
        large = any(PRIOR_EXTENT_SHARE * obj.radius > self._gate(obj) for obj in self.objects)
        if large and robot_pixels is None and self.robot_region is not None and self.robot_region.any():
            size = 2 * ROBOT_GATE_PX + 1
            by_arm = (cv2.dilate(self.robot_region.astype(np.uint8), np.ones((size, size), np.uint8)) > 0)[rows, cols]
        for obj, d2 in zip(self.objects, distances):
            gate = self._gate(obj)
            prior = np.exp(-0.5 * d2 / (gate * gate))
            spread = PRIOR_EXTENT_SHARE * obj.radius
            if spread > gate:   # a large object's far side is its own too, but not a smaller object's on it
                narrow = [near for other, near in zip(self.objects, inside) if other.radius < obj.radius]
                narrow += [by_arm] if by_arm is not None else []
                wide = np.exp(-0.5 * d2 / (spread * spread))
                prior = np.where(np.logical_or.reduce(narrow) if narrow else False, prior, wide)
            likelihood = obj.histogram[chroma]
            # A visible object's pixels lie within its extent of where it is going; a hidden one's anywhere near.
            reach = obj.radius + GATE_M if obj.hidden_frames == 0 and obj.radius else 3 * gate
            window = d2 <= reach ** 2 if obj.hidden_frames <= 3 or obj.carried else np.ones(d2.shape, bool)
            score = np.where(window, likelihood * np.maximum(prior, 1e-3 if obj.hidden_frames > 3 else 0.0), 0.0)
            # Colour first: a pixel with no evidence of the object's colour (not above a uniform colour's
            # likelihood) is not its on the position prior alone (on lift background-hard two boxes of colours no
            # class knew were tracked as the cube that way) — unless the object wins too little by colour (below),
            # as a new instance primed on the old one's colours does: then it is found by position among them.
            fallbacks.append(score)
            scores.append(np.where(likelihood > UNIFORM_COLOUR, score, 0.0))
            labels.append(obj.object_id)
        table_prior = np.exp(-0.5 * (fg_height / TABLE_SIGMA_M) ** 2)
        robot_row = len(scores) if self.robot_histogram is not None else None
        for hist, label, prior in ((self.robot_histogram, self.robot_id or 0, 0.5), (self.clutter_histogram, 0, 0.5),
                                   (self.table_histogram, 0, 0.5 * table_prior)):
            if hist is not None:
                scores.append(hist[chroma] * prior)
                labels.append(label)
        scores = np.stack(scores)
        winner = np.argmax(scores, axis=0)
        weak = [row for row, obj in enumerate(self.objects)
                if np.count_nonzero(winner == row) < REFIND_FRACTION * obj.reset_pixels]
        if weak:
            for row in weak:
                scores[row] = fallbacks[row]
            winner = np.argmax(scores, axis=0)
        if robot_row is not None:
            barred = self._robot_barred(winner == robot_row, rows, cols, robot_pixels)
            if barred.any():
                scores[robot_row, barred] = 0.0
                winner[barred] = np.argmax(scores[:, barred], axis=0)
            # Inside a visible object's own extent a weak match of its colour beats the arm's: the can's shaded
            # side and rim under the fingers (bench/vos_bench.py: can background-hard / camera-hard IoU +0.06–0.07).
            robot_likelihood = self.robot_histogram[chroma]
            for row, (obj, near) in enumerate(zip(self.objects, inside)):
                own = near & (winner == robot_row) & (obj.histogram[chroma] >= OWN_COLOUR_RATIO * robot_likelihood)
                winner[own] = row
        assigned = np.asarray(labels, np.uint8)[winner]
        out[rows, cols] = assigned
        kernel = np.ones((3, 3), np.uint8)
        continuous = depth_continuity(depth_m)
        surface_edge = ~np.logical_and.reduce([same for _, same in continuous])   # a depth jump to a neighbour
        lab = None
        for obj in self.objects:
            region = (out == obj.object_id).astype(np.uint8)
            if region.sum() > OPEN_MIN_PIXELS:  # speckle removal; small regions are slivers of an occluded object
                region = cv2.morphologyEx(region, cv2.MORPH_OPEN, kernel)
            if obj.hidden_frames:
                if lab is None:
                    lab = lab_chroma_index(frame)
                region = self._search(region, points, height, lab, surface_edge, obj)
            else:
                region = self._near_prediction(region, points, surface_edge, obj)
            out[(out == obj.object_id) & ~region] = 0
            out[region & (out == 0)] = obj.object_id
            region = self._grow(out, obj.object_id, continuous, foreground)
            self._update(obj, region, points, valid, gripper_moved)
        if robot_pixels is not None and self.robot_id is not None:
            out[robot_pixels] = self.robot_id
        if self.robot_region is not None:
            self.robot_region = out == self.robot_id
        return out

    def _robot_barred(self, robot_wins: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                      robot_pixels: Optional[np.ndarray] = None) -> np.ndarray:
        """Of the foreground pixels the arm's colour wins (``robot_wins``, per pixel of ``rows, cols``), those it
        may not have: parts that neither lie near its pixels of the previous frame (it moves a few pixels per
        frame) nor connect to such a part — the arm is one body — so a can's silver rim or white label away
        from the gripper keeps its colour vote. Nothing is barred while the arm is lost (fewer pixels than
        ROBOT_LOST_FRACTION of its reset size). Told where the arm is (``robot_pixels``), every pixel farther
        than ROBOT_MODEL_GATE_PX from it is barred: a dark pan in the hand, joined to the arm, is not the arm's."""
        if robot_pixels is not None:
            size = 2 * ROBOT_MODEL_GATE_PX + 1
            near = cv2.dilate(robot_pixels.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
            return robot_wins & ~near[rows, cols]
        if not robot_wins.any() or self.robot_region.sum() < ROBOT_LOST_FRACTION * self.robot_reset_pixels:
            return np.zeros(robot_wins.shape, bool)
        size = 2 * ROBOT_GATE_PX + 1
        near = cv2.dilate(self.robot_region.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        claimed = np.zeros(self.robot_region.shape, np.uint8)
        claimed[rows[robot_wins], cols[robot_wins]] = 1
        count, parts = cv2.connectedComponents(claimed, connectivity=8)
        admitted = np.zeros(count, bool)
        admitted[np.unique(parts[near & (claimed > 0)])] = True
        admitted[0] = True   # not a robot pixel: nothing to bar
        return ~admitted[parts[rows, cols]]

    def _grow(self, out: np.ndarray, object_id: int, continuous, foreground: np.ndarray) -> np.ndarray:
        """Give the object the unclaimed foreground pixels next to it whose depth continues its surface: a small
        object's rim and its pale label lose the colour vote to the clutter or the arm, and at 224 px the rim is
        a fifth of the object. ``continuous``: the frame's :func:`depth_continuity`."""
        region = out == object_id
        # Not into the arm's pixels: growing into them too cost 0.07 IoU on the can (fingers around it).
        claimable = foreground & (out == 0)
        h, w = region.shape
        for _ in range(GROW_PIXELS):
            padded, grown = np.pad(region, 1), np.zeros_like(region)
            for (dy, dx), same_surface in continuous:   # the neighbour at (dy, dx) is an object pixel
                grown |= padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] & same_surface
            grown &= claimable & ~region
            if not grown.any():
                break
            region |= grown
            out[grown] = object_id
        if FILL_HOLES and region.any():
            contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            filled = np.zeros(region.shape, np.uint8)
            cv2.drawContours(filled, contours, -1, 1, thickness=-1)
            holes = (filled > 0) & ~region & foreground & ((out == 0) | (out == (self.robot_id or 255)))
            region |= holes
            out[holes] = object_id
        return region

    def move_camera(self, T_old_new: np.ndarray) -> None:
        """The camera moved by ``T_old_new`` (a point in the new camera frame → the old one): carry the table
        plane, its extent and the objects' positions into the new camera frame; the appearance is unchanged.
        Call after ``reset`` when the annotation was taken from another viewpoint (base-frame extrinsics of
        both views give ``T_old_new = inv(T_base_old) @ T_base_new``)."""
        if not self.primed:
            raise VosNotPrimedError("tabletop VOS: reset() before move_camera()")
        T = np.asarray(T_old_new, np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"tabletop VOS: camera motion {T.shape}: expected a finite 4x4 transform")
        R, t = T[:3, :3], T[:3, 3]
        # n·p_old + d = (Rᵀn)·p_new + (n·t + d); plane coordinates shift by t projected on the old axes.
        self.offset = float(self.offset + self.normal @ t)
        self.table = self.table.moved(R, t)
        self.normal = (R.T @ self.normal).astype(np.float32)
        for obj in self.objects:
            obj.position = (R.T @ (obj.position - t)).astype(np.float32)
            obj.velocity = (R.T @ obj.velocity).astype(np.float32)

    def forget_positions(self) -> None:
        """Keep the appearance and the table learned at reset but not where the objects were: the next frame is
        another scene of the same setup (a new demo), so each object is searched for by colour over the table."""
        for obj in self.objects:
            obj.hidden_frames = int(np.ceil((GATE_MAX_M - GATE_M) / GATE_GROWTH_M)) + 1
            obj.velocity = np.zeros(3, np.float32)
            obj.colour_match = 0.0   # this scene's light decides how well its colours match

    def unsure(self) -> List[TrackedObject]:
        """The objects whose last search (an episode's first frame, a refind) had a runner-up within
        AMBIGUOUS_MARGIN of the winner: a look-alike as good as the object on colour, height and position."""
        return [obj for obj in self.objects if obj.search_margin is not None and obj.search_margin < AMBIGUOUS_MARGIN]

    @staticmethod
    def _gate(obj: TrackedObject) -> float:
        return min(GATE_M + GATE_GROWTH_M * obj.hidden_frames, GATE_MAX_M)

    def _near_prediction(self, region: np.ndarray, points: np.ndarray, surface_edge: np.ndarray,
                         obj: TrackedObject) -> np.ndarray:
        """A visible object: the surfaces of ``region`` (cut at depth jumps) that lie within its extent (plus
        VISIBLE_GATE_M of motion) of its prediction — its fragments about the fingers, not a look-alike beside or
        behind it (bench/vos_bench.py lookalike-clutter), whose near face alone would pass a centroid test."""
        inner = (region > 0) & ~surface_edge
        count, components, stats, _ = cv2.connectedComponentsWithStats(inner.astype(np.uint8), connectivity=8)
        if count <= 1:
            return region > 0
        gate = obj.radius + VISIBLE_GATE_M if obj.radius else 3 * self._gate(obj)
        predicted = obj.position + obj.velocity
        keep = np.zeros(count, bool)
        for c in range(1, count):
            if stats[c, cv2.CC_STAT_AREA] >= 3:   # all of a surface of its own lies within its extent
                distance = np.linalg.norm(points[components == c] - predicted, axis=1)
                keep[c] = np.percentile(distance, SURFACE_PERCENTILE) <= gate
        kept = keep[components]
        if not kept.any():
            return kept
        # Depth-jump pixels (a steep face's, a rim's) next to its surfaces are its own where they lie within its
        # extent of them; a look-alike's border beside it is not.
        edge = (region > 0) & surface_edge & (cv2.dilate(kept.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0)
        edge[edge] = np.linalg.norm(points[edge] - points[kept].mean(0), axis=1) <= (1.5 * obj.radius or gate)
        return kept | edge

    def _search(self, region: np.ndarray, points: np.ndarray, height: np.ndarray, lab: np.ndarray,
                surface_edge: np.ndarray, obj: TrackedObject) -> np.ndarray:
        """A hidden object (an episode's first frame, or lost behind the arm): of the candidates its colour wins
        — ``region`` cut at depth jumps into surfaces, surfaces closer than its extent joined as one body — the one
        whose colour distribution, height over the table and distance from where it was lost fit it best; the
        others are look-alikes. Records how clearly it won (``search_margin``)."""
        count, components, stats, _ = cv2.connectedComponentsWithStats(
            ((region > 0) & ~surface_edge).astype(np.uint8), connectivity=8)
        min_size = max(3, int(REFIND_FRACTION * obj.reset_pixels))
        parts = [c for c in range(1, count) if stats[c, cv2.CC_STAT_AREA] >= 3]
        if sum(stats[c, cv2.CC_STAT_AREA] for c in parts) < 0.5 * np.count_nonzero(region):
            # mostly depth jumps (a small object between the fingers, a sliver beside the arm): its connected parts
            # as they are
            surface_edge = np.zeros(region.shape, bool)
            count, components, stats, _ = cv2.connectedComponentsWithStats(region, connectivity=8)
            parts = [c for c in range(1, count) if stats[c, cv2.CC_STAT_AREA] >= 3]
        if not parts:
            return np.zeros(region.shape, bool)
        centroids = np.array([points[components == c].mean(0) for c in parts])
        # One body: parts whose centroids lie within the object's extent of each other (single linkage).
        body = list(range(len(parts)))
        join = max(obj.radius, 0.01)
        for i in range(len(parts)):
            for j in range(i):
                if np.linalg.norm(centroids[i] - centroids[j]) <= join:
                    old, new = body[i], body[j]
                    body = [new if b == old else b for b in body]
        candidates = []
        predicted = obj.position + obj.velocity
        gate = self._gate(obj)
        for b in sorted(set(body)):
            members = [parts[i] for i in range(len(parts)) if body[i] == b]
            pixels = with_surface_edges(np.isin(components, members), region, surface_edge)
            size = int(pixels.sum())
            if size < min_size:
                continue
            colour = float(np.sum(np.sqrt(histogram(lab[pixels]) * obj.histogram)))   # Bhattacharyya
            centroid = points[pixels].mean(0)
            distance = float(np.linalg.norm(centroid - predicted))
            # Where it was lost (behind the arm) a sliver of it is its own; elsewhere only its colours are.
            if colour < COLOUR_MATCH * obj.colour_match and distance > obj.radius + VISIBLE_GATE_M:
                continue
            if obj.carried and distance > obj.radius + gate:   # in the hand, not across the table
                continue
            top = float(np.percentile(height[pixels], EXTENT_PERCENTILE))
            # Height over the table tells sizes apart where objects stand (not found yet this episode), not of one
            # lost, which may be carried.
            standing = obj.top > 0 and not obj.colour_match
            fit = np.exp(-0.5 * ((top / obj.top - 1.0) / SIZE_TOLERANCE) ** 2) if standing else 1.0
            near = np.exp(-0.5 * distance ** 2 / (2 * gate) ** 2)
            candidates.append((colour ** 2 * fit * (0.5 + 0.5 * near), colour, pixels, centroid))
        if not candidates:
            return np.zeros(region.shape, bool)
        candidates.sort(key=lambda c: -c[0])
        best_score, colour, pixels, centre = candidates[0]
        if obj.colour_match > 0:   # lost in this episode: the sides of it the fingers part are one object
            for _, other_colour, other, other_centre in candidates[1:]:
                if (np.linalg.norm(other_centre - centre) <= 2 * obj.radius
                        and other_colour >= COLOUR_MATCH * obj.colour_match):
                    pixels = pixels | other
        obj.search_margin = 1.0 - (candidates[1][0] / best_score if len(candidates) > 1 and best_score > 0 else 0.0)
        obj.colour_match = max(obj.colour_match, colour)
        return pixels

    def _follow_gripper(self, gripper) -> Optional[np.ndarray]:
        """The gripper's displacement since the last frame (None when not told, or no frame before); a carried
        object's prediction moves by it, and an open hand carries nothing."""
        before, self.gripper = self.gripper, gripper
        if gripper is None:
            for obj in self.objects:
                obj.carried = False
            return None
        if not gripper.closed:
            for obj in self.objects:
                obj.carried = False
        moved = None if before is None else (np.asarray(gripper.position) - np.asarray(before.position))
        for obj in self.objects:
            if obj.carried and moved is not None:
                obj.velocity = moved.astype(np.float32)
        return moved

    def _near_gripper(self, obj: TrackedObject, position: Optional[np.ndarray] = None) -> bool:
        """The closed grip site within the object's extent (+ CARRY_REACH_M) of its centroid (``position``, else
        where it was last seen)."""
        position = obj.position if position is None else position
        return (self.gripper is not None and self.gripper.closed and
                np.linalg.norm(position - self.gripper.position) <= obj.radius + CARRY_REACH_M)

    def _hide(self, obj: TrackedObject, stop: bool = True) -> None:
        """Too few pixels this frame: lost next to the closed gripper it is in the hand (carried); a carried
        object's prediction goes on with the gripper, any other's stays where it was seen (``stop``: its
        velocity too)."""
        if obj.hidden_frames == 0 and self._near_gripper(obj):
            obj.carried = True
        obj.hidden_frames += 1
        if obj.carried:
            obj.position = (obj.position + obj.velocity).astype(np.float32)
        if stop or obj.carried:
            obj.velocity *= 0.0

    def _update(self, obj: TrackedObject, region: np.ndarray, points: np.ndarray, valid: np.ndarray,
                gripper_moved: Optional[np.ndarray] = None) -> None:
        pixels = region & valid
        if pixels.sum() < max(4, HIDDEN_FRACTION * obj.reset_pixels):
            self._hide(obj)
            return
        centroid = points[pixels].mean(0)
        velocity = centroid - obj.position
        if obj.carried:   # until the fingers open (above), or it is seen away from the hand
            obj.carried = bool(self._near_gripper(obj, centroid))
        elif gripper_moved is not None and np.linalg.norm(gripper_moved) >= FOLLOW_MIN_M and obj.hidden_frames == 0:
            # moved with the closed gripper next to it: carried (a closed gripper passing by moves alone)
            follows = (np.linalg.norm(velocity - gripper_moved) <= FOLLOW_TOLERANCE_M
                       + 0.5 * np.linalg.norm(gripper_moved))
            obj.carried = bool(follows and self._near_gripper(obj))
        obj.velocity = (VELOCITY_DAMPING * velocity).astype(np.float32) if obj.hidden_frames == 0 else \
            np.zeros(3, np.float32)
        obj.position = centroid.astype(np.float32)
        obj.hidden_frames = 0


def tabletop_from_annotation(annotation, T_base_camera: Optional[np.ndarray] = None,
                             new_scene: bool = True) -> TabletopVos:
    """A tabletop tracker primed with the annotation (frame, depth, mask, camera matrix). ``T_base_camera``: the
    live camera's pose; when the annotation recorded its own and they differ, the table and the objects are
    carried into the live view. ``new_scene``: the objects stand elsewhere now (another demo or episode), so they
    are first searched for by colour over the whole table."""
    if annotation.depth_mm is None or annotation.camera_k is None:
        raise ValueError("annotation: no depth.png / camera_k (re-run groot_annotate on the bag)")
    frame = annotation.frame
    vos = TabletopVos(robot_id=annotation.robot_id)
    vos.reset(frame, depth_to_metres(annotation.depth_mm, "16UC1"), annotation.labels,
              intrinsics=CameraIntrinsics(frame.shape[1], frame.shape[0], annotation.camera_k))
    if T_base_camera is not None and annotation.T_base_camera is not None:
        motion = np.linalg.inv(annotation.T_base_camera) @ np.asarray(T_base_camera, np.float64)
        if not np.allclose(motion, np.eye(4), atol=1e-6):
            vos.move_camera(motion)
    if new_scene:
        vos.forget_positions()
    return vos
