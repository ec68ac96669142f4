#!/usr/bin/env python3
"""How good are the masks the closed loop itself acts on? The tracker's /groot/masks against the simulator's.

    .venv/bin/python bench/loop_masks.py --task stack --setting camera-hard --clock realtime --seed 100003 --episodes 4
    .venv/bin/python bench/loop_masks.py --task stack --setting canonical --fault dropped-frames --seed 100000

Runs ``config/graphs/closed_loop_recorded.yaml`` (the shipped checkpoint, tabletop VOS primed on its annotation)
with the recorder also keeping ``/sim/masks``, then scores every recorded ``/groot/masks`` frame against the
simulator's mask with the same stamp: IoU per object over all frames and over frames with >= 50 px visible, the
first frame's, and the frames under 0.5, per episode with its outcome. Unlike ``bench/vos_bench.py`` (the tracker
replayed on expert episodes) this is the tracker inside the graph, under its load and, with ``--clock realtime``,
on the frames a free-running camera delivers. Bags go to a temporary folder (``--keep DIR`` keeps them).
Results: bench/results/loop_masks/.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from results_io import save_results

from groot_common.bags import deserialize, iter_messages
from groot_common.messages import image_to_array, stamp_to_ns
from groot_common.runtime import resolve_executable, ros_child_environment
from groot_common.tasks import FAULTS, REALTIME_FAULTS, TASKS
from groot_perception.annotation import iou
from groot_policy.evaluation import CellSpec

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 73
VISIBLE_PIXELS = 50
TOPICS = ["/groot/episode", "/groot/rgbd/color", "/groot/masks", "/sim/masks", "/groot/object_points",
          "/groot/cmd/twist", "/groot/cmd/gripper", "/joint_states", "/robot/ee_pose"]
ENDED = re.compile(r"episode \d+ ended: success=(True|False)")


def record(args, out: Path) -> list:
    """Runs the episodes as a groot_eval cell runs them (CellSpec's command), from simulator seed ``args.seed``
    with the simulator's masks published and recorded; returns their outcomes in order."""
    spec = CellSpec("loop_masks", args.task, args.setting, 0, args.episodes, f"checkpoints/{args.task}/policy.pt", "",
                    f"checkpoints/{args.task}/annotation", "tabletop",
                    sim_parameters={**(FAULTS[args.fault] if args.fault else {}), "seed": str(args.seed),
                                    "clock_mode": args.clock, "publish_sim_truth": "true"},
                    policy_parameters={"clock_mode": args.clock}, graph="config/graphs/closed_loop_recorded.yaml",
                    media_dir=str(out))
    command = spec.launch_command(resolve_executable("groot_common", "groot_launch"), REPO)
    command += ["-p", f"recorder.topics={json.dumps(TOPICS)}"]
    result = subprocess.run(command, env=ros_child_environment(domain_id=DOMAIN_ID), capture_output=True, text=True,
                            timeout=3600)
    if result.returncode != 0:
        sys.exit(f"the closed loop failed (exit {result.returncode}):\n{result.stdout[-2000:]}")
    return [m.group(1) == "True" for m in ENDED.finditer(result.stdout)]


def score(bag: Path, object_ids) -> dict:
    tracked, truth = {}, {}
    for topic, type_name, _, raw in iter_messages(bag, ["/groot/masks", "/sim/masks"]):
        msg = deserialize(raw, type_name)
        (tracked if topic == "/groot/masks" else truth)[stamp_to_ns(msg.header.stamp)] = image_to_array(msg).copy()
    stamps = sorted(set(tracked) & set(truth))
    if not stamps:
        raise SystemExit(f"{bag}: no /groot/masks frame with a /sim/masks frame of the same stamp")
    row = {"episode": bag.name, "frames": len(stamps), "truth_frames": len(truth)}
    for k in object_ids:
        ious = np.array([iou(tracked[s] == k, truth[s] == k) for s in stamps])
        visible = np.array([(truth[s] == k).sum() >= VISIBLE_PIXELS for s in stamps])
        row[f"iou_{k}"] = float(np.nanmean(ious))
        row[f"iou_visible_{k}"] = float(np.nanmean(ious[visible])) if visible.any() else float("nan")
        row[f"first_{k}"] = float(ious[0])
        row[f"under_half_{k}"] = int(np.sum(ious < 0.5))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="stack", choices=["lift", "stack"])
    parser.add_argument("--setting", default="camera-hard")
    parser.add_argument("--clock", default="realtime", choices=["lockstep", "realtime"])
    parser.add_argument("--seed", type=int, default=100000, help="simulator seed of the first episode")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--fault", choices=sorted(FAULTS),
                        help="a deployment fault, as groot_eval --fault sets it on the stand-in")
    parser.add_argument("--keep", type=Path, help="keep the bags in this folder")
    parser.add_argument("--name", help="results name (default loop_masks_TASK_SETTING_CLOCK)")
    args = parser.parse_args()
    if args.fault in REALTIME_FAULTS and args.clock != "realtime":
        parser.error(f"--fault {args.fault} needs --clock realtime")
    object_ids = TASKS[args.task].object_ids
    with tempfile.TemporaryDirectory() as scratch:
        out = args.keep or Path(scratch) / "bags"
        outcomes = record(args, out)
        bags = sorted(p for p in out.iterdir() if (p / "metadata.yaml").is_file())
        rows = [score(bag, object_ids) for bag in bags]
    for row, success in zip(rows, outcomes):
        row["success"] = success
    cell = lambda r, k: (f"{r[f'iou_{k}']:.3f} / {r[f'iou_visible_{k}']:.3f} / {r[f'first_{k}']:.2f} / "
                         f"{r[f'under_half_{k}']}")
    table = ("| episode | success | masks scored | " + " | ".join(
        f"object {k}: IoU all / >= {VISIBLE_PIXELS} px / first / frames < 0.5" for k in object_ids)
        + " |\n|---|---|---|" + "---|" * len(object_ids) + "\n")
    table += "\n".join(f"| {r['episode']} | {r.get('success', '?')} | {r['frames']} of {r['truth_frames']} | "
                       + " | ".join(cell(r, k) for k in object_ids) + " |" for r in rows)
    fault = f"_{args.fault}" if args.fault else ""
    save_results("loop_masks", args.name or f"loop_masks_{args.task}_{args.setting}_{args.clock}{fault}",
                 f"The closed loop's own masks against the simulator's ({args.task}, {args.setting}, {args.clock}"
                 f"{', ' + args.fault if args.fault else ''})",
                 table, task=args.task, setting=args.setting, clock=args.clock, fault=args.fault, seed=args.seed,
                 rows=rows)


if __name__ == "__main__":
    main()
