"""Segmentation correspondence (paper §3.3): the training annotation's objects found in a new scene, weight-free.

Given the annotation a person made once (frame, depth, masks) and one RGB-D frame of a new scene — other object
instances, distractors, another camera pose — produce the new scene's first-frame annotation in the same ids, so
VOS can be primed on it. Two stages behind protocols (:class:`ProposalSource`, :class:`Matcher`):

* **Proposals** (:class:`DepthProposals`): the table plane is fitted to the frame's depth (RANSAC; tilt-limited
  by the camera's extrinsics when known). Pixels standing above it, over the table, are split where colour (Lab
  chroma) or depth jumps; the cores that remain seed a watershed on the colour image, which hands the edges and
  the last millimetres above the table to the segment they belong to. A segment whose lowest points float above
  the table is the robot (or what it holds), never a proposal.
* **Matching** (:class:`GeometryMatcher`): each proposal and each annotated object is described by its metric
  size (height above the table, long and short side of its footprint on the table plane), its shape (the share of
  its footprint rectangle it fills: a box ~1, a cylinder or a ball ~0.8) and its colour (Lab chroma). Every
  one-to-one assignment of objects to proposals is scored by each object's change in size and shape, by how much
  the objects' sizes *relative to each other* changed, and — weighted low, since a new instance is often another
  colour — its change in colour. The best assignment wins; an object whose best different choice scores within
  :data:`AMBIGUITY_MARGIN` is reported ambiguous with both candidates, never silently resolved.

A learned matcher, ``dinov2`` (:mod:`groot_perception.dinov2`), adds the authors' DINOv2 patch features from a
local checkpoint. Learned proposals (SAM / MobileSAM) are not built: their packages need torchvision, which has
no working CPU build for this project's torch (docs/perception.md).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Protocol, Sequence, Tuple

import cv2
import numpy as np

from groot_common.camera import CameraIntrinsics
from groot_common.messages import depth_to_metres
from groot_perception.annotation import palette_image, write_annotation
from groot_perception.vos.tabletop import TableExtent, fit_plane

ABOVE_TABLE_M = 0.004         # a segment's core stands at least this high over the fitted plane
RIM_M = 0.0012                # ... and it may reach down to this height (the bottom edge of an object)
MAX_HEIGHT_M = 0.5
TABLE_BAND_M = 0.006          # plane inliers within this band make the table extent
HUE_EDGE_RAD = np.radians(22)  # hue turn between saturated neighbours that separates two segments
SATURATED = 10.0              # Lab chroma radius above which a pixel's hue is meaningful
SATURATION_EDGE = 45.0        # chroma radius jump that separates a grey or white object from a coloured one
DEPTH_EDGE_M = 0.01           # 3-D jump between neighbouring pixels that separates two segments
MIN_CORE_PIXELS = 12
MERGE_HUE_RAD = np.radians(30)  # two touching regions of one 3-D cluster within this hue are one object's faces
SHADOW_LIGHTNESS = 70.0       # an unsaturated region this dark (Lab L, 0..255) may be a coloured face in shadow
MIN_SEGMENT_PIXELS = 20
RESTING_BOTTOM_M = 0.035      # a segment whose lowest points are higher does not stand on the table (objects may
#                               still be dropping the last centimetre onto it in a first frame)
MAX_PROPOSALS = 16
HIDING_M = 0.02               # a neighbour this much nearer to the camera than a region hides part of it
HIDING_RING_PX = 3            # ... looked for this far around the region's outline
HIDDEN_SHARE = 0.15           # a 3-D cluster with this share of its outline hidden stands behind something, its
#                               foot out of sight: stack new-object's cube behind the other 0.20, the arm over the
#                               table 0.09 (a part of one object in front of another 0.15: not a cluster)
# Matching costs: one unit ≈ a 2.7× change of one side (|ln| of the ratio).
W_SIZE = 1.0
W_RELATIVE = 1.0
W_SHAPE = 1.0
FILL_SCALE = 0.15             # a fill difference of this much costs W_SHAPE
W_COLOUR = 0.35
COLOUR_SCALE = 60.0           # Lab chroma distance that costs W_COLOUR (capped there)
W_ALTERNATIVE = 0.8           # taking a merge or a part instead of a segment as it was found
AMBIGUITY_MARGIN = 0.08


# --- geometry of one frame -------------------------------------------------------------------------------------

@dataclass
class SceneGeometry:
    """A frame's points (camera frame), their height over the table plane and the table's extent."""
    points: np.ndarray        # (H, W, 3)
    valid: np.ndarray         # (H, W) bool: finite positive depth
    height: np.ndarray        # (H, W) metres above the plane (NaN where invalid)
    over_table: np.ndarray    # (H, W) bool: the point's foot on the plane lies on the table
    table: TableExtent
    normal: np.ndarray
    offset: float
    depth_jump: np.ndarray    # (H, W) bool: a neighbour's point lies more than DEPTH_EDGE_M away (either side)


def _mark_both_sides(mask: np.ndarray, jump: np.ndarray, axis: int) -> None:
    """Mark in ``mask`` both pixels of every neighbour pair along ``axis`` where ``jump`` (np.diff's shape) holds."""
    if axis == 0:
        mask[1:] |= jump
        mask[:-1] |= jump
    else:
        mask[:, 1:] |= jump
        mask[:, :-1] |= jump


def scene_geometry(depth_m: np.ndarray, intrinsics: CameraIntrinsics, *, exclude: Optional[np.ndarray] = None,
                   T_base_camera: Optional[np.ndarray] = None, seed: int = 0) -> SceneGeometry:
    """Fit the table plane to ``depth_m`` (pixels in ``exclude`` not used) and find the table's extent."""
    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"correspondence: depth {depth_m.shape} does not match the intrinsics "
                         f"{intrinsics.width}x{intrinsics.height}")
    h, w = depth_m.shape
    v, u = np.indices((h, w))
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones((h, w))], -1)
    valid = np.isfinite(depth_m) & (depth_m > 0)
    points = (rays * np.where(valid, depth_m, 0.0)[..., None]).astype(np.float32)
    usable = valid if exclude is None else valid & ~exclude
    candidates = points[usable]
    if len(candidates) < 200:
        raise ValueError(f"correspondence: only {len(candidates)} pixels of valid depth; expected a view of the table")
    rng = np.random.default_rng(seed)
    sample = candidates[rng.choice(len(candidates), min(6000, len(candidates)), replace=False)]
    up = None
    if T_base_camera is not None:
        up = np.asarray(T_base_camera, float)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    normal, offset = fit_plane(sample, rng, iterations=300, up=up)
    height = np.where(valid, points @ normal + offset, np.nan).astype(np.float32)
    in_band = usable & (np.abs(np.nan_to_num(height, nan=1.0)) < TABLE_BAND_M)
    # The table is the largest connected patch of plane inliers (not a shelf or floor of the same height).
    count, components, stats, _ = cv2.connectedComponentsWithStats(in_band.astype(np.uint8), connectivity=8)
    if count <= 1:
        raise ValueError("correspondence: no table plane in the depth")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    table = TableExtent.from_points(normal, points[components == largest])
    over = np.zeros((h, w), bool)
    over[valid] = table.contains(points[valid])
    depth_jump = np.zeros((h, w), bool)
    for axis in (0, 1):
        _mark_both_sides(depth_jump, np.linalg.norm(np.diff(points, axis=axis), axis=-1) > DEPTH_EDGE_M, axis)
    return SceneGeometry(points, valid, height, over, table, normal, float(offset), depth_jump)


