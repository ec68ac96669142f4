#!/usr/bin/env python3
"""Where a policy closes the gripper on its object: a diagnostic of closed-loop grasp failures.

Runs the policy in-process on the stand-in (no ROS graph; the simulator's masks, or ``--vos tabletop`` primed on the
annotation as vos_node is; the GMM mode) for
the given simulator seeds, and records the moment the gripper is first commanded closed: the end effector in the
object's frame (cm; x is the object's long axis in the new-object setting), the angle between the fingers'
closing axis (eef y) and the object's x axis, the finger opening, then whether the episode succeeded.

``--hold-width W`` feeds the policy a finger opening of at most W metres once it has held the gripper closed for
a few steps — a counterfactual that asks whether the opening the fingers stop at (wider on a bigger object than
on the trained one) is what keeps the policy from lifting.

    .venv/bin/python bench/grasp_probe.py --task lift --setting new-object --seeds 101000-101019 [--masked]
        [--hold-width 0.042]

Results: bench/results/grasp_probe/grasp_probe_<task>_<setting>[_hold].{json,md}.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from results_io import save_results
from tqdm import tqdm

from groot_bridge.expert import wrap, yaw_of
from groot_bridge.settings import perturbation_for
from groot_bridge.sim import SimTask
from groot_perception.annotation import load_annotation
from groot_common.camera import CameraIntrinsics
from groot_perception.pointcloud import ObjectCloudState, frame_rng, object_points
from groot_perception.vos.tabletop import tabletop_from_annotation
from groot_policy.checkpoint import load_checkpoint
from groot_policy.policy import Observation, Policy
from groot_policy.processing import gripper_opening

ROOT = Path(__file__).resolve().parents[1]
HOLD_AFTER_STEPS = 4   # --hold-width applies this many steps after the first close command


def seed_list(text: str) -> list:
    seeds = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        seeds += list(range(int(first), int(last or first) + 1))
    return seeds


def probe_episode(sim: SimTask, policy: Policy, seed: int, object_ids: list, horizon: int, hold_width,
                  annotation=None) -> dict:
    """``annotation``: track with the tabletop VOS primed on it (as vos_node does), else the simulator's masks."""
    policy.reset()
    obs = sim.reset(seed=seed)
    state, camera = ObjectCloudState(), sim.camera_pose_base()
    vos = tabletop_from_annotation(annotation, camera) if annotation is not None else None
    stray = []   # per step: share of each object's tracked pixels outside its simulator mask
    intrinsics = CameraIntrinsics(obs.depth_m.shape[1], obs.depth_m.shape[0], sim.intrinsics_matrix())
    start_yaw = yaw_of(obs.object_poses[0][:3, :3], axis=0)
    closed = None
    start_z, peak_z = obs.object_poses[0][2, 3], obs.object_poses[0][2, 3]
    for step in range(horizon):
        masks = obs.masks
        if vos is not None:
            masks = vos.step(obs.rgb, obs.depth_m, stamp_ns=step * 50_000_000)
            stray.append([float(np.mean(obs.masks[masks == k] != k)) if np.any(masks == k) else 0.0
                          for k in object_ids])
        points = object_points(obs.depth_m, masks, intrinsics, camera, object_ids, workspace=policy.workspace,
                               state=state, rng=frame_rng(0, step))
        width = gripper_opening(obs.finger_positions)
        if hold_width is not None and closed is not None and step > closed["step"] + HOLD_AFTER_STEPS:
            width = np.minimum(width, hold_width)
        action = policy.act(Observation(points, obs.joint_positions, width, ee_position=obs.ee_pose[:3, 3]))
        if action[6] > 0 and closed is None:
            target = obs.object_poses[0]
            in_object = np.linalg.inv(target) @ obs.ee_pose
            closed = {"step": step, "ee_in_object_cm": (100 * in_object[:3, 3]).round(2).tolist(),
                      "fingers_vs_object_x_deg": round(float(np.degrees(wrap(
                          yaw_of(obs.ee_pose[:3, :3], axis=1) - yaw_of(target[:3, :3], axis=0)))), 1),
                      "opening_cm": round(100 * float(gripper_opening(obs.finger_positions)[0]), 2)}
        obs = sim.step(action)
        peak_z = max(peak_z, obs.object_poses[0][2, 3])
        if obs.success:
            break
    # Whether the grasp held (the object rose) and, for stack, where the picked cube ended against the base one.
    outcome = {"lifted_cm": round(100 * float(peak_z - start_z), 1)}
    if len(obs.object_poses) > 1:
        outcome["end_vs_second_object_cm"] = (100 * (obs.object_poses[0][:3, 3]
                                                     - obs.object_poses[1][:3, 3])).round(1).tolist()
    stray_share = float(np.max(np.mean(stray, axis=0))) if stray else None
    return {"seed": seed, "success": bool(obs.success), "steps": step + 1, "stray_share": stray_share,
            "object_yaw_mod180_deg": round(float(np.degrees(start_yaw) % 180), 1), "close": closed, **outcome}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="lift", choices=("lift", "stack", "pick_place_can"))
    parser.add_argument("--setting", default="new-object")
    parser.add_argument("--seeds", default="101000-101019", help="simulator seeds, e.g. 101000-101019,102003")
    parser.add_argument("--checkpoint", type=Path, help="default: checkpoints/<task>/policy.pt")
    parser.add_argument("--masked", action="store_true", help="random group masking at inference")
    parser.add_argument("--horizon", type=int, default=150)
    parser.add_argument("--vos", choices=("oracle", "tabletop"), default="oracle",
                        help="perception: the simulator's masks, or the tabletop VOS primed on --annotation")
    parser.add_argument("--annotation", type=Path, help="default: checkpoints/<task>/annotation")
    parser.add_argument("--hold-width", type=float, help="counterfactual finger opening (m) once held closed")
    parser.add_argument("--name", help="results file name (default: from the task, setting and options)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    checkpoint = args.checkpoint or ROOT / "checkpoints" / args.task / "policy.pt"
    net, workspace, _ = load_checkpoint(checkpoint)
    resolved = Path(checkpoint).resolve()
    shown = resolved.relative_to(ROOT) if resolved.is_relative_to(ROOT) else resolved   # in the results title
    net.config = replace(net.config, mask_at_inference=args.masked)
    policy = Policy(net, workspace, sample=False, seed=0)
    sim = SimTask(args.task)
    sim.set_perturbation(perturbation_for(args.setting))
    object_ids = list(range(1, net.config.num_objects + 1))
    annotation = (load_annotation(args.annotation or ROOT / "checkpoints" / args.task / "annotation")
                  if args.vos == "tabletop" else None)
    episodes = [probe_episode(sim, policy, seed, object_ids, args.horizon, args.hold_width, annotation)
                for seed in tqdm(seed_list(args.seeds), desc="episodes")]
    sim.close()
    lines = ["| seed | success | object yaw mod 180° | close step | eef in object frame (cm) | fingers vs object x (°) "
             "| opening at close (cm) | object lifted (cm) | at the end, object − second object (cm) "
             "| tracked pixels not the object's |", "|---|---|---|---|---|---|---|---|---|---|"]
    for e in episodes:
        c = e["close"] or {}
        lines.append(f"| {e['seed']} | {'yes' if e['success'] else 'no'} | {e['object_yaw_mod180_deg']:.0f} | "
                     f"{c.get('step', '—')} | {c.get('ee_in_object_cm', '—')} | {c.get('fingers_vs_object_x_deg', '—')} "
                     f"| {c.get('opening_cm', '—')} | {e['lifted_cm']} | {e.get('end_vs_second_object_cm', '—')} | "
                     f"{'—' if e['stray_share'] is None else format(e['stray_share'], '.1%')} |")
    lines.append(f"\n{sum(e['success'] for e in episodes)} of {len(episodes)} succeeded.")
    name = args.name or (f"grasp_probe_{args.task}_{args.setting}" + ("_hold" if args.hold_width is not None else "")
                         + ("_tabletop" if args.vos == "tabletop" else "") + ("_masked" if args.masked else ""))
    save_results("grasp_probe", name, f"Grasp probe, {args.task} {args.setting}, {shown}, {'masked' if args.masked else 'unmasked'}, "
                 f"{'tabletop VOS' if annotation else 'simulator masks'}, GMM mode" + (f", finger opening held at ≤ {args.hold_width} m" if
                                                  args.hold_width is not None else ""),
                 "\n".join(lines), task=args.task, setting=args.setting, masked=args.masked, vos=args.vos,
                 hold_width=args.hold_width, episodes=episodes)


if __name__ == "__main__":
    main()
