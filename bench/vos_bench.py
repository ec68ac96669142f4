#!/usr/bin/env python3
"""VOS quality and speed over recorded sim episodes in every generalization setting.

Episodes are collected through the real graph (``make collect``-style: bridge + expert + recorder) into
``bench/data/vos/<task>/<setting>/`` the first time, then reused. Each backend is primed with the first frame
and its simulator mask (measuring the tracker itself), steps through the whole episode (grasp and carry
included), and is scored per object by IoU against ``/sim/masks``: the mean over all frames, and over frames
where the object shows at least 50 pixels. Speed: frames per second at 224×224 and at 640×480 (frames upscaled).
Results: bench/results/vos/vos.{json,md} and vos_overlays.png.

``--prime annotation`` primes the tracker as every closed loop does instead: on the shipped training annotation
(``checkpoints/<task>/annotation``, a canonical frame, no clutter), carried into the episode's camera pose, the
objects searched for over the table; every frame is scored, the first included, and the first frame gives the
correct-object rate: the share of (episode, object) primings whose first mask overlaps the object's true mask
with IoU >= 0.5 (not a look-alike's, not nothing). As in vos_node, an episode whose objects' colours are not
on the table is primed through the correspondence model instead (``groot_perception.vos.priming``; the table
counts those episodes and times the first frame); ``--colour-only`` leaves that out (vos_node
``correspond_new_instances:=false``). Frames per second are over the frames after the first. Results:
vos_annotation.*.

    .venv/bin/python bench/vos_bench.py [--episodes 3] [--tasks stack pick_place_can] [--settings ...]
        [--prime first-frame|annotation] [--colour-only] [--name NAME]
    .venv/bin/python bench/vos_bench.py --tasks lift stack --settings lookalike-clutter --prime annotation \
        --episodes 10 --name vos_lookalike [--seed 600] [--sim lookalike_delta_e=10 lookalikes=6]
    .venv/bin/python bench/vos_bench.py --tasks libero_moka_pot --settings canonical camera-easy camera-hard \
        --name vos_libero
"""

from __future__ import annotations

import argparse
import functools
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from results_io import results_dir, save_results
from tqdm import tqdm

from groot_common import topics
from groot_perception.annotation import iou, load_annotation, palette_image
from groot_common.bags import deserialize, iter_messages
from groot_common.messages import (camera_info_to_intrinsics, depth_to_metres, image_to_array, joint_positions,
                                       stamp_to_ns, transform_to_matrix)
from groot_common.runtime import resolve_executable, ros_child_environment
from groot_common.osc import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
from groot_perception.robot_model import gripper_in_camera, robot_mask
from groot_perception.correspondence import Correspondence
from groot_perception.vos.priming import first_frame
from groot_perception.vos.tabletop import TabletopVos, tabletop_from_annotation

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "bench" / "data" / "vos"
SETTINGS = ["canonical", "background-easy", "background-hard", "camera-easy", "camera-hard", "new-object"]
VISIBLE_PIXELS = 50
FIRST_FRAME_IOU = 0.5     # a first mask at least this close to the object's true mask found the right object


def collect(task: str, setting: str, episodes: int, domain_id: int, seed: int = 500, sim=()) -> Path:
    """Episodes of ``setting`` (``sim``: sim_bridge parameter overrides, KEY=VALUE) from simulator seed ``seed``
    on, recorded once into their own folder."""
    name = setting + (f"-seed{seed}" if seed != 500 else "") + "".join(f"-{item.replace('=', '')}" for item in sim)
    out = DATA / task / name
    if out.is_dir() and len([p for p in out.iterdir() if (p / "metadata.yaml").is_file()]) >= episodes:
        return out
    command = [resolve_executable("groot_common", "groot_launch"), str(REPO / "config/graphs/collect.yaml"),
               "-p", f"sim_bridge.task={task}", "-p", f"expert_teleop.task={task}", "-p",
               f"sim_bridge.episodes={episodes}", "-p", f"sim_bridge.setting={setting}", "-p",
               f"sim_bridge.seed={seed}", "-p", f"recorder.output_dir={out}"]
    command += [arg for item in sim for arg in ("-p", f"sim_bridge.{item}")]
    result = subprocess.run(command, env=ros_child_environment(domain_id=domain_id), capture_output=True, text=True,
                            timeout=3600)
    if result.returncode != 0:
        sys.exit(f"collection failed for {task}/{setting}:\n{result.stdout[-2000:]}")
    return out