@dataclass
class Segment:
    """An object's region in one frame and what the matcher compares."""
    mask: np.ndarray                  # (H, W) bool
    pixels: int
    height_m: float                   # top above the table
    footprint_m: Tuple[float, float]  # long, short side of the footprint rectangle on the table plane
    fill: float                       # footprint hull area / rectangle area
    chroma: np.ndarray                # median Lab (a, b)
    bottom_m: float                   # lowest points above the table
    centroid: np.ndarray              # camera frame
    origin: str = "segment"           # "segment", or an alternative reading: "merge a+b", "part of a"
    feature: Optional[np.ndarray] = None  # an appearance descriptor, when the matcher uses one (unit vector)

    @property
    def dimensions(self) -> np.ndarray:
        return np.array([self.height_m, *self.footprint_m])

    def summary(self) -> Dict:
        return {"pixels": self.pixels, "height_cm": round(100 * self.height_m, 2),
                "footprint_cm": [round(100 * x, 2) for x in self.footprint_m], "fill": round(self.fill, 3),
                "chroma_ab": [round(float(x), 1) for x in self.chroma]}


def describe_segment(mask: np.ndarray, lab: np.ndarray, geometry: SceneGeometry) -> Optional[Segment]:
    """Measure a region; ``None`` when it has too little valid depth above the table to measure."""
    usable = mask & geometry.valid & (np.nan_to_num(geometry.height, nan=-1.0) > RIM_M)
    if usable.sum() < MIN_SEGMENT_PIXELS:
        return None
    # Not the pixels at depth jumps: on an outline against what stands in front, half of them are the front
    # object's and would widen the footprint of the one behind.
    inner = usable & ~geometry.depth_jump
    if inner.sum() >= MIN_SEGMENT_PIXELS:
        usable = inner
    points = geometry.points[usable]
    heights = geometry.height[usable]
    uv = geometry.table.plane_coordinates(points).astype(np.float32)
    # The footprint rectangle's axes from the points near the segment (a stray edge pixel far off would turn the
    # rectangle), its sides from the 2nd..98th percentiles along them.
    distance = np.linalg.norm(uv - np.median(uv, axis=0), axis=1)
    uv = uv[distance <= 1.5 * np.percentile(distance, 90) + 1e-3]
    (_, _), _, angle = cv2.minAreaRect(uv)
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    along = uv @ np.array([[c, -s], [s, c]], np.float32)
    low, high = np.percentile(along, 2, axis=0), np.percentile(along, 98, axis=0)
    side_a, side_b = high - low
    long_side, short_side = max(side_a, side_b, 1e-3), max(min(side_a, side_b), 1e-3)
    inside = np.all((along >= low) & (along <= high), axis=1)
    hull = cv2.convexHull(uv[inside])
    fill = float(cv2.contourArea(hull) / (long_side * short_side))
    return Segment(mask=mask.copy(), pixels=int(mask.sum()), height_m=float(np.percentile(heights, 97)),
                   footprint_m=(float(long_side), float(short_side)), fill=min(fill, 1.0),
                   chroma=np.median(lab[usable][:, 1:3].astype(np.float32), axis=0),
                   bottom_m=float(np.percentile(heights, 3)), centroid=points.mean(0))


