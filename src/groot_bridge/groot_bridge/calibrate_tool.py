"""``groot_calibrate``: hand-eye calibration of the camera, written as the YAML ``rgbd_node`` reads.

    groot_calibrate board --out board.png                       # print it; measure a square, pass --square
    groot_calibrate capture --out calibration/samples           # ROS: Enter = keep (image, ee pose); q = done
    groot_calibrate solve calibration/samples --out calibration/camera.yaml [--setup eye_in_hand]
    groot_calibrate sim [--poses 20] [--seed 0]                 # the check against the stand-in's truth

A samples folder holds ``camera.yaml`` (size, K, distortion, frame) and ``samples.yaml`` (per sample: the image
file and ``T_base_ee`` as translation + quaternion x, y, z, w), so a capture can be solved again with other
settings. ``solve`` tries every OpenCV method, prints their residuals and agreement, keeps the best, checks the
intrinsics from the same detections, and refuses too few poses, too little rotation, rotation about one axis and
pairs that do not fit together (exit 1, with the reason).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Optional, Sequence

import cv2

from groot_bridge.calibration_capture import capture_samples
from groot_bridge.calibration_sim import SIM_BOARD, simulate_hand_eye
from groot_perception.calibration import (SETUPS, BoardSpec, CalibrationError, check_intrinsics, find_board,
                                          solve_hand_eye, write_calibration)
from groot_perception.calibration_samples import load_samples

LOG = logging.getLogger("groot.calibrate")
#: The stand-in check's bounds: extrinsic error against the simulator's truth.
SIM_MAX_MM, SIM_MAX_DEG = 5.0, 0.5


def board_from_args(args) -> BoardSpec:
    return BoardSpec(args.squares_x, args.squares_y, args.square, args.marker, args.dictionary)


def add_board_arguments(parser: argparse.ArgumentParser, default: BoardSpec = BoardSpec()) -> None:
    parser.add_argument("--squares-x", type=int, default=default.squares_x)
    parser.add_argument("--squares-y", type=int, default=default.squares_y)
    parser.add_argument("--square", type=float, default=default.square_m, help="square side (m), as printed")
    parser.add_argument("--marker", type=float, default=default.marker_m, help="marker side (m), as printed")
    parser.add_argument("--dictionary", default=default.dictionary)


# --- commands ---------------------------------------------------------------------------------------------------
def command_board(args) -> int:
    spec = board_from_args(args)
    cv2.imwrite(str(args.out), spec.image(args.pixels_per_square))
    print(f"{args.out}: {spec.squares_x}x{spec.squares_y} ChArUco ({spec.dictionary}); print it flat at "
          f"{spec.square_m * 1000:g} mm squares, or measure the printed square and pass --square")
    return 0


def command_solve(args) -> int:
    intrinsics, frame_id, images, poses = load_samples(Path(args.samples))
    spec = board_from_args(args)
    views = [find_board(image, intrinsics, spec) for image in images]
    result = solve_hand_eye(poses, views, args.setup, min_poses=args.min_poses)
    print("\n".join(result.summary_rows()))
    try:
        intr = check_intrinsics(views, intrinsics)
        print(f"intrinsics from the same detections: fx {intr['fx_rel']:+.2%}, fy {intr['fy_rel']:+.2%}, "
              f"cx {intr['cx_px']:+.1f} px, cy {intr['cy_px']:+.1f} px (RMS {intr['rms_px']:.2f} px)")
    except CalibrationError as error:
        print(f"intrinsics not checked: {error}")
    parent = args.base_frame if args.setup == "eye_to_hand" else args.ee_frame
    write_calibration(Path(args.out), result.transform, parent, frame_id, result)
    print(f"{result.setup}: {result.method}, {result.poses_used} of {result.poses_total} poses -> {args.out}")
    return 0


def command_sim(args) -> int:
    check = simulate_hand_eye(poses=args.poses, seed=args.seed, spec=SIM_BOARD)
    print("\n".join(check.result.summary_rows()))
    ok = check.error_mm <= SIM_MAX_MM and check.error_deg <= SIM_MAX_DEG
    i = check.intrinsics
    print(f"\nboard found in {check.views_found}/{check.poses} poses; {check.result.method}: T_base_camera "
          f"{check.error_mm:.2f} mm / {check.error_deg:.3f}° from the simulator's truth (bounds {SIM_MAX_MM:g} mm, "
          f"{SIM_MAX_DEG:g}°): {'PASS' if ok else 'FAIL'}; intrinsics fx {i['fx_rel']:+.2%}, fy {i['fy_rel']:+.2%}, "
          f"cx {i['cx_px']:+.1f} px, cy {i['cy_px']:+.1f} px")
    if args.out:
        write_calibration(Path(args.out), check.result.transform, "panda_link0", "camera_color_optical_frame",
                          check.result)
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(json.dumps({
            "poses": check.poses, "views_found": check.views_found, "seed": args.seed, "method": check.result.method,
            "error_mm": check.error_mm, "error_deg": check.error_deg, "per_method": check.result.per_method,
            "intrinsics": check.intrinsics, "pass": ok}, indent=2))
    return 0 if ok else 1


def command_capture(args) -> int:
    count = capture_samples(Path(args.out), stdin=sys.stdin, timeout_s=args.timeout)
    print(f"{count} samples in {args.out}; solve with: groot_calibrate solve {args.out} --out calibration/camera.yaml")
    return 0 if count else 1


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_calibrate", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    board = sub.add_parser("board", help="write a ChArUco board image to print")
    board.add_argument("--out", type=Path, default=Path("board.png"))
    board.add_argument("--pixels-per-square", type=int, default=200)
    add_board_arguments(board)
    solve = sub.add_parser("solve", help="solve a samples folder")
    solve.add_argument("samples", type=Path)
    solve.add_argument("--out", type=Path, default=Path("calibration/camera.yaml"))
    solve.add_argument("--setup", choices=SETUPS, default="eye_to_hand")
    solve.add_argument("--min-poses", type=int, default=15)
    solve.add_argument("--base-frame", default="panda_link0")
    solve.add_argument("--ee-frame", default="panda_hand")
    add_board_arguments(solve)
    capture = sub.add_parser("capture", help="ROS: keep (image, ee pose) pairs on Enter, q to finish")
    capture.add_argument("--out", type=Path, default=Path("calibration/samples"))
    capture.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the camera and pose")
    sim = sub.add_parser("sim", help="the check in the stand-in against its truth")
    sim.add_argument("--poses", type=int, default=20)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--out", default="", help="also write the solved calibration here")
    sim.add_argument("--report", default="", help="JSON report path")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    commands = {"board": command_board, "solve": command_solve, "sim": command_sim, "capture": command_capture}
    try:
        sys.exit(commands[args.command](args))
    except (CalibrationError, ValueError, OSError, RuntimeError) as error:
        sys.exit(f"groot_calibrate: {error}")


if __name__ == "__main__":
    main()
