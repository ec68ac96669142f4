"""``groot_bag2dataset``: episode bags + an annotation folder → one HDF5 training set (robomimic layout).

    groot_bag2dataset bags/collected/stack/* --annotation annotations/stack --out data/stack.hdf5
    groot_bag2dataset BAGS... --annotation DIR --out FILE --vos oracle      # the simulator's masks (ablation)

Layout (docs/training.md): ``data/demo_i/obs/{object_points, centres, neighbourhoods, joint_states, gripper_states,
ee_pos, ee_quat}``, ``data/demo_i/actions``, ``num_samples`` per demo and ``total``; ``annotation/{frame, mask}``
with the object names; the camera intrinsics and extrinsics; provenance (source bags with SHA-256, VOS backend,
parameters, code version). What robomimic's loaders read with their defaults too: ``data.attrs["env_args"]``,
``data/demo_i/{rewards, dones}`` (sparse: 1 on a successful episode's last step), ``data/demo_i/next_obs/*``
(HDF5 virtual datasets over ``obs``: no second copy), ``mask/{train, valid}`` filter keys, depth as (T, S, S, 1). The file is written under a temporary name and renamed: a failed conversion never
leaves a half file under the final name. A corrupt or truncated bag stops the conversion naming it, or with
``--skip-bad`` is skipped and reported. Episodes whose end event reports a failure are left out (``--keep-failed``).
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Iterator, List, Optional, Sequence, Tuple

import h5py
import numpy as np
from tqdm import tqdm

import groot_policy
from groot_perception.annotation import load_annotation
from groot_common.bags import BagError
from groot_common.files import atomic_path
from groot_common.osc import CONTROL_HZ
from groot_common.tasks import TASKS
from groot_perception.pointcloud import load_workspace
from groot_policy.dataset import Demo, add_episode_options, demo_from_bag, episode_end, left_out

LOG = logging.getLogger("groot.bag2dataset")
ACTION_SPACE = "OSC_POSE delta, normalized: xyz / 0.05 m, axis-angle / 0.5 rad, gripper"
#: robomimic's EnvType of a robosuite environment (robomimic.envs.env_base.EnvType.ROBOSUITE_TYPE); the LIBERO
#: scenes are robosuite environments too.
ROBOSUITE_ENV_TYPE = 1
#: Share of demos in robomimic's ``mask/valid`` filter key (its split_train_val_from_hdf5 default).
VALID_SHARE = 0.1
#: Thread-pool sizes the libraries read at import (OpenMP, OpenBLAS, MKL): one per conversion worker.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
OBS_KEYS = ("object_points", "centres", "neighbourhoods", "joint_states", "gripper_states", "ee_pos", "ee_quat")


def env_args(demos: List[Demo]) -> dict:
    """robomimic's ``env_args``: the environment the demos were recorded in (the stand-in's task from the
    episodes' end events; a robot with none is ``real_robot``), its controller and camera."""
    ends = [d.end_event for d in demos if d.end_event]
    tasks = sorted({e["task"] for e in ends if e.get("task")})
    settings = sorted({e["setting"] for e in ends if e.get("setting")})
    spec = TASKS.get(tasks[0]) if len(tasks) == 1 else None
    first = demos[0].intrinsics
    return {"env_name": spec.env_name if spec else (tasks[0] if len(tasks) == 1 else "real_robot"),
            "type": ROBOSUITE_ENV_TYPE,
            "env_kwargs": {"robots": ["Panda"], "controller_configs": {"type": "OSC_POSE"},
                           "control_freq": int(CONTROL_HZ), "camera_names": ["agentview"],
                           "camera_heights": int(first.height), "camera_widths": int(first.width),
                           "has_renderer": False, "has_offscreen_renderer": False, "use_camera_obs": False,
                           "reward_shaping": False, "ignore_done": True},
            "groot": {"tasks": tasks, "settings": settings, "simulator": spec.backend if spec else "",
                      "action_space": ACTION_SPACE}}


def split_train_valid(count: int, seed: int) -> tuple:
    """Demo indices of robomimic's ``mask/train`` and ``mask/valid`` (a tenth held out, at least one when there
    are two or more demos), drawn with ``seed``."""
    order = np.random.default_rng(seed).permutation(count)
    valid = int(round(count * VALID_SHARE)) or (1 if count > 1 else 0)
    return sorted(order[valid:].tolist()), sorted(order[:valid].tolist())