def hidden_outline(mask: np.ndarray, geometry: SceneGeometry) -> float:
    """The share of the ring around ``mask`` that is something standing on the table nearer to the camera than the
    region (its median depth): what stands in front of it and hides part of it (its foot, a side), so that its
    visible footprint is cut and its bottom seems to float. (The table in front of an object is not.)"""
    usable = mask & geometry.valid
    if not usable.any():
        return 0.0
    kernel = np.ones((2 * HIDING_RING_PX + 1,) * 2, np.uint8)
    ring = (cv2.dilate(mask.astype(np.uint8), kernel) > 0) & ~mask
    z = geometry.points[..., 2]
    standing = geometry.valid & (np.nan_to_num(geometry.height, nan=-1.0) > ABOVE_TABLE_M)
    hiding = ring & standing & (z < np.median(z[usable]) - HIDING_M)
    return float(hiding.sum() / max(int(ring.sum()), 1))


# --- proposals ---------------------------------------------------------------------------------------------

class ProposalSource(Protocol):
    name: str

    def propose(self, frame: np.ndarray, geometry: SceneGeometry) -> Tuple[List[Segment], np.ndarray]:
        """(object proposals standing on the table, mask of the robot's parts over the table)."""


class DepthProposals:
    """Weight-free proposals: what stands on the table plane, split by colour and depth edges."""
    name = "depth"

    def propose(self, frame: np.ndarray, geometry: SceneGeometry) -> Tuple[List[Segment], np.ndarray]:
        h = np.nan_to_num(geometry.height, nan=-1.0)
        over = geometry.over_table
        core = over & (h > ABOVE_TABLE_M) & (h < MAX_HEIGHT_M)
        rim = over & (h > RIM_M) & (h < MAX_HEIGHT_M)
        lab = cv2.cvtColor(frame, cv2.COLOR_RGB2LAB)
        a, b = lab[..., 1].astype(np.float32) - 128, lab[..., 2].astype(np.float32) - 128
        saturation, hue = np.hypot(a, b), np.arctan2(b, a)
        depth_edge = geometry.depth_jump
        edge = depth_edge.copy()
        for axis in (0, 1):
            # Faces of one object differ in shading (lightness, saturation), two objects in hue — or, when one is
            # grey or white, in saturation by much more than shading gives.
            turn = np.abs(np.angle(np.exp(1j * np.diff(hue, axis=axis))))
            both_saturated = np.minimum(saturation[1:] if axis == 0 else saturation[:, 1:],
                                        saturation[:-1] if axis == 0 else saturation[:, :-1]) > SATURATED
            colour_jump = (both_saturated & (turn > HUE_EDGE_RAD)) | (np.abs(np.diff(saturation, axis=axis))
                                                                      > SATURATION_EDGE)
            _mark_both_sides(edge, colour_jump, axis)
        count, components, stats, _ = cv2.connectedComponentsWithStats((core & ~edge).astype(np.uint8),
                                                                         connectivity=4)
        markers = np.zeros(core.shape, np.int32)
        kept = [c for c in range(1, count) if stats[c, cv2.CC_STAT_AREA] >= MIN_CORE_PIXELS]
        for index, c in enumerate(kept, start=1):
            markers[components == c] = index
        background = len(kept) + 1
        markers[~rim] = background
        if kept:
            cv2.watershed(np.ascontiguousarray(frame[:, :, ::-1]), markers)
        ridge = (markers == -1) & rim     # watershed's one-pixel lines between regions: the outline of each object
        grow = np.ones((3, 3), np.uint8)
        claimed = np.zeros(core.shape, bool)
        regions = []
        for index in range(1, len(kept) + 1):
            region = markers == index
            region = (region | (ridge & ~claimed & (cv2.dilate(region.astype(np.uint8), grow) > 0))) & rim
            claimed |= region
            if region.any():
                regions.append(region)
        # What hangs together in 3-D whatever its colours: a region stands on the table when its cluster does (an
        # object's top face, cut from its sides by shading, is not the robot), and faces of one object — one
        # cluster, one hue in different light — are joined again.
        _, clusters = cv2.connectedComponents((rim & ~depth_edge).astype(np.uint8), connectivity=4)
        cluster_of = []
        for region in regions:
            labels = clusters[region & (clusters > 0)]
            cluster_of.append(int(np.bincount(labels).argmax()) if labels.size else -1)
        colour = [_region_colour(lab, region) for region in regions]
        parent = list(range(len(regions)))

        def root(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        grown = [cv2.dilate(region.astype(np.uint8), grow) > 0 for region in regions]
        for i, j in itertools.combinations(range(len(regions)), 2):
            if cluster_of[i] == cluster_of[j] != -1 and _same_surface_colour(colour[i], colour[j]) and \
                    (grown[i] & regions[j]).any():
                parent[root(i)] = root(j)
        joined: Dict[int, np.ndarray] = {}
        for i, region in enumerate(regions):
            joined[root(i)] = joined.get(root(i), np.zeros(core.shape, bool)) | region
        resting_cluster = {}
        for c in set(cluster_of):
            heights = h[(clusters == c) & rim] if c > 0 else np.array([])
            # Its foot on the table, or hidden behind something standing in front of it (a box behind a box)
            resting_cluster[c] = heights.size > 0 and (np.percentile(heights, 3) <= RESTING_BOTTOM_M or hidden_outline(
                (clusters == c) & rim, geometry) >= HIDDEN_SHARE)
        proposals, robot = [], np.zeros(core.shape, bool)
        for i, region in joined.items():
            segment = describe_segment(region, lab, geometry)
            if segment is None:
                continue
            if not resting_cluster.get(cluster_of[i], False):
                robot |= region
            else:
                proposals.append(segment)
        proposals.sort(key=lambda s: -s.pixels)
        proposals = proposals[:MAX_PROPOSALS]
        return proposals + alternative_readings(proposals, lab, geometry), robot


def _region_colour(lab: np.ndarray, region: np.ndarray) -> Tuple[float, float, float]:
    """(lightness, saturation, hue) of a region's median Lab colour."""
    lightness, a, b = np.median(lab[region].astype(np.float32), axis=0)
    return float(lightness), float(np.hypot(a - 128, b - 128)), float(np.arctan2(b - 128, a - 128))


def _same_surface_colour(first, second) -> bool:
    """Two faces of one object in different light: the same hue (or both grey), or one of them is in shadow."""
    (l1, s1, h1), (l2, s2, h2) = first, second
    if s1 > SATURATED and s2 > SATURATED:
        return abs(np.angle(np.exp(1j * (h1 - h2)))) < MERGE_HUE_RAD
    if s1 <= SATURATED and s2 <= SATURATED:
        return True
    return min(l1 if s1 <= SATURATED else 255.0, l2 if s2 <= SATURATED else 255.0) < SHADOW_LIGHTNESS


def alternative_readings(segments: Sequence[Segment], lab: np.ndarray, geometry: SceneGeometry) -> List[Segment]:
    """Other readings of the segments, for the matcher to weigh (it never gives one pixel to two objects):
    each pair of touching segments as one object (an object cut in two at a shading or texture edge), and each
    segment as two (two touching objects of similar colour taken as one), split by 2-means on where its points
    stand on the table, their height and their hue."""
    out = []
    grown = [cv2.dilate(s.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0 for s in segments]
    for i, j in itertools.combinations(range(len(segments)), 2):
        if (grown[i] & segments[j].mask).any():
            merged = describe_segment(segments[i].mask | segments[j].mask, lab, geometry)
            if merged is not None:
                merged.origin = f"merge {i}+{j}"
                out.append(merged)
    for i, segment in enumerate(segments):
        for k, part in enumerate(split_in_two(segment.mask, lab, geometry)):
            described = describe_segment(part, lab, geometry)
            if described is not None:
                described.origin = f"part {k} of {i}"
                out.append(described)
    return out


def split_in_two(mask: np.ndarray, lab: np.ndarray, geometry: SceneGeometry) -> List[np.ndarray]:
    """The two halves of a segment by 2-means (table-plane position and height in 2 cm units, hue weighted by
    saturation), each its largest connected part; none when a half would be too small to be an object."""
    usable = mask & geometry.valid
    if usable.sum() < 4 * MIN_SEGMENT_PIXELS:
        return []
    points = geometry.points[usable]
    a = lab[..., 1][usable].astype(np.float32) - 128
    b = lab[..., 2][usable].astype(np.float32) - 128
    features = np.column_stack([geometry.table.plane_coordinates(points) / 0.02, geometry.height[usable] / 0.02,
                                a / 25.0, b / 25.0]).astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 1e-3)
    cv2.setRNGSeed(0)
    _, assignment, _ = cv2.kmeans(features, 2, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    parts = []
    for k in range(2):
        part = np.zeros(mask.shape, np.uint8)
        part[usable] = (assignment[:, 0] == k)
        count, components, stats, _ = cv2.connectedComponentsWithStats(part, connectivity=4)
        if count <= 1:
            return []
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[largest, cv2.CC_STAT_AREA] < 2 * MIN_SEGMENT_PIXELS:
            return []
        parts.append(components == largest)
    return parts


# --- matching ---------------------------------------------------------------------------------------------

@dataclass
class Match:
    object_id: int
    name: str
    proposal: int                 # index into the proposals
    cost: float                   # this object's share of the assignment's cost
    runner_up: Optional[int]      # the proposal of the best assignment that gives this object another one
    margin: float                 # how much worse that assignment is (inf when there is none)
    ambiguous: bool


class Matcher(Protocol):
    name: str

    def attach_features(self, frame: np.ndarray, segments: Sequence[Segment]) -> None:
        """Give each segment of ``frame`` whatever the matcher compares beyond geometry (nothing for geometry)."""

    def match(self, references: Sequence[Segment], proposals: Sequence[Segment]) -> Tuple[List[int], List[float],
                                                                                           List[Optional[int]],
                                                                                           List[float]]:
        """(proposal per reference, cost per reference, runner-up per reference, margin per reference)."""


def _log_ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(a, 1e-3) / np.maximum(b, 1e-3))


class GeometryMatcher:
    """Joint assignment on metric size, relative size, footprint shape and (weakly) colour."""
    name = "geometry"

    def attach_features(self, frame: np.ndarray, segments: Sequence[Segment]) -> None:
        """Geometry and colour are measured with the segments; nothing to add."""

    def unary_costs(self, references: Sequence[Segment], proposals: Sequence[Segment]) -> np.ndarray:
        cost = np.zeros((len(references), len(proposals)))
        for i, r in enumerate(references):
            for j, p in enumerate(proposals):
                size = np.abs(_log_ratio(p.dimensions, r.dimensions)).sum()
                shape = abs(p.fill - r.fill) / FILL_SCALE
                colour = min(float(np.linalg.norm(p.chroma - r.chroma)) / COLOUR_SCALE, 1.0)
                cost[i, j] = W_SIZE * size + W_SHAPE * shape + W_COLOUR * colour + (
                    0.0 if p.origin == "segment" else W_ALTERNATIVE)
        return cost

    def match(self, references, proposals):
        n, m = len(references), len(proposals)
        if m < n:
            raise ValueError(f"correspondence: {m} candidate object(s) stand on the table, the annotation has {n}")
        unary = self.unary_costs(references, proposals)
        ref_dims = np.log(np.maximum([r.dimensions for r in references], 1e-3))
        prop_dims = np.log(np.maximum([p.dimensions for p in proposals], 1e-3))
        flat = np.array([p.mask.reshape(-1) for p in proposals], np.float32)
        sizes = flat.sum(1)
        shared = flat @ flat.T
        # Readings of the same pixels (more than a sliver: alternative readings share edges with the segments).
        overlapping = shared > 0.1 * np.minimum(sizes[:, None], sizes[None, :])
        similar = shared / np.maximum(sizes[:, None] + sizes[None, :] - shared, 1) > 0.5   # IoU > 0.5
        np.fill_diagonal(similar, True)
        assignments = np.array(list(itertools.permutations(range(m), n)), int)       # (A, n)
        for a, b in itertools.combinations(range(n), 2):   # no pixel goes to two objects
            assignments = assignments[~overlapping[assignments[:, a], assignments[:, b]]]
        if not len(assignments):
            raise ValueError(f"correspondence: no {n} separate candidate objects stand on the table")
        per_object = unary[np.arange(n), assignments]                                # (A, n)
        for a, b in itertools.combinations(range(n), 2):
            changed = (prop_dims[assignments[:, a]] - prop_dims[assignments[:, b]]) - (ref_dims[a] - ref_dims[b])
            relative = W_RELATIVE * np.abs(changed).sum(-1)
            per_object[:, a] += relative / 2
            per_object[:, b] += relative / 2
        total = per_object.sum(1)
        best = int(np.argmin(total))
        chosen = assignments[best]
        runner_up, margin = [], []
        for i in range(n):
            other = ~similar[chosen[i], assignments[:, i]]     # another object, not another reading of this one
            if not other.any():
                runner_up.append(None)
                margin.append(float("inf"))
                continue
            k = int(np.flatnonzero(other)[np.argmin(total[other])])
            runner_up.append(int(assignments[k, i]))
            margin.append(float(total[k] - total[best]))
        return [int(c) for c in chosen], [float(c) for c in per_object[best]], runner_up, margin


# --- the whole call -----------------------------------------------------------------------------------------

@dataclass
class CorrespondenceResult:
    labels: np.ndarray                      # (H, W) uint8 in the reference's ids (robot included when found)
    names: List[str]
    matches: List[Match]
    proposals: List[Segment]
    references: List[Segment]
    robot_id: Optional[int]
    timings_ms: Dict[str, float] = field(default_factory=dict)
    proposal_source: str = DepthProposals.name
    matcher: str = GeometryMatcher.name

    @property
    def ambiguous(self) -> List[str]:
        return [m.name for m in self.matches if m.ambiguous]

    def summary(self) -> Dict:
        return {"proposal_source": self.proposal_source, "matcher": self.matcher,
                "proposals": sum(p.origin == "segment" for p in self.proposals),
                "alternative_readings": sum(p.origin != "segment" for p in self.proposals),
                "ambiguous": self.ambiguous,
                "matches": [{"id": m.object_id, "name": m.name, "proposal": m.proposal, "cost": round(m.cost, 3),
                             "runner_up": m.runner_up, "margin": None if not np.isfinite(m.margin)
                             else round(m.margin, 3), "ambiguous": m.ambiguous,
                             "segment": {**self.proposals[m.proposal].summary(),
                                         "origin": self.proposals[m.proposal].origin}} for m in self.matches],
                "timings_ms": {k: round(v, 1) for k, v in self.timings_ms.items()}}

    def describe(self) -> str:
        lines = []
        for m in self.matches:
            line = f"{m.name}: proposal {m.proposal} (cost {m.cost:.2f}"
            line += f", next best {m.runner_up} +{m.margin:.2f})" if m.runner_up is not None else ")"
            if m.ambiguous:
                line += " AMBIGUOUS"
            lines.append(line)
        return "; ".join(lines)


def reference_segments(frame: np.ndarray, depth_m: np.ndarray, labels: np.ndarray, intrinsics: CameraIntrinsics,
                       object_ids: Sequence[int], *, T_base_camera: Optional[np.ndarray] = None) -> List[Segment]:
    """The annotated objects measured in their own frame (the plane fitted to the unannotated pixels)."""
    geometry = scene_geometry(depth_m, intrinsics, exclude=labels > 0, T_base_camera=T_base_camera)
    lab = cv2.cvtColor(frame, cv2.COLOR_RGB2LAB)
    segments = []
    for object_id in object_ids:
        segment = describe_segment(labels == object_id, lab, geometry)
        if segment is None:
            raise ValueError(f"correspondence: annotated object {object_id} has too little depth above the table "
                             f"to measure")
        segments.append(segment)
    return segments


class Correspondence:
    """The training annotation's objects found in new frames: ``find(frame, depth, intrinsics)``."""

    def __init__(self, reference_frame: np.ndarray, reference_depth_m: np.ndarray, reference_labels: np.ndarray,
                 reference_intrinsics: CameraIntrinsics, names: Sequence[str], robot_id: Optional[int], *,
                 reference_T_base_camera: Optional[np.ndarray] = None, proposals: Optional[ProposalSource] = None,
                 matcher: Optional[Matcher] = None, ambiguity_margin: float = AMBIGUITY_MARGIN) -> None:
        ids = sorted(int(i) for i in np.unique(reference_labels) if i != 0)
        self.names = list(names)
        self.robot_id = robot_id
        self.object_ids = [i for i in ids if i != robot_id]
        if not self.object_ids:
            raise ValueError("correspondence: the annotation has no object besides the robot")
        self.references = reference_segments(reference_frame, reference_depth_m, reference_labels,
                                             reference_intrinsics, self.object_ids,
                                             T_base_camera=reference_T_base_camera)
        self.proposals = proposals or DepthProposals()
        self.matcher = matcher or GeometryMatcher()
        self.matcher.attach_features(reference_frame, self.references)
        self.ambiguity_margin = float(ambiguity_margin)

    @classmethod
    def from_annotation(cls, annotation, **kwargs) -> "Correspondence":
        if annotation.depth_mm is None or annotation.camera_k is None:
            raise ValueError("annotation: no depth.png / camera_k (re-run groot_annotate on the bag)")
        frame = annotation.frame
        return cls(frame, depth_to_metres(annotation.depth_mm, "16UC1"), annotation.labels,
                   CameraIntrinsics(frame.shape[1], frame.shape[0], annotation.camera_k), annotation.names,
                   annotation.robot_id, reference_T_base_camera=annotation.T_base_camera, **kwargs)

    def find(self, frame: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, *,
             T_base_camera: Optional[np.ndarray] = None) -> CorrespondenceResult:
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"correspondence frame: expected (H, W, 3) uint8 RGB, got {frame.shape} {frame.dtype}")
        if depth_m.shape != frame.shape[:2]:
            raise ValueError(f"correspondence: frame {frame.shape[:2]} and depth {depth_m.shape}: expected one size")
        start = time.perf_counter()
        geometry = scene_geometry(depth_m, intrinsics, T_base_camera=T_base_camera)
        proposals, robot = self.proposals.propose(frame, geometry)
        proposed = time.perf_counter()
        self.matcher.attach_features(frame, proposals)
        chosen, costs, runner_up, margin = self.matcher.match(self.references, proposals)
        labels = np.zeros(frame.shape[:2], np.uint8)
        if self.robot_id is not None:
            labels[robot] = self.robot_id
        matches = []
        for k, object_id in enumerate(self.object_ids):
            labels[proposals[chosen[k]].mask] = object_id
            matches.append(Match(object_id, self.names[object_id - 1], chosen[k], costs[k], runner_up[k], margin[k],
                                 margin[k] < self.ambiguity_margin))
        done = time.perf_counter()
        return CorrespondenceResult(labels, self.names, matches, proposals, self.references,
                                    self.robot_id if self.robot_id is not None and robot.any() else None,
                                    {"proposals": 1e3 * (proposed - start), "matching": 1e3 * (done - proposed),
                                     "total": 1e3 * (done - start)}, self.proposals.name, self.matcher.name)


