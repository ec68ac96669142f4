#!/usr/bin/env python3
"""Point-cloud step benchmark: one frame, two objects, 512 points each, grouping included; centroid accuracy.

Uses recorded stack episodes (``bench/data/vos/stack/<setting>``, made by bench/vos_bench.py) with the
simulator's masks, so only the back-projection is measured. Reports the step time (median, p99) and the
distance between each object's point centroid and the simulator's object position (``/sim/object_poses``), in
the canonical and camera-hard views. The point centroid is that of the *visible surface*, so it sits towards
the camera from the true centre by up to about half the object's size; the extent centre (``extent_centre``: the
midpoint of the points' trimmed extent along each base axis) is reported beside it.

    .venv/bin/python bench/pointcloud_bench.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from results_io import save_results

from groot_common import topics
from groot_common.bags import deserialize, iter_messages
from groot_common.messages import (camera_info_to_intrinsics, depth_to_metres, image_to_array, pose_to_matrix,
                                       stamp_to_ns, transform_to_matrix)
from groot_perception.pointcloud import ObjectCloudState, extent_centre, group_points, load_workspace, object_points

DATA = Path(__file__).resolve().parent / "data" / "vos" / "stack"


def frames_of(bag: Path):
    frames, extrinsics = {}, None
    wanted = [topics.CAMERA_DEPTH.name, topics.CAMERA_INFO.name, "/sim/masks", "/sim/object_poses",
              topics.SOURCE_EXTRINSICS.name]
    for topic, type_name, _, raw in iter_messages(bag, wanted):
        msg = deserialize(raw, type_name)
        if topic == topics.SOURCE_EXTRINSICS.name:
            extrinsics = transform_to_matrix(msg)[0]
            continue
        entry = frames.setdefault(stamp_to_ns(msg.header.stamp), {})
        if topic == topics.CAMERA_INFO.name:
            entry["intrinsics"] = camera_info_to_intrinsics(msg)
        elif topic == "/sim/masks":
            entry["masks"] = image_to_array(msg).copy()
        elif topic == "/sim/object_poses":
            entry["poses"] = np.stack([pose_to_matrix(p) for p in msg.poses])
        else:
            entry["depth"] = depth_to_metres(image_to_array(msg), msg.encoding)
    return [frames[s] for s in sorted(frames) if len(frames[s]) == 4], extrinsics


def main() -> None:
    workspace = load_workspace()
    rows = []
    for setting in ("canonical", "camera-hard"):
        folder = DATA / setting
        if not folder.is_dir():
            raise SystemExit(f"{folder}: missing; run bench/vos_bench.py first (it records the episodes)")
        times, errors, extent_errors = [], {1: [], 2: []}, {1: [], 2: []}
        for bag in sorted(p for p in folder.iterdir() if (p / "metadata.yaml").is_file()):
            frames, T = frames_of(bag)
            state, rng = ObjectCloudState(), np.random.default_rng(0)
            for frame in frames:
                start = time.perf_counter()
                clouds = object_points(frame["depth"], frame["masks"], frame["intrinsics"], T, [1, 2],
                                       workspace=workspace, state=state, rng=rng)
                group_points(clouds)
                times.append(time.perf_counter() - start)
                for k in (1, 2):
                    if (frame["masks"] == k).sum() >= 100:  # well visible: the centroid is meaningful
                        truth = frame["poses"][k - 1][:3, 3]
                        errors[k].append(np.linalg.norm(clouds[k - 1].mean(0) - truth))
                        extent_errors[k].append(np.linalg.norm(extent_centre(clouds[k - 1]) - truth))
        rows.append({"setting": setting, "frames": len(times), "median_ms": float(np.median(times) * 1e3),
                     "p99_ms": float(np.percentile(times, 99) * 1e3),
                     "centroid_error_mm": {k: float(np.median(v) * 1e3) for k, v in errors.items()},
                     "centroid_error_p90_mm": {k: float(np.percentile(v, 90) * 1e3) for k, v in errors.items()},
                     "extent_centre_error_mm": {k: float(np.median(v) * 1e3) for k, v in extent_errors.items()},
                     "extent_centre_error_p90_mm": {k: float(np.percentile(v, 90) * 1e3)
                                                    for k, v in extent_errors.items()}})
    cell = lambda r, key: " / ".join(f"{r[key][k]:.1f} ({r[key.replace('_mm', '_p90_mm')][k]:.1f})" for k in (1, 2))
    table = ("| view | frames | step median / p99 ms | mean of the points: error median (p90) mm, red / green cube "
             "| extent centre: error median (p90) mm |\n|---|---|---|---|---|\n" + "\n".join(
                 f"| {r['setting']} | {r['frames']} | {r['median_ms']:.2f} / {r['p99_ms']:.2f} | "
                 f"{cell(r, 'centroid_error_mm')} | {cell(r, 'extent_centre_error_mm')} |" for r in rows))
    save_results("pointcloud", "pointcloud", "Point-cloud step (2 objects x 512 points + FPS/kNN grouping) and visible-surface "
                 "centroid vs the simulator's object centre", table, rows=rows)


if __name__ == "__main__":
    main()
