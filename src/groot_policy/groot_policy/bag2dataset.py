"""``groot_bag2dataset``: episode bags + an annotation folder → one HDF5 training set (robomimic layout).

    groot_bag2dataset bags/collected/stack/* --annotation annotations/stack --out data/stack.hdf5
    groot_bag2dataset BAGS... --annotation DIR --out FILE --vos oracle      # the simulator's masks (ablation)

Layout (docs/training.md): ``data/demo_i/obs/{object_points, centres, neighbourhoods, joint_states, gripper_states,
ee_pos, ee_quat}``, ``data/demo_i/actions``, ``num_samples`` per demo and ``total``; ``annotation/{frame, mask}``
with the object names; the camera intrinsics and extrinsics; provenance (source bags with SHA-256, VOS backend,
parameters, code version). The file is written under a temporary name and renamed: a failed conversion never
leaves a half file under the final name. A corrupt or truncated bag stops the conversion naming it, or with
``--skip-bad`` is skipped and reported. Episodes whose end event reports a failure are left out (``--keep-failed``).
"""

from __future__ import annotations

import argparse
import signal
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional, Sequence

import h5py
import numpy as np
from tqdm import tqdm

import groot_policy
from groot_perception.annotation import load_annotation
from groot_common.bags import BagError
from groot_perception.pointcloud import load_workspace
from groot_policy.dataset import Demo, demo_from_bag, episode_end

LOG = logging.getLogger("groot.bag2dataset")


def write_dataset(path: Path, demos: List[Demo], annotation, object_ids, backend: str, workspace, args) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    try:
        with h5py.File(temporary, "w") as f:
            data = f.create_group("data")
            for i, demo in enumerate(demos):
                group = data.create_group(f"demo_{i}")
                obs = group.create_group("obs")
                for name in ("object_points", "centres", "neighbourhoods", "joint_states", "gripper_states", "ee_pos",
                             "ee_quat"):
                    obs.create_dataset(name, data=getattr(demo, name).astype(np.float32), compression="lzf")
                if demo.rgb is not None:
                    obs.create_dataset("rgb", data=demo.rgb, compression="lzf")
                    obs.create_dataset("depth", data=demo.depth, compression="lzf")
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
                               "action_space": "OSC_POSE delta, normalized: xyz / 0.05 m, axis-angle / 0.5 rad, gripper"})
            ann = f.create_group("annotation")
            ann.create_dataset("frame", data=annotation.frame)
            ann.create_dataset("mask", data=annotation.labels)
            ann.attrs["names"] = json.dumps(annotation.names)
            ann.attrs["info"] = json.dumps(annotation.info, default=str)
            f.attrs["provenance"] = json.dumps({
                "tool": "groot_bag2dataset", "groot_policy_version": groot_policy.__version__,
                "vos_backend": backend, "annotation": str(args.annotation), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "parameters": {"num_groups": args.num_groups, "group_size": args.group_size, "seed": args.seed},
                "bags": [{"path": str(d.bag), "sha256": d.bag_sha256} for d in demos]})
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_bag2dataset", description=__doc__.split("\n")[0])
    parser.add_argument("bags", nargs="+", type=Path, help="episode bags (rosbag2 folders)")
    parser.add_argument("--annotation", type=Path, required=True, help="annotation folder (groot_annotate)")
    parser.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    parser.add_argument("--vos", choices=["tabletop", "oracle"], default="tabletop", help="VOS backend")
    parser.add_argument("--object-ids", default="", help="mask ids of the task objects (default: every annotated "
                        "id but the last, which is the robot when there are several)")
    parser.add_argument("--num-groups", type=int, default=10)
    parser.add_argument("--group-size", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep-failed", action="store_true", help="also convert episodes whose /groot/episode "
                        "end event reports success=false (left out by default: behaviour cloning copies them)")
    parser.add_argument("--keep-interrupted", action="store_true", help="also convert episodes whose recording "
                        "stopped before they ended (an end event marked interrupted; left out by default)")
    parser.add_argument("--skip-bad", action="store_true", help="skip unreadable or unusable bags and report them")
    parser.add_argument("--width", type=int, default=0, help="model resolution: crop and resize frames as rgbd_node "
                        "does (default: as recorded; the annotation must be at this size)")
    parser.add_argument("--height", type=int, default=0)
    parser.add_argument("--images", type=int, default=0, metavar="SIZE",
                        help="also store each frame as SIZE x SIZE RGB + depth (for the RGB-D baseline, e.g. 84)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    try:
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
        for bag in tqdm(args.bags, desc="bags -> demos", unit="bag"):
            try:
                end = episode_end(bag)
                if not args.keep_interrupted and end is not None and end.get("interrupted"):
                    skipped.append((bag, f"interrupted episode ({end.get('reason', 'it never ended')}; "
                                         "--keep-interrupted converts what it has)"))
                    continue
                if not args.keep_failed and end is not None and end.get("success") is False:
                    skipped.append((bag, "failed demonstration (its episode end reports success=false; --keep-failed "
                                         "converts it)"))
                    continue
                demos.append(demo_from_bag(bag, annotation, object_ids=ids, workspace=workspace, backend=args.vos,
                                           num_groups=args.num_groups, group_size=args.group_size, seed=args.seed,
                                           size=(args.width, args.height) if args.width else None,
                                           image_size=args.images))
            except (BagError, ValueError) as error:
                if not args.skip_bad:
                    sys.exit(f"groot_bag2dataset: {error} (use --skip-bad to leave it out)")
                skipped.append((bag, str(error)))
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
