"""First-frame annotation: scribbles → instance masks (weight-free GrabCut), and the annotation folder.

Scribbles (YAML, pixel coordinates of the annotated frame)::

    objects:                    # in annotation order: mask id k = k-th entry; the robot, if given, last
      - name: red cube
        positive: [[[52, 80], [60, 84], [66, 90]]]   # polylines on the object
        negative: [[[30, 60], [40, 62]]]             # optional polylines that are not this object
      - name: robot
        positive: [...]

Each object is segmented by GrabCut seeded with its positive strokes as sure foreground, every other object's
strokes and its own negative strokes as sure background, and a probable-foreground box around its strokes.
Objects earlier in the list keep contested pixels, so the robot (last) never takes an object's pixels.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import cv2
import numpy as np
import yaml

from groot_common.config_files import read_yaml

STROKE_THICKNESS = 3
GRABCUT_ITERATIONS = 5
BOX_MARGIN = 12  # pixels around an object's strokes that GrabCut may claim


@dataclass
class ObjectScribbles:
    name: str
    positive: List[np.ndarray]                       # each (N, 2) int (x, y)
    negative: List[np.ndarray] = field(default_factory=list)


def _polylines(value, where: str) -> List[np.ndarray]:
    lines = []
    for i, line in enumerate(value or []):
        points = np.asarray(line, dtype=np.int32)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 1:
            raise ValueError(f"{where}[{i}]: expected a list of [x, y] points")
        lines.append(points)
    return lines


def load_scribbles(path: Path) -> List[ObjectScribbles]:
    document = read_yaml(path, "scribbles file")
    if not isinstance(document, dict) or not isinstance(document.get("objects"), list) or not document["objects"]:
        raise ValueError(f"scribbles file {path}: expected 'objects:' with one entry per object")
    objects = []
    for k, entry in enumerate(document["objects"]):
        where = f"scribbles file {path}, objects[{k}]"
        if not isinstance(entry, dict) or not entry.get("name"):
            raise ValueError(f"{where}: expected a mapping with a name")
        positive = _polylines(entry.get("positive"), f"{where}.positive")
        if not positive:
            raise ValueError(f"{where} ({entry['name']}): expected at least one positive stroke")
        objects.append(ObjectScribbles(str(entry["name"]), positive, _polylines(entry.get("negative"),
                                                                                 f"{where}.negative")))
    return objects


def save_scribbles(path: Path, objects: Sequence[ObjectScribbles]) -> None:
    document = {"objects": [{"name": o.name, "positive": [line.tolist() for line in o.positive],
                             "negative": [line.tolist() for line in o.negative]} for o in objects]}
    Path(path).write_text(yaml.safe_dump(document, sort_keys=False))


def _draw(canvas: np.ndarray, lines: Sequence[np.ndarray], value: int) -> None:
    for line in lines:
        if len(line) == 1:
            cv2.circle(canvas, tuple(int(c) for c in line[0]), STROKE_THICKNESS, int(value), -1)
        else:
            cv2.polylines(canvas, [line.reshape(-1, 1, 2)], False, int(value), STROKE_THICKNESS)


def masks_from_scribbles(rgb: np.ndarray, objects: Sequence[ObjectScribbles],
                         iterations: int = GRABCUT_ITERATIONS) -> np.ndarray:
    """(H, W) uint8 instance mask: 0 background, k for the k-th object (1-based)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"annotation frame: expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    h, w = rgb.shape[:2]
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    labels = np.zeros((h, w), np.uint8)
    for k, obj in enumerate(objects, start=1):
        for line in obj.positive + obj.negative:
            if np.any(line < 0) or np.any(line[:, 0] >= w) or np.any(line[:, 1] >= h):
                raise ValueError(f"scribble of {obj.name!r}: points outside the {w}x{h} frame")
        seeds = np.full((h, w), cv2.GC_BGD, np.uint8)
        points = np.concatenate(obj.positive)
        x0, y0 = np.maximum(points.min(0) - BOX_MARGIN, 0)
        x1, y1 = np.minimum(points.max(0) + BOX_MARGIN, [w - 1, h - 1])
        seeds[y0:y1 + 1, x0:x1 + 1] = cv2.GC_PR_BGD
        # Probable foreground close to the strokes, probable background further out in the box.
        near = np.zeros((h, w), np.uint8)
        _draw(near, obj.positive, 1)
        near = cv2.dilate(near, np.ones((9, 9), np.uint8)) > 0
        seeds[near & (seeds == cv2.GC_PR_BGD)] = cv2.GC_PR_FGD
        others = [line for j, other in enumerate(objects, start=1) if j != k for line in other.positive]
        _draw(seeds, others + obj.negative, cv2.GC_BGD)
        _draw(seeds, obj.positive, cv2.GC_FGD)
        background_model, foreground_model = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        cv2.grabCut(bgr, seeds, None, background_model, foreground_model, iterations, cv2.GC_INIT_WITH_MASK)
        foreground = (seeds == cv2.GC_FGD) | (seeds == cv2.GC_PR_FGD)
        foreground = _component_touching(foreground, obj.positive)
        labels[foreground & (labels == 0)] = k  # earlier objects keep contested pixels
    return labels