def load_frames(bag: Path):
    frames = {}
    wanted = [topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name, topics.CAMERA_INFO.name, "/sim/masks",
              topics.SOURCE_EXTRINSICS.name, topics.JOINT_STATES_TOPIC.name]
    camera = None
    for topic, type_name, _, raw in iter_messages(bag, wanted):
        msg = deserialize(raw, type_name)
        if topic == topics.SOURCE_EXTRINSICS.name:
            camera, _, _ = transform_to_matrix(msg, source=f"{bag} {topic}")   # T_base_camera
            continue
        entry = frames.setdefault(stamp_to_ns(msg.header.stamp), {})
        if topic == topics.JOINT_STATES_TOPIC.name:   # the stand-in stamps them with the frame's stamp
            entry["joints"] = (joint_positions(msg, ARM_JOINT_NAMES, source=f"{bag} {topic}"),
                               joint_positions(msg, FINGER_JOINT_NAMES, source=f"{bag} {topic}"))
        elif topic == topics.CAMERA_INFO.name:
            entry["intrinsics"] = camera_info_to_intrinsics(msg)
        elif topic == "/sim/masks":
            entry["truth"] = image_to_array(msg).copy()
        elif topic == topics.CAMERA_DEPTH.name:
            entry["depth"] = depth_to_metres(image_to_array(msg), msg.encoding)
        else:
            entry["rgb"] = image_to_array(msg).copy()
    return [frames[s] for s in sorted(frames) if len(frames[s]) == 5], camera


def robot_pixels(frame, camera, use: bool):
    """The robot's pixels from its joint states (``--robot-model``), else None."""
    return robot_mask(frame["depth"], frame["intrinsics"], camera, *frame["joints"]) if use else None


def robot_view(frame, camera, use: bool) -> dict:
    """What vos_node's robot model tells the tracker of a frame (``--robot-model``): the arm's pixels and where the
    hand grips; nothing without."""
    if not use:
        return {}
    return {"robot_pixels": robot_pixels(frame, camera, use), "gripper": gripper_in_camera(camera, *frame["joints"])}


def evaluate(frames, object_ids, annotation=None, camera=None, use_robot_model=False, correspondence=None):
    """IoU per object over the episode; primed on its first frame's true mask, or on ``annotation`` (then
    carried into ``camera``, the episode's T_base_camera, and every frame scored), as vos_node does: the first
    frame searched by colour, and primed by ``correspondence`` instead where an object's colours are not on the
    table (:mod:`groot_perception.vos.priming`). Also returns the scored frames, which ``outputs`` follow, the
    first frame's time (s) and whether the correspondence primed it. ``use_robot_model``: the tracker is told which
    pixels the arm's joint states put the arm on and where its hand grips (timed with it). ``times``: the frames after the first."""
    scores = {k: [] for k in object_ids}
    visible = {k: [] for k in object_ids}
    times, outputs = [], []
    first = frames[0]
    start = time.perf_counter()
    if annotation is not None:
        primed = first_frame(tabletop_from_annotation(annotation, camera), correspondence, first["rgb"],
                             first["depth"], first["intrinsics"], T_base_camera=camera,
                             robot_pixels=robot_pixels(first, camera, use_robot_model))
        vos, scored, outputs = primed.vos, frames, [primed.mask]
        by_correspondence = primed.correspondence is not None
    else:
        vos = TabletopVos()
        vos.reset(first["rgb"], first["depth"], first["truth"], intrinsics=first["intrinsics"])
        scored, by_correspondence = frames[1:], False
    first_s = time.perf_counter() - start
    for frame in scored[len(outputs):]:
        start = time.perf_counter()
        out = vos.step(frame["rgb"], frame["depth"], **robot_view(frame, camera, use_robot_model))
        times.append(time.perf_counter() - start)
        outputs.append(out)
    for frame, out in zip(scored, outputs):
        for k in object_ids:
            score = iou(out == k, frame["truth"] == k)
            scores[k].append(score)
            if (frame["truth"] == k).sum() >= VISIBLE_PIXELS:
                visible[k].append(score)
    return scores, visible, times, outputs, scored, first_s, by_correspondence


