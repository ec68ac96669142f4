"""``groot_annotate``: name the task's objects once, on one frame of a recorded bag.

    groot_annotate BAG --scribbles scribbles.yaml --out annotations/stack
    groot_annotate BAG --scribbles-from-sim-masks --names "red cube,green cube,robot" --out annotations/stack
    groot_annotate BAG --export-frame frame.png      # the frame to scribble on, for a drawing tool
    groot_annotate BAG ... --width 224 --height 224  # at the model resolution (as rgbd_node crops and resizes)

The frame is the first color image of the bag in which every object is visible (judged by the simulator's
masks when the bag has them, else the first frame). Scribbles become masks through the weight-free GrabCut
path (:mod:`groot_perception.annotation`); the folder holds the frame, the id mask, a preview PNG and a YAML
with the object names, the source bag and the frame's stamp.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Optional, Sequence, Tuple

import cv2
import numpy as np

from groot_common import topics
from groot_perception.annotation import (iou, load_scribbles, masks_from_scribbles, save_scribbles,
                                         scribbles_from_masks, write_annotation)
from groot_common.bags import BagError, deserialize, iter_messages
from groot_common.camera import CameraIntrinsics
from groot_perception.rgbd import RgbdFrame, crop_resize, prepare_frame
from groot_common.messages import color_image_to_rgb, image_to_array, stamp_to_ns
from groot_common.messages import transform_to_matrix

LOG = logging.getLogger("groot.annotate")
SIM_MASKS_TOPIC = topics.SIM_MASKS.name


def frame_depth_and_k(bag: Path, stamp: int) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    """The depth (16UC1 mm) and camera matrix recorded with the color frame stamped ``stamp``."""
    depth, k = None, None
    for topic, type_name, _, raw in iter_messages(bag, [topics.CAMERA_DEPTH.name, topics.CAMERA_INFO.name]):
        msg = deserialize(raw, type_name)
        if stamp_to_ns(msg.header.stamp) != stamp:
            continue
        if topic == topics.CAMERA_INFO.name:
            k = np.asarray(msg.k, float).reshape(3, 3)
        else:
            array = image_to_array(msg, source=f"{bag}:{topic}", expected_encodings=("16UC1", "32FC1"))
            depth = array.copy() if array.dtype == np.uint16 else np.round(np.nan_to_num(array) * 1000).astype(np.uint16)
        if depth is not None and k is not None:
            break
    return depth, k


def bag_extrinsics(bag: Path) -> Optional[np.ndarray]:
    """The bag's latched ``T_base_camera`` (4x4), when it recorded one."""
    names = [topics.SOURCE_EXTRINSICS.name, topics.CAMERA_EXTRINSICS.name]
    for topic, type_name, _, raw in iter_messages(bag, names):
        return transform_to_matrix(deserialize(raw, type_name), source=f"{bag}:{topic}")[0]
    return None


