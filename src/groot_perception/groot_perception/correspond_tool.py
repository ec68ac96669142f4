"""``groot_correspond``: annotate a new scene from the training annotation, without scribbling again.

    groot_correspond BAG --annotation annotations/stack             # the new scene's first frame
    groot_correspond BAG --annotation annotations/stack --out annotations/stack_mug2
    groot_correspond BAG --annotation annotations/stack --accept-ambiguous
    groot_correspond BAG --annotation annotations/stack --matcher dinov2 --dinov2-checkpoint dinov2_vitb14_pretrain.pth

The bag's first color frame (with its depth, camera matrix and extrinsics, cropped and resized to the
annotation's size as ``rgbd_node`` does) goes through the weight-free correspondence model
(:mod:`groot_perception.correspondence`). The result is a new annotation folder in the same ids and names —
by default beside the original, ``<annotation>_correspond_<stamp>`` — with ``correspondence.png`` (reference |
new frame, every proposal outlined) and what was matched to what in ``annotation.yaml``. When an object has two
equally good candidates nothing is written (exit 3) unless ``--accept-ambiguous``; the preview is still saved
next to where the folder would go, so a person can see the candidates.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Optional, Sequence

from groot_perception.annotate_tool import bag_extrinsics, first_visible_frame, frame_depth_and_k
from groot_perception.annotation import load_annotation
from groot_common.bags import BagError
from groot_common.camera import CameraIntrinsics
from groot_perception.correspondence import Correspondence, correspondence_folder, save_preview, write_correspondence
from groot_perception.matchers import MATCHERS, make_matcher
from groot_common.messages import depth_to_metres
from groot_perception.rgbd import RgbdFrame, prepare_frame

EXIT_AMBIGUOUS = 3


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="groot_correspond", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("bag", type=Path, help="a bag of the new scene (rosbag2 folder); its first frame is used")
    parser.add_argument("--annotation", type=Path, required=True, help="the training annotation (groot_annotate)")
    parser.add_argument("--out", type=Path, help="folder to create (default: beside the annotation)")
    parser.add_argument("--accept-ambiguous", action="store_true",
                        help="write the best guess even when an object has two equally good candidates")
    parser.add_argument("--matcher", default="geometry", choices=MATCHERS,
                        help="geometry (weight-free) or dinov2 (adds DINOv2 features from --dinov2-checkpoint)")
    parser.add_argument("--dinov2-checkpoint", default="", help="local facebookresearch/dinov2 state dict")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    try:
        reference = load_annotation(args.annotation)
        model = Correspondence.from_annotation(reference, matcher=make_matcher(args.matcher, args.dinov2_checkpoint))
        frame, stamp, _ = first_visible_frame(args.bag, None)
        depth_mm, k = frame_depth_and_k(args.bag, stamp)
        if depth_mm is None or k is None:
            raise ValueError(f"bag {args.bag}: no depth / camera_info recorded with the first color frame")
        width, height = reference.frame.shape[1], reference.frame.shape[0]
        prepared = prepare_frame(RgbdFrame(frame, depth_mm, CameraIntrinsics(frame.shape[1], frame.shape[0], k)),
                                 width, height)
        depth_m = depth_to_metres(prepared.depth, "16UC1")   # frame_depth_and_k gives millimetres
        extrinsics = bag_extrinsics(args.bag)
        result = model.find(prepared.color, depth_m, prepared.intrinsics, T_base_camera=extrinsics)
        out = args.out or correspondence_folder(args.annotation, stamp)
        print(result.describe())
        if result.ambiguous and not args.accept_ambiguous:
            preview = out.parent / f"{out.name}_ambiguous.png"
            save_preview(preview, reference, result, prepared.color)
            print(f"groot_correspond: ambiguous: {', '.join(result.ambiguous)} each have two equally good "
                  f"candidates (outlined red and yellow in {preview}); nothing written. Move a distractor away "
                  f"and record again, annotate this scene with groot_annotate, or pass --accept-ambiguous",
                  file=sys.stderr)
            return EXIT_AMBIGUOUS
        folder = write_correspondence(out, args.annotation, reference, result, prepared.color, depth_m,
                                      prepared.intrinsics, source_bag=str(args.bag), stamp_ns=stamp,
                                      T_base_camera=extrinsics)
    except (ValueError, BagError, FileExistsError) as error:
        print(f"groot_correspond: {error}", file=sys.stderr)
        return 2
    print(f"annotation written to {folder} (preview: {folder / 'correspondence.png'}; "
          f"{result.timings_ms['total']:.0f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