def _component_touching(mask: np.ndarray, strokes: Sequence[np.ndarray]) -> np.ndarray:
    """Only the connected parts of ``mask`` that a positive stroke touches (drops stray islands)."""
    count, components = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    keep = set()
    for line in strokes:
        for x, y in line:
            if components[y, x] > 0:
                keep.add(int(components[y, x]))
    return np.isin(components, sorted(keep)) if keep else mask


def scribbles_from_masks(masks: np.ndarray, names: Sequence[str], rng: np.random.Generator
                         ) -> List[ObjectScribbles]:
    """Scribbles a person might draw, from ground-truth masks (the simulator's): a stroke through the inside
    of each object and a loop of negative points just outside it. A stand-in for a person, going through the
    same scribble → mask path."""
    objects = []
    for k, name in enumerate(names, start=1):
        region = (masks == k).astype(np.uint8)
        if region.sum() == 0:
            raise ValueError(f"object {k} ({name}): not visible in the annotation frame")
        # Interior points spread over the whole object (farthest-point order), joined into one stroke; a
        # large object such as the arm gets more of them, as a person would scribble along each link.
        depth_inside = cv2.distanceTransform(region, cv2.DIST_L2, 3)
        ys, xs = np.nonzero(depth_inside >= min(2.0, depth_inside.max()))
        count = int(np.clip(region.sum() / 120, 6, 40))
        chosen = [int(rng.integers(len(xs)))]
        distance = np.full(len(xs), np.inf)
        for _ in range(min(count, len(xs)) - 1):
            distance = np.minimum(distance, (xs - xs[chosen[-1]]) ** 2 + (ys - ys[chosen[-1]]) ** 2)
            chosen.append(int(np.argmax(distance)))
        dots = [np.array([[xs[i], ys[i]]], np.int32) for i in chosen]
        ring = cv2.dilate(region, np.ones((11, 11), np.uint8)) - cv2.dilate(region, np.ones((7, 7), np.uint8))
        ring[masks > 0] = 0
        ry, rx = np.nonzero(ring)
        negative = []
        if len(rx):
            chosen = rng.choice(len(rx), size=min(12, len(rx)), replace=False)
            negative = [np.array([[rx[i], ry[i]]], np.int32) for i in chosen]
        objects.append(ObjectScribbles(name, dots, negative))
    return objects


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


# --- the annotation folder ---------------------------------------------------------------------------------

def palette_image(labels: np.ndarray) -> np.ndarray:
    """A colour PNG of the labels (DAVIS-style palette) for a person to look at."""
    palette = np.array([[0, 0, 0], [220, 40, 40], [40, 180, 60], [60, 90, 230], [230, 200, 40], [200, 60, 200],
                        [60, 200, 200], [240, 240, 240]], np.uint8)
    return palette[np.minimum(labels, len(palette) - 1)]