def speed_at(frames, width, height, repeats=60):
    """Frames per second of the tracker on frames resized to ``width``×``height``."""
    def scale(f):
        k = f["intrinsics"].resized(width, height)
        return (cv2.resize(f["rgb"], (width, height), interpolation=cv2.INTER_LINEAR),
                cv2.resize(f["depth"], (width, height), interpolation=cv2.INTER_NEAREST),
                cv2.resize(f["truth"], (width, height), interpolation=cv2.INTER_NEAREST), k)
    scaled = [scale(f) for f in frames[: repeats + 1]]
    vos = TabletopVos()
    vos.reset(scaled[0][0], scaled[0][1], scaled[0][2], intrinsics=scaled[0][3])
    times = []
    for rgb, depth, _, _ in scaled[1:]:
        start = time.perf_counter()
        vos.step(rgb, depth)
        times.append(time.perf_counter() - start)
    return 1.0 / float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--tasks", nargs="+", default=["stack", "pick_place_can"])
    parser.add_argument("--settings", nargs="+", default=SETTINGS)
    parser.add_argument("--prime", choices=("first-frame", "annotation"), default="first-frame",
                        help="prime on each episode's first true mask, or on checkpoints/<task>/annotation")
    parser.add_argument("--colour-only", action="store_true",
                        help="--prime annotation without the correspondence model for new instances (vos_node "
                             "correspond_new_instances false)")
    parser.add_argument("--robot-model", action="store_true",
                        help="tell the tracker the arm's pixels from its joint states (groot_perception.robot_model)")
    parser.add_argument("--seed", type=int, default=500,
                        help="the first episode's simulator seed (500: the episodes the tracker was tuned on)")
    parser.add_argument("--sim", nargs="*", default=[], metavar="KEY=VALUE",
                        help="sim_bridge parameters on top of the setting, e.g. lookalike_delta_e=10 lookalikes=6")
    parser.add_argument("--name", default=None,
                        help="results name under bench/results/vos/ (default: vos, or vos_annotation with "
                             "--prime annotation); e.g. vos_libero for the LIBERO tasks")
    args = parser.parse_args()
    annotations = {}
    if args.prime == "annotation":
        for task in args.tasks:
            folder = REPO / "checkpoints" / task / "annotation"
            if not folder.is_dir():
                sys.exit(f"--prime annotation: no annotation for task {task!r} at {folder} (shipped for lift, stack)")
            annotations[task] = load_annotation(folder)
    correspondences = {} if args.prime != "annotation" or args.colour_only else {   # made once, when first needed
        task: functools.cache(functools.partial(Correspondence.from_annotation, annotation))
        for task, annotation in annotations.items()}
    rows, overlays = [], []
    jobs = [(t, s) for t in args.tasks for s in args.settings]
    for index, (task, setting) in enumerate(tqdm(jobs, desc="collect + evaluate")):
        folder = collect(task, setting, args.episodes, 140 + index, args.seed, args.sim)
        bags = sorted(p for p in folder.iterdir() if (p / "metadata.yaml").is_file())[: args.episodes]
        per_object, per_object_visible, all_times, first_correct, first_times, by_shape = {}, {}, [], [], [], 0
        for bag in bags:
            frames, camera = load_frames(bag)
            object_ids = [k for k in np.unique(frames[0]["truth"]) if 0 < k < frames[0]["truth"].max()]
            scores, visible, times, outputs, scored, first_s, by_correspondence = evaluate(
                frames, object_ids, annotations.get(task), camera, args.robot_model, correspondences.get(task))
            first_times.append(first_s)
            by_shape += by_correspondence
            for k in object_ids:
                per_object.setdefault(int(k), []).extend(scores[k])
                per_object_visible.setdefault(int(k), []).extend(visible[k])
                if args.prime == "annotation":
                    first_correct.append(scores[k][0] >= FIRST_FRAME_IOU)
            all_times += times
            if bag == bags[0]:
                picks = np.linspace(0, len(outputs) - 1, 5).astype(int)[1:]  # approach, grasp, carry, place
                strip = [np.concatenate([scored[i]["rgb"], (0.5 * scored[i]["rgb"] +
                                        0.5 * palette_image(outputs[i])).astype(np.uint8)], 0) for i in picks]
                strip = np.concatenate(strip, 1)
                overlays.append((f"{task} / {setting}", cv2.resize(strip, (strip.shape[1] // 2, strip.shape[0] // 2),
                                                                    interpolation=cv2.INTER_AREA)))
        rows.append({"task": task, "setting": setting + "".join(f" {item}" for item in args.sim),
                     "seed": args.seed, "episodes": len(bags), "frames": len(all_times),
                     "iou_all": {k: float(np.mean(v)) for k, v in per_object.items()},
                     "iou_visible": {k: float(np.mean(v)) for k, v in per_object_visible.items()},
                     "iou_min": {k: float(np.min(v)) for k, v in per_object.items()},
                     "first_frame_correct": float(np.mean(first_correct)) if first_correct else None,
                     "primed_by_correspondence": by_shape,
                     "first_frame_ms_median": float(np.median(first_times) * 1e3),
                     "first_frame_ms_max": float(np.max(first_times) * 1e3),
                     "fps_224": 1.0 / float(np.median(all_times)),
                     "ms_p99_224": float(np.percentile(all_times, 99) * 1e3)})
    sample, _ = load_frames(sorted(p for p in collect(args.tasks[0], args.settings[0], args.episodes, 140,
                                                      args.seed, args.sim).iterdir()
                                   if (p / "metadata.yaml").is_file())[0])
    fps_640 = speed_at(sample, 640, 480)
    table = ("| task | setting | frames | IoU per object, all frames | IoU, frames with >= 50 px visible | "
             "first frame correct (primed by shape) | first frame ms (max) | fps 224 (p99 ms) |\n"
             "|---|---|---|---|---|---|---|---|\n")
    table += "\n".join(
        f"| {r['task']} | {r['setting']} | {r['frames']} | "
        + ", ".join(f"{v:.3f}" for v in r["iou_all"].values()) + " | "
        + ", ".join(f"{v:.3f}" for v in r["iou_visible"].values()) + " | "
        + (f"{100 * r['first_frame_correct']:.0f} % ({r['primed_by_correspondence']} of {r['episodes']})"
           if r["first_frame_correct"] is not None else "—")
        + f" | {r['first_frame_ms_median']:.0f} ({r['first_frame_ms_max']:.0f})"
        + f" | {r['fps_224']:.0f} ({r['ms_p99_224']:.1f}) |" for r in rows)
    table += f"\n\ntabletop at 640x480: {fps_640:.0f} frames/s (median)."
    name = args.name or ("vos" if args.prime == "first-frame" else "vos_annotation")
    primed = ("primed with the first frame's true mask" if args.prime == "first-frame" else
              "primed on the shipped training annotation, as in the closed loop" + (
                  ", colours only" if args.colour_only else ""))
    if args.robot_model:
        primed += "; the arm's pixels from its joint states"
    save_results("vos", name, f"Weight-free tabletop VOS vs simulator masks ({primed})", table, backend="tabletop",
                 prime=args.prime, colour_only=args.colour_only, robot_model=args.robot_model, rows=rows,
                 fps_640x480=fps_640, visible_pixels=VISIBLE_PIXELS)
    if overlays:
        width = max(o.shape[1] for _, o in overlays)
        canvas = [cv2.putText(np.pad(o, ((24, 0), (0, width - o.shape[1]), (0, 0))), title, (4, 17),
                              cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1) for title, o in overlays]
        cv2.imwrite(str(results_dir("vos") / f"{name}_overlays.png"), np.concatenate(canvas, 0)[:, :, ::-1])
        print(f"overlays: bench/results/vos/{name}_overlays.png")


if __name__ == "__main__":
    main()
