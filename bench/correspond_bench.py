#!/usr/bin/env python3
"""Segmentation correspondence over new-object sim scenes: correct-match rate, mask IoU, time per call.

The reference is the training annotation (default: the shipped stack one, made by ``groot_annotate`` on a
canonical demonstration). Each scene is a fresh stack episode's first frame with new object instances — one of
the variants below, drawn per scene — 2 to 4 distractors and a camera pose drawn from canonical, camera-easy and
camera-hard; every scene is built twice, once per distractor set (``boxes``: boxes, the cubes' own category;
``mixed``: cylinders and balls). An object is **correct** when the proposal it was given overlaps its simulator
mask best of all the task objects' masks with IoU ≥ 0.5; a scene is correct when every task object is, and
**correct at IoU ≥ 0.8** (the issue's bar) when, besides, every match has IoU ≥ 0.8 with its simulator mask. Ambiguity reported by the matcher is counted on its own (whether
the reported match was right or not).

    .venv/bin/python bench/correspond_bench.py [--scenes 60] [--seed 0] [--sets boxes mixed]

Results: bench/results/correspondence/correspondence.{json,md} and correspondence_scenes.png (reference | scene,
a few scenes, failures first).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
from results_io import results_dir, save_results
from tqdm import tqdm

from groot_bridge.settings import CAMERA_EASY_YAW_DEG, CAMERA_HARD_YAW_DEG, perturbation_for
from groot_bridge.sim import SimTask
from groot_perception.annotation import iou, load_annotation
from groot_common.camera import CameraIntrinsics
from groot_perception.correspondence import Correspondence, preview_image

REPO = Path(__file__).resolve().parents[1]
VARIANTS = ("sim-new-object", "size", "colour", "shape", "all")
CAMERAS = {"canonical": (0.0, 0.0), "camera-easy": (CAMERA_EASY_YAW_DEG, 5.0), "camera-hard": (CAMERA_HARD_YAW_DEG, 10.0)}


def random_colour(rng: np.random.Generator):
    hue = rng.uniform(0, 180)
    hsv = np.uint8([[[hue, rng.uniform(150, 255), rng.uniform(140, 255)]]])
    r, g, b = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0] / 255.0
    return (float(r), float(g), float(b), 1.0)


def scene_parameters(variant: str, rng: np.random.Generator) -> dict:
    """The perturbation overrides of one new-object scene (on top of the canonical setting)."""
    if variant == "sim-new-object":   # exactly groot_eval's new-object setting
        return {f: getattr(perturbation_for("new-object"), f) for f in ("object_scale", "object_aspect", "object_rgba")}
    out = {}
    if variant in ("size", "all"):
        out["object_scale"] = float(rng.choice([rng.uniform(0.8, 0.92), rng.uniform(1.08, 1.3)]))
    if variant in ("shape", "all"):
        out["object_aspect"] = float(rng.choice([rng.uniform(0.7, 0.85), rng.uniform(1.15, 1.4)]))
    if variant in ("colour", "all"):
        out["object_rgba"] = (random_colour(rng), random_colour(rng))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--annotation", type=Path, default=REPO / "checkpoints/stack/annotation")
    parser.add_argument("--scenes", type=int, default=60, help="scenes per distractor set")
    parser.add_argument("--seed", type=int, default=0, help="scene draw seed (tuning used other seeds)")
    parser.add_argument("--sets", nargs="+", default=["mixed", "boxes"], choices=["boxes", "mixed"])
    parser.add_argument("--name", default="correspondence")
    args = parser.parse_args()
    annotation = load_annotation(args.annotation)
    # results carry no machine paths: the annotation relative to the repository where it lies inside it
    resolved = args.annotation.resolve()
    shown = str(resolved.relative_to(REPO)) if resolved.is_relative_to(REPO) else args.annotation.name
    correspondence = Correspondence.from_annotation(annotation)
    object_ids = correspondence.object_ids
    draws = np.random.default_rng(args.seed)
    scenes = []
    for index in range(args.scenes):
        variant = VARIANTS[index % len(VARIANTS)]
        camera = list(CAMERAS)[int(draws.integers(len(CAMERAS)))]
        scenes.append({"index": index, "variant": variant, "camera": camera,
                       "distractors": int(draws.integers(2, 5)), "episode_seed": 300_000 + 100 * args.seed + index,
                       "overrides": scene_parameters(variant, draws)})
    rows, previews = [], []
    for distractor_set in args.sets:
        task = SimTask("stack", width=annotation.frame.shape[1], height=annotation.frame.shape[0],
                       distractor_set=distractor_set)
        intrinsics = CameraIntrinsics(task.width, task.height, task.intrinsics_matrix())
        for scene in tqdm(scenes, desc=f"{distractor_set} distractors", unit="scene"):
            yaw, pitch = CAMERAS[scene["camera"]]
            task.set_perturbation(perturbation_for("canonical", distractors=scene["distractors"], camera_yaw_deg=yaw,
                                                   camera_pitch_deg=pitch, **scene["overrides"]))
            observation = task.reset(seed=scene["episode_seed"])
            start = time.perf_counter()
            try:
                result = correspondence.find(observation.rgb, observation.depth_m, intrinsics,
                                             T_base_camera=task.camera_pose_base())
                error = ""
            except ValueError as failure:
                result, error = None, str(failure)
            call_ms = 1e3 * (time.perf_counter() - start)
            row = {**{k: v for k, v in scene.items() if k != "overrides"}, "set": distractor_set,
                   "overrides": {k: v for k, v in scene["overrides"].items()}, "ms": call_ms, "error": error,
                   "objects": []}
            for k, object_id in enumerate(object_ids):
                truth = observation.masks == object_id
                if result is None:
                    row["objects"].append({"id": object_id, "correct": False, "iou": 0.0, "ambiguous": False})
                    continue
                chosen = result.proposals[result.matches[k].proposal].mask
                overlaps = [iou(chosen, observation.masks == other) for other in object_ids]
                value = iou(chosen, truth)
                row["objects"].append({"id": object_id, "iou": value, "ambiguous": result.matches[k].ambiguous,
                                       "correct": bool(value >= 0.5 and int(np.argmax(overlaps)) == k)})
            row["correct"] = all(o["correct"] for o in row["objects"])
            row["ambiguous"] = any(o["ambiguous"] for o in row["objects"])
            rows.append(row)
            if result is not None and len(previews) < 400:
                previews.append((row["correct"], distractor_set, scene["index"],
                                 preview_image(annotation.frame, annotation.labels, result, observation.rgb)))
        task.close() if hasattr(task, "close") else None

    lines = ["| distractors | scenes | scenes correct at IoU ≥ 0.8 | scenes correct | objects correct | "
             "mean IoU (correct) | ambiguous reported (of them wrong) | wrong, not reported | ms per call "
             "(median / p95 / max) |", "|---|---|---|---|---|---|---|---|---|"]
    summary = {}
    for distractor_set in args.sets:
        group = [r for r in rows if r["set"] == distractor_set]
        objects = [o for r in group for o in r["objects"]]
        correct = [o for o in objects if o["correct"]]
        ms = np.array([r["ms"] for r in group[1:] or group])   # the first call includes warm-up
        ambiguous = [r for r in group if r["ambiguous"]]
        silent_wrong = [r for r in group if not r["correct"] and not r["ambiguous"]]
        entry = {"scenes": len(group), "scene_rate": float(np.mean([r["correct"] for r in group])),
                 "scene_rate_iou_0.8": float(np.mean([r["correct"] and all(o["iou"] >= 0.8 for o in r["objects"])
                                                      for r in group])),
                 "object_rate": float(np.mean([o["correct"] for o in objects])),
                 "iou_at_least_0.8": float(np.mean([o["iou"] >= 0.8 for o in correct])) if correct else 0.0,
                 "mean_iou_correct": float(np.mean([o["iou"] for o in correct])) if correct else 0.0,
                 "ambiguous": len(ambiguous), "ambiguous_wrong": sum(not r["correct"] for r in ambiguous),
                 "wrong_not_reported": len(silent_wrong),
                 "ms_median": float(np.median(ms)), "ms_p95": float(np.percentile(ms, 95)), "ms_max": float(ms.max())}
        summary[distractor_set] = entry
        lines.append(f"| {distractor_set} | {entry['scenes']} | {100 * entry['scene_rate_iou_0.8']:.1f} % | "
                     f"{100 * entry['scene_rate']:.1f} % | {100 * entry['object_rate']:.1f} % | "
                     f"{entry['mean_iou_correct']:.3f} | {entry['ambiguous']} ({entry['ambiguous_wrong']}) | "
                     f"{entry['wrong_not_reported']} | {entry['ms_median']:.0f} / {entry['ms_p95']:.0f} / "
                     f"{entry['ms_max']:.0f} |")
        for variant in VARIANTS:
            sub = [r for r in group if r["variant"] == variant]
            if sub:
                entry.setdefault("by_variant", {})[variant] = float(np.mean([r["correct"] for r in sub]))
        for camera in CAMERAS:
            sub = [r for r in group if r["camera"] == camera]
            if sub:
                entry.setdefault("by_camera", {})[camera] = float(np.mean([r["correct"] for r in sub]))
    lines.append("")
    lines.append("Scene rate by variant / camera: " + "; ".join(
        f"{s}: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in {**summary[s].get("by_variant", {}),
                                                               **summary[s].get("by_camera", {})}.items())
        for s in args.sets))
    previews.sort(key=lambda p: (p[0], p[1], p[2]))
    if previews:
        shown = [p[3] for p in previews[:8]]
        cv2.imwrite(str(results_dir("correspondence") / f"{args.name}_scenes.png"), cv2.cvtColor(np.vstack(shown), cv2.COLOR_RGB2BGR))
    save_results("correspondence", args.name, f"Segmentation correspondence, stack, {args.scenes} scenes per distractor set, seed "
                 f"{args.seed}, reference {shown}", "\n".join(lines), summary=summary, rows=rows,
                 annotation=shown, seed=args.seed)


if __name__ == "__main__":
    main()