def write_annotation(folder: Path, frame: np.ndarray, labels: np.ndarray, names: Sequence[str], *,
                     source_bag: str = "", stamp_ns: int = 0, backend: str = "grabcut", extra: Optional[Dict] = None,
                     depth_mm: Optional[np.ndarray] = None, intrinsics_k: Optional[np.ndarray] = None) -> Path:
    """Write ``frame.png``, ``mask.png`` (ids), ``mask_preview.png``, ``annotation.yaml`` and, when given, the
    frame's ``depth.png`` (16-bit mm) and camera matrix, atomically (VOS backends prime on frame + depth)."""
    extra = dict(extra or {})
    if intrinsics_k is not None:
        extra["camera_k"] = np.asarray(intrinsics_k, float).reshape(-1).tolist()
    folder = Path(folder)
    if folder.exists():
        raise FileExistsError(f"annotation folder {folder}: already exists, refusing to overwrite")
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        _write_annotation_files(staging, frame, labels, names, source_bag, stamp_ns, backend, extra)
        if depth_mm is not None:
            if depth_mm.dtype != np.uint16 or depth_mm.shape != labels.shape:
                raise ValueError(f"annotation depth: expected uint16 mm of shape {labels.shape}, got "
                                 f"{depth_mm.dtype} {depth_mm.shape}")
            cv2.imwrite(str(staging / "depth.png"), depth_mm)
        os.rename(staging, folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return folder


def _write_annotation_files(staging: Path, frame, labels, names, source_bag, stamp_ns, backend, extra) -> None:
    cv2.imwrite(str(staging / "frame.png"), frame[:, :, ::-1])
    cv2.imwrite(str(staging / "mask.png"), labels)
    preview = (0.5 * frame + 0.5 * palette_image(labels)).astype(np.uint8)
    cv2.imwrite(str(staging / "mask_preview.png"), preview[:, :, ::-1])
    document = {"objects": [{"id": k, "name": name} for k, name in enumerate(names, start=1)],
                "width": int(frame.shape[1]), "height": int(frame.shape[0]), "source_bag": source_bag,
                "stamp_ns": int(stamp_ns), "backend": backend,
                "mask_sha256": hashlib.sha256(labels.tobytes()).hexdigest(), **(extra or {})}
    (staging / "annotation.yaml").write_text(yaml.safe_dump(document, sort_keys=False))


@dataclass
class Annotation:
    frame: np.ndarray
    labels: np.ndarray
    names: List[str]
    info: Dict
    depth_mm: Optional[np.ndarray] = None

    @property
    def camera_k(self) -> Optional[np.ndarray]:
        k = self.info.get("camera_k")
        return None if k is None else np.asarray(k, float).reshape(3, 3)

    @property
    def robot_id(self) -> Optional[int]:
        """The robot's id: the object named "robot", else (the annotation convention: the robot last) the last
        id when there are several objects."""
        lowered = [n.strip().lower() for n in self.names]
        if "robot" in lowered:
            return lowered.index("robot") + 1
        return len(self.names) if len(self.names) > 1 else None

    @property
    def T_base_camera(self) -> Optional[np.ndarray]:
        """The camera pose when the annotated frame was taken (recorded by groot_annotate when the bag had it)."""
        t = self.info.get("T_base_camera")
        return None if t is None else np.asarray(t, float).reshape(4, 4)


def load_annotation(folder: Path) -> Annotation:
    folder = Path(folder)
    info = read_yaml(folder / "annotation.yaml", "annotation")
    frame = cv2.imread(str(folder / "frame.png"), cv2.IMREAD_COLOR)
    labels = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_UNCHANGED)
    if frame is None or labels is None:
        raise ValueError(f"annotation {folder}: expected frame.png and mask.png")
    names = [o["name"] for o in sorted(info["objects"], key=lambda o: o["id"])]
    depth = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED) if (folder / "depth.png").is_file() else None
    return Annotation(frame[:, :, ::-1].copy(), labels, names, info, depth)