def write_next_obs(group: h5py.Group, names: Sequence[str], length: int) -> None:
    """``next_obs/<name>`` as virtual datasets over ``obs/<name>`` shifted by one (the last step repeated, as
    robomimic's conversion scripts do), in this file (".": valid under any later name)."""
    next_obs = group.create_group("next_obs")
    for name in names:
        source = group["obs"][name]
        layout = h5py.VirtualLayout(shape=source.shape, dtype=source.dtype)
        virtual = h5py.VirtualSource(".", source.name, shape=source.shape, dtype=source.dtype)
        if length > 1:
            layout[:length - 1] = virtual[1:]
        layout[length - 1] = virtual[length - 1]
        next_obs.create_virtual_dataset(name, layout)


def write_dataset(path: Path, demos: List[Demo], annotation, object_ids, backend: str, workspace, args) -> None:
    with atomic_path(path) as temporary, h5py.File(temporary, "w") as f:
        data = f.create_group("data")
        for i, demo in enumerate(demos):
            group = data.create_group(f"demo_{i}")
            obs = group.create_group("obs")
            for name in OBS_KEYS:
                obs.create_dataset(name, data=getattr(demo, name).astype(np.float32), compression="lzf")
            if demo.rgb is not None:
                obs.create_dataset("rgb", data=demo.rgb, compression="lzf")
                obs.create_dataset("depth", data=demo.depth[..., None], compression="lzf")   # (T, S, S, 1)
            write_next_obs(group, list(obs), len(demo.actions))
            length = len(demo.actions)
            success = (demo.end_event or {}).get("success", True) is not False   # converted demos succeeded
            group.create_dataset("rewards", data=np.eye(1, length, length - 1)[0] * float(success))
            group.create_dataset("dones", data=np.eye(1, length, length - 1, dtype=np.int64)[0])
            group.create_dataset("actions", data=demo.actions)
            group.create_dataset("stamps_ns", data=demo.stamps)
            group.attrs.update({"num_samples": len(demo.actions), "source_bag": str(demo.bag),
                                "source_bag_sha256": demo.bag_sha256, "skipped_idle_frames": demo.skipped_idle,
                                "reused_point_frames": json.dumps(demo.reused_points),
                                "camera_k": demo.intrinsics.k, "T_base_camera": demo.T_base_camera})
        data.attrs.update({"total": int(sum(len(d.actions) for d in demos)), "num_demos": len(demos),
                           "object_ids": list(object_ids),
                           "object_names": json.dumps([annotation.names[i - 1] for i in object_ids]),
                           "workspace_min": list(workspace.minimum), "workspace_max": list(workspace.maximum),
                           "action_space": ACTION_SPACE, "env_args": json.dumps(env_args(demos))})
        train, valid = split_train_valid(len(demos), args.seed)
        for key, indices in (("train", train), ("valid", valid)):
            f.create_dataset(f"mask/{key}", data=np.array([f"demo_{i}" for i in indices], dtype="S"))
        ann = f.create_group("annotation")
        ann.create_dataset("frame", data=annotation.frame)
        ann.create_dataset("mask", data=annotation.labels)
        ann.attrs["names"] = json.dumps(annotation.names)
        ann.attrs["info"] = json.dumps(annotation.info, default=str)
        f.attrs["provenance"] = json.dumps({
            "tool": "groot_bag2dataset", "groot_policy_version": groot_policy.__version__,
            "vos_backend": backend, "annotation": str(args.annotation), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "parameters": {"num_groups": args.num_groups, "group_size": args.group_size, "seed": args.seed,
                           "robot_model": args.robot_model},
            "bags": [{"path": str(d.bag), "sha256": d.bag_sha256} for d in demos]})


def convert_bag(bag: Path, args, annotation, object_ids, workspace) -> Tuple[Path, Optional[Demo], Optional[str],
                                                                              Optional[str]]:
    """(bag, demo, why it was left out, what was wrong with it): one bag, in this process or a worker."""
    try:
        end = episode_end(bag)
        reason = left_out(end, args.keep_failed, args.keep_interrupted)
        if reason is not None:
            return bag, None, reason, None
        demo = demo_from_bag(bag, annotation, object_ids=object_ids, workspace=workspace, backend=args.vos,
                             num_groups=args.num_groups, group_size=args.group_size, seed=args.seed,
                             size=(args.width, args.height) if args.width else None, image_size=args.images,
                             robot_model=args.robot_model)
        demo.end_event = end
        return bag, demo, None, None
    except (BagError, ValueError) as error:
        return bag, None, None, str(error)


