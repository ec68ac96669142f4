#!/usr/bin/env python3
"""What an observation-to-action delay costs a policy, in-process (no ROS graph, the simulator's masks).

In lockstep the command for frame k moves the arm in the very next step. Here, as in the realtime graph, the
network acts on frame k one step later (perception takes that long), with the robot state of the frame
(``--state frame``), the robot's state then (``--state newest``, ``policy_node``'s ``robot_state: newest``) or that
state carried forward at the arm's velocity to where the command will act on average (``--state predicted``; not a
policy_node option: it did not help), and its command moves the arm from ``--delay`` steps after the frame on
(``--delay 2-4``: drawn per frame, 2 with probability 0.55, 3 with 0.4, 4 with 0.05, as the realtime graph
measures it), each step applying the newest
command ready (by frame) or the last one again. ``--points newest`` gives the network the object points of the
robot state it gets instead of the frame's (perception without latency: a bound).

    .venv/bin/python bench/delay_probe.py --task stack --delay 2 --state frame  [--seeds 100000-100009]
    .venv/bin/python bench/delay_probe.py --task stack --delay 2-4 --state newest
    .venv/bin/python bench/delay_probe.py --task stack --delay 2-4 --checkpoint RUN/epoch_150.pt --label latency

Results: bench/results/delay_probe/delay_probe_<task>_<delay>_<state>[_<points>][_<label>].{json,md}.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import torch
from grasp_probe import seed_list
from results_io import save_results
from tqdm import tqdm

from groot_bridge.sim import SimTask
from groot_common.camera import CameraIntrinsics
from groot_perception.pointcloud import ObjectCloudState, frame_rng, object_points
from groot_policy.checkpoint import load_checkpoint
from groot_policy.policy import Observation, Policy
from groot_policy.processing import gripper_opening

ROOT = Path(__file__).resolve().parents[1]
#: The delay distribution of ``--delay 2-4`` (steps after the frame; 1 = lockstep).
MEASURED_DELAYS = {2: 0.55, 3: 0.40, 4: 0.05}
HOLD = np.array([0, 0, 0, 0, 0, 0, -1.0])
STEP_NS = 50_000_000   # one 20 Hz control step


def predict_state(before, newest, at_ns: int):
    """(joints, ee_position) at ``at_ns`` from two measured states ``(stamp_ns, joints, ee_position)``: the newest
    carried on at the velocity since ``before`` (a Smith predictor with the arm's own measured motion as model)."""
    ahead = max(0.0, (at_ns - newest[0]) / (newest[0] - before[0]))
    moved = lambda now, then: np.asarray(now) + ahead * (np.asarray(now) - np.asarray(then))
    return moved(newest[1], before[1]), moved(newest[2], before[2])


def run_episode(sim: SimTask, policy: Policy, seed: int, delays: dict, state_from: str,
                points_from: str = "frame") -> dict:
    """Frame k is acted on once the state of step k + 1 exists; its command is ready ``delay`` steps after the frame
    and applied from then until a newer frame's command is ready (before the first one: held still).
    ``state_from``: the robot state of the frame, the newest, or the newest carried forward to where the command
    will act on average (``predicted``: :func:`predict_state`); ``points_from``: the
    frame's object points, or those of the newest state (``newest``: perception without latency, a bound)."""
    rng = np.random.default_rng([seed, 5])
    policy.reset()
    obs = sim.reset(seed=seed)
    cloud, camera = ObjectCloudState(), sim.camera_pose_base()
    intrinsics = CameraIntrinsics(obs.depth_m.shape[1], obs.depth_m.shape[0], sim.intrinsics_matrix())
    object_ids = list(range(1, policy.net.config.num_objects + 1))
    frames, ready, applied, newest_frame = [obs], {}, HOLD, -1
    mean_delay = sum(d * p for d, p in delays.items())
    measured = lambda j: (j * STEP_NS, frames[j].joint_positions, frames[j].ee_pose[:3, 3])
    for step in range(sim.spec.horizon):
        if step >= 1:
            k = step - 1
            frame = frames[k]
            state = frame if state_from == "frame" else obs
            joints, ee = state.joint_positions, state.ee_pose[:3, 3]
            if state_from == "predicted":   # where the command will act on the arm: the mean delay after the frame
                joints, ee = predict_state(measured(step - 1), measured(step), int((k + mean_delay) * STEP_NS))
            seen = obs if points_from == "newest" else frame
            points = object_points(seen.depth_m, seen.masks, intrinsics, camera, object_ids,
                                   workspace=policy.workspace, state=cloud, rng=frame_rng(0, k))
            action = policy.act(Observation(points, joints, gripper_opening(state.finger_positions), ee_position=ee))
            delay = int(rng.choice(list(delays), p=list(delays.values())))
            ready.setdefault(k + delay, []).append((k, action))
        for k, action in ready.pop(step, []):
            if k > newest_frame:
                newest_frame, applied = k, action
        obs = sim.step(applied)
        frames.append(obs)
        if obs.success:
            break
    return {"seed": seed, "success": bool(obs.success), "steps": step + 1}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="stack", choices=("lift", "stack"))
    parser.add_argument("--delay", default="2", help="steps from a frame to its command moving the arm: N >= 1 "
                        "(lockstep: 0, not modelled here), or 2-4 (the realtime graph's)")
    parser.add_argument("--state", default="newest", choices=("frame", "newest", "predicted"),
                        help="robot state of the frame, the newest, or the newest carried at its velocity to where "
                        "the command will act (the mean delay)")
    parser.add_argument("--points", default="frame", choices=("frame", "newest"),
                        help="object points of the frame, or of the newest state (perception without latency)")
    parser.add_argument("--seeds", default="100000-100009")
    parser.add_argument("--checkpoint", type=Path, help="default: checkpoints/<task>/policy.pt")
    parser.add_argument("--label", default="", help="results name suffix for another checkpoint (e.g. latency)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    delays = MEASURED_DELAYS if args.delay == "2-4" else {int(args.delay): 1.0}
    if min(delays) < 1:
        raise SystemExit(f"--delay {args.delay}: expected 1 (lockstep) or more steps")
    net, workspace, _ = load_checkpoint(args.checkpoint or ROOT / "checkpoints" / args.task / "policy.pt")
    policy = Policy(net, workspace, sample=False, seed=0)
    sim = SimTask(args.task, render_masks=True)
    episodes = [run_episode(sim, policy, seed, delays, args.state, args.points)
                for seed in tqdm(seed_list(args.seeds), desc="episodes")]
    sim.close()
    successes = sum(e["success"] for e in episodes)
    table = ("| task | delay (steps) | robot state | object points | successes |\n|---|---|---|---|---|\n"
             f"| {args.task} | {args.delay} | {args.state} | {args.points} | {successes} of {len(episodes)} |")
    checkpoint = args.checkpoint or ROOT / "checkpoints" / args.task / "policy.pt"
    save_results("delay_probe", f"delay_probe_{args.task}_{args.delay}_{args.state}"
                 + (f"_{args.points}" if args.points != "frame" else "") + (f"_{args.label}" if args.label else ""),
                 f"Observation-to-action delay in-process ({args.task}, the simulator's masks, GMM mode)", table,
                 task=args.task, delay=args.delay, state=args.state, points=args.points, episodes=episodes,
                 checkpoint=str(checkpoint.resolve().relative_to(ROOT)) if checkpoint.resolve().is_relative_to(ROOT)
                 else checkpoint.name)


if __name__ == "__main__":
    main()