# --- preview ------------------------------------------------------------------------------------------------

def preview_image(reference_frame: np.ndarray, reference_labels: np.ndarray, result: CorrespondenceResult,
                  frame: np.ndarray) -> np.ndarray:
    """Reference annotation | new frame with every proposal outlined (grey) and the matches filled in the
    reference's colours (an ambiguous match outlined in red, its runner-up dashed in yellow)."""
    left = (0.5 * reference_frame + 0.5 * palette_image(reference_labels)).astype(np.uint8)
    right = (0.5 * frame + 0.5 * palette_image(result.labels)).astype(np.uint8)
    for segment in result.proposals:
        if segment.origin != "segment":   # alternative readings would hide the segments
            continue
        contours, _ = cv2.findContours(segment.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(right, contours, -1, (160, 160, 160), 1)
    for match in result.matches:
        if match.ambiguous:
            for index, colour in ((match.proposal, (255, 0, 0)), (match.runner_up, (255, 230, 0))):
                contours, _ = cv2.findContours(result.proposals[index].mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                               cv2.CHAIN_APPROX_NONE)
                cv2.drawContours(right, contours, -1, colour, 1)
    scale = max(1, 448 // max(frame.shape[:2]))
    both = np.hstack([left, np.full((frame.shape[0], 4, 3), 255, np.uint8), right])
    return cv2.resize(both, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def correspondence_folder(reference_folder, stamp_ns: int):
    """Where a correspondence result for the frame ``stamp_ns`` goes: beside the reference annotation."""
    reference_folder = Path(reference_folder)
    return reference_folder.parent / f"{reference_folder.name}_correspond_{stamp_ns}"


def save_preview(path, reference, result: CorrespondenceResult, frame: np.ndarray) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(preview_image(reference.frame, reference.labels, result, frame),
                                        cv2.COLOR_RGB2BGR))


def write_correspondence(folder, reference_folder, reference, result: CorrespondenceResult, frame: np.ndarray,
                         depth_m: np.ndarray, intrinsics: CameraIntrinsics, *, source_bag: str = "",
                         stamp_ns: int = 0, T_base_camera: Optional[np.ndarray] = None):
    """The new scene's annotation folder (``groot_annotate``'s layout, the reference's ids and names, the frame's
    depth, camera matrix and extrinsics, so VOS primes on it as on any annotation) plus ``correspondence.png``."""
    depth_mm = np.round(np.nan_to_num(depth_m, nan=0.0) * 1000).clip(0, 65535).astype(np.uint16)
    extra = {"correspondence": {"reference": str(Path(reference_folder).resolve()), **result.summary()}}
    if T_base_camera is not None:
        extra["T_base_camera"] = np.round(np.asarray(T_base_camera, float), 9).reshape(-1).tolist()
    written = write_annotation(Path(folder), frame, result.labels, result.names, source_bag=source_bag,
                               stamp_ns=stamp_ns, backend=f"correspondence ({result.proposal_source} proposals, "
                               f"{result.matcher} matching)", extra=extra, depth_mm=depth_mm,
                               intrinsics_k=intrinsics.k)
    save_preview(written / "correspondence.png", reference, result, frame)
    return written