def _worker_start() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's to handle: it stops the pool


def converted_bags(args, annotation, object_ids, workspace) -> Iterator[Tuple]:
    """:func:`convert_bag` of every bag, in the order given, ``args.workers`` at a time. Each bag's conversion
    depends on nothing but the bag and the options, so the set is the same whatever the number of workers."""
    progress = dict(desc="bags -> demos", unit="bag", total=len(args.bags))
    if args.workers == 1:
        yield from tqdm((convert_bag(bag, args, annotation, object_ids, workspace) for bag in args.bags), **progress)
        return
    # One thread per worker: two workers on two cores must not each start a BLAS / OpenCV pool (spawned workers
    # read these when they import numpy and cv2).
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
    pool = ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_start)
    try:
        jobs = [pool.submit(convert_bag, bag, args, annotation, object_ids, workspace) for bag in args.bags]
        for job in tqdm(jobs, **progress):
            yield job.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_bag2dataset", description=__doc__.split("\n")[0])
    parser.add_argument("bags", nargs="+", type=Path, help="episode bags (rosbag2 folders)")
    parser.add_argument("--annotation", type=Path, required=True, help="annotation folder (groot_annotate)")
    parser.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    parser.add_argument("--vos", choices=["tabletop", "oracle"], default="tabletop", help="VOS backend")
    parser.add_argument("--robot-model", choices=["none", "panda"], default="none", help="tell the tabletop "
                        "tracker the arm's pixels from the recorded joint states (vos_node robot_model)")
    parser.add_argument("--object-ids", default="", help="mask ids of the task objects (default: every annotated "
                        "id but the last, which is the robot when there are several)")
    parser.add_argument("--num-groups", type=int, default=10, help="point groups per object and frame (the "
                        "model's tokens; the policy_node's num_groups must match)")
    parser.add_argument("--group-size", type=int, default=64, help="points per group (nearest neighbours of each "
                        "group centre)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the point sampling and of the train / valid "
                        "split (mask/train, mask/valid)")
    add_episode_options(parser)   # --width / --height: the annotation must be at this size
    parser.add_argument("--workers", type=int, default=1, help="bags converted in this many processes at once "
                        "(the same training set as one; e.g. the number of cores)")
    parser.add_argument("--images", type=int, default=0, metavar="SIZE",
                        help="also store each frame as SIZE x SIZE RGB + depth (for the RGB-D baseline, e.g. 84)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    try:
        if not 1 <= args.workers <= 256:
            raise ValueError(f"--workers {args.workers}: expected 1..256 processes")
        annotation = load_annotation(args.annotation)
        ids = [int(i) for i in args.object_ids.split(",") if i] or (
            list(range(1, len(annotation.names))) if len(annotation.names) > 1 else [1])
        workspace = load_workspace()
    except ValueError as error:
        sys.exit(f"groot_bag2dataset: {error}")
    # Ctrl-C (or kill -INT, also of a job a shell started in the background with SIGINT ignored) stops the
    # conversion with nothing written under --out, instead of being ignored or ending in a traceback.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        demos, skipped, started = [], [], time.monotonic()
        for bag, demo, reason, error in converted_bags(args, annotation, ids, workspace):
            if error is not None:
                if not args.skip_bad:
                    sys.exit(f"groot_bag2dataset: {error} (or --skip-bad to leave the bag out)")
                skipped.append((bag, error))
            elif reason is not None:
                skipped.append((bag, reason))
            else:
                demos.append(demo)
        if not demos:
            sys.exit("groot_bag2dataset: no usable demo")
        write_dataset(args.out, demos, annotation, ids, args.vos, workspace, args)
    except KeyboardInterrupt:
        sys.exit(f"groot_bag2dataset: interrupted; {args.out} not written")
    wall = time.monotonic() - started
    frames = sum(len(d.actions) for d in demos)
    print(f"\n| demos | frames | skipped idle | bags skipped | wall s | x real time (20 Hz) |\n|---|---|---|---|---|---|\n"
          f"| {len(demos)} | {frames} | {sum(d.skipped_idle for d in demos)} | {len(skipped)} | {wall:.1f} | "
          f"{frames / 20.0 / wall:.1f} |")
    for bag, reason in skipped:
        print(f"skipped {bag}: {reason}")
    print(f"dataset written to {args.out} (VOS: {args.vos})")


if __name__ == "__main__":
    main()