def first_visible_frame(bag: Path, object_count: Optional[int]) -> Tuple[np.ndarray, int, Optional[np.ndarray]]:
    """(RGB frame, stamp ns, sim masks or None) of the first frame where all ``object_count`` objects show;
    with ``object_count`` None, the bag's first color frame. Colors and masks are paired by header stamp."""
    colors, masks = {}, {}
    for topic, type_name, _, raw in iter_messages(bag, [topics.CAMERA_COLOR.name, SIM_MASKS_TOPIC]):
        msg = deserialize(raw, type_name)
        stamp = stamp_to_ns(msg.header.stamp)
        if topic == SIM_MASKS_TOPIC:
            masks[stamp] = image_to_array(msg, source=f"{bag}:{topic}").copy()
        else:
            colors[stamp] = color_image_to_rgb(msg, source=f"{bag}:{topic}").copy()
            if object_count is None:
                return colors[stamp], stamp, None
        if stamp in colors and stamp in masks:
            if all((masks[stamp] == k).sum() >= 20 for k in range(1, object_count + 1)):
                return colors[stamp], stamp, masks[stamp]
            del colors[stamp], masks[stamp]
    if object_count is not None and not masks:
        raise ValueError(f"bag {bag}: no {SIM_MASKS_TOPIC} recorded; --scribbles-from-sim-masks needs a sim bag")
    raise ValueError(f"bag {bag}: no color frame" + (f" in which all {object_count} objects are visible"
                                                     if object_count else ""))


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_annotate", description=__doc__.split("\n")[0])
    parser.add_argument("bag", type=Path, help="episode bag (rosbag2 folder)")
    parser.add_argument("--out", type=Path, help="annotation folder to create")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--scribbles", type=Path, help="scribbles YAML (see groot_perception.annotation)")
    source.add_argument("--scribbles-from-sim-masks", action="store_true",
                        help="draw scribbles from the simulator's masks (unattended sim runs)")
    parser.add_argument("--names", default="", help="comma-separated object names for --scribbles-from-sim-masks, "
                                                    "in mask-id order; name the robot last to annotate it")
    parser.add_argument("--export-frame", type=Path, help="write the chosen frame as PNG and exit")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated scribbles")
    parser.add_argument("--width", type=int, default=0, help="annotate at this model width, cropped and resized as "
                        "rgbd_node does (default: the recorded size)")
    parser.add_argument("--height", type=int, default=0, help="model height (with --width)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    try:
        names = [n.strip() for n in args.names.split(",") if n.strip()]
        if args.scribbles_from_sim_masks and not names:
            raise ValueError("--scribbles-from-sim-masks needs --names (e.g. \"red cube,green cube,robot\")")
        scribbles = load_scribbles(args.scribbles) if args.scribbles else None
        count = len(names) if args.scribbles_from_sim_masks else None
        frame, stamp, sim_masks = first_visible_frame(args.bag, count)
        depth, k = frame_depth_and_k(args.bag, stamp)
        if bool(args.width) != bool(args.height):
            raise ValueError("--width and --height go together")
        if args.width and (args.width, args.height) != (frame.shape[1], frame.shape[0]):
            if depth is None or k is None:
                raise ValueError(f"bag {args.bag}: no depth/camera_info for the annotation frame; cannot resize")
            prepared = prepare_frame(RgbdFrame(frame, depth, CameraIntrinsics(frame.shape[1], frame.shape[0], k)),
                                     args.width, args.height)
            frame, depth, k = prepared.color, prepared.depth, prepared.intrinsics.k
            if sim_masks is not None:
                sim_masks = crop_resize(sim_masks, args.width, args.height, nearest=True)
        if args.export_frame:
            cv2.imwrite(str(args.export_frame), frame[:, :, ::-1])
            print(f"frame {stamp} of {args.bag} written to {args.export_frame}")
            return
        if args.out is None or (scribbles is None and not args.scribbles_from_sim_masks):
            raise ValueError("expected --out and one of --scribbles FILE or --scribbles-from-sim-masks")
        if scribbles is None:
            scribbles = scribbles_from_masks(sim_masks, names, np.random.default_rng(args.seed))
        labels = masks_from_scribbles(frame, scribbles)
        extra = {"scribbles": "simulated from /sim/masks" if args.scribbles_from_sim_masks else str(args.scribbles)}
        extrinsics = bag_extrinsics(args.bag)
        if extrinsics is not None:  # lets a VOS backend carry what it learned to a moved camera
            extra["T_base_camera"] = np.round(extrinsics, 9).reshape(-1).tolist()
        if sim_masks is not None:
            extra["iou_vs_sim"] = {o.name: round(iou(labels == k, sim_masks == k), 4)
                                   for k, o in enumerate(scribbles, start=1)}
        folder = write_annotation(args.out, frame, labels, [o.name for o in scribbles], source_bag=str(args.bag),
                                  stamp_ns=stamp, extra=extra, depth_mm=depth, intrinsics_k=k)
        save_scribbles(folder / "scribbles.yaml", scribbles)
    except (ValueError, BagError, FileExistsError) as error:
        sys.exit(f"groot_annotate: {error}")
    for k, obj in enumerate(scribbles, start=1):
        line = f"  {k}: {obj.name:<12} {int((labels == k).sum()):6d} px"
        if "iou_vs_sim" in extra:
            line += f"   IoU vs sim {extra['iou_vs_sim'][obj.name]:.3f}"
        print(line)
    print(f"annotation written to {folder} (preview: {folder / 'mask_preview.png'})")


if __name__ == "__main__":
    main()
