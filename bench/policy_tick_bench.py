#!/usr/bin/env python3
"""Policy tick benchmark: ``Policy.act`` (grouping + newest-frame encoding + cached history + GMM sample) — after
``Policy.prepare`` did the earlier steps' transformer pass between frames (as policy_node does), and without it —
against the same network re-encoding the whole 10-step window each tick (the baseline), in one run, per
configuration.

    .venv/bin/python bench/policy_tick_bench.py [--ticks 300] [--gap-ms 45 --name policy_tick_gap]

Two objects × 512 points, a full 10-step history, CPU, torch threads as set by the environment. The
configurations take turns of ``--turn`` ticks (20) each, so a shared machine's drift lands on all of them alike.
Results: bench/results/policy_tick/policy_tick.{json,md} (--name to change). The bar: p99 ≤ 10 ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from tqdm import tqdm
from results_io import save_results

from groot_perception.pointcloud import group_points, load_workspace
from groot_policy.factory import config_named
from groot_policy.model import GrootPolicyNet
from groot_policy.trunk import gmm_sample
from groot_policy.policy import Observation, Policy
from groot_policy.processing import normalize_groups


def stream(count):
    rng = np.random.default_rng(0)
    return [Observation(rng.normal([0.5, 0.0, -0.08], 0.03, (2, 512, 3)).astype(np.float32), rng.normal(0, 0.5, 7),
                        np.array([0.04]), ee_position=rng.normal([0.5, 0.0, 1.0], 0.05)) for _ in range(count)]


def window_tick(net, workspace, window):
    """Baseline: group and encode every frame of the window again, then the transformer and a sample."""
    parts = []
    for obs in window:
        centres, neighbourhoods = group_points(obs.object_points)
        arm = obs.joints if not net.config.ee_dim else np.concatenate([obs.joints, obs.ee_position])
        parts.append(normalize_groups(centres, neighbourhoods, workspace) + (arm.astype(np.float32),
                                                                            obs.gripper.astype(np.float32)))
    stack = lambda i: torch.from_numpy(np.stack([p[i] for p in parts]))[None]
    with torch.no_grad():
        out = net({"neighbourhoods": stack(1), "centres": stack(0), "joints": stack(2), "gripper": stack(3)})
        return gmm_sample({k: v[:, -1] for k, v in out.items()})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (policy_node's default is 1)")
    parser.add_argument("--gap-ms", type=float, default=0.0,
                        help="idle time before each prepared act, as between a graph's frames (0: back-to-back)")
    parser.add_argument("--turn", type=int, default=20,
                        help="ticks one configuration runs before the next takes its turn (all interleaved)")
    parser.add_argument("--name", default="policy_tick", help="results file name (bench/results/policy_tick/NAME.{json,md})")
    args = parser.parse_args()
    if args.ticks < 1 or args.turn < 1:
        raise SystemExit(f"--ticks {args.ticks} / --turn {args.turn}: expected at least 1 each")
    torch.set_num_threads(args.threads)
    workspace = load_workspace()
    observations = stream(args.ticks + 10)
    configurations = []
    for name, masked, script in (("cpu", False, False), ("cpu", True, False), ("cpu-ee", True, False),
                                 ("cpu-ee", True, True), ("paper", False, False)):
        torch.manual_seed(0)
        net = GrootPolicyNet(config_named(name, mask_at_inference=masked)).eval()
        policy = Policy(net, workspace, torchscript=script)
        for obs in observations[:10]:
            policy.act(obs)  # fill the history (and warm up)
        configurations.append((name, masked, script, net, policy,
                               {"cached": [], "prepared": [], "prepare": [], "window": []}))
    # in turns of --turn ticks per configuration: the machine's drift lands on all alike, caches stay each one's
    for first in tqdm(range(10, 10 + args.ticks, args.turn), desc="turns", unit="turn"):
        for name, masked, script, net, policy, times in configurations:
            for t in range(first, min(first + args.turn, 10 + args.ticks)):
                start = time.perf_counter()
                policy.act(observations[t])                # the whole transformer pass inside act
                times["cached"].append(time.perf_counter() - start)
                policy.history.pop()                       # the same step again, now prepared ahead
                start = time.perf_counter()
                policy.prepare()
                times["prepare"].append(time.perf_counter() - start)
                if args.gap_ms:
                    time.sleep(args.gap_ms / 1e3)
                start = time.perf_counter()
                policy.act(observations[t])
                times["prepared"].append(time.perf_counter() - start)
                start = time.perf_counter()
                window_tick(net, workspace, observations[t - 9: t + 1])
                times["window"].append(time.perf_counter() - start)
    rows = []
    for name, masked, script, net, policy, times in configurations:
        row = {"config": name + (", masked at inference" if masked else "") + (", TorchScript" if script else "")}
        for key, values in times.items():
            row[f"{key}_median_ms"] = float(np.median(values) * 1e3)
            row[f"{key}_p99_ms"] = float(np.percentile(values, 99) * 1e3)
        rows.append(row)
    cell = lambda r, key: f"{r[key + '_median_ms']:.2f} / {r[key + '_p99_ms']:.2f}"
    table = ("| config | Policy.act, prepared between frames | Policy.prepare | Policy.act, unprepared | "
             "re-encode window |\n|---|---|---|---|---|\n" + "\n".join(
                 f"| {r['config']} | {cell(r, 'prepared')} | {cell(r, 'prepare')} | {cell(r, 'cached')} | "
                 f"{cell(r, 'window')} |" for r in rows) + "\n\nmedian / p99 ms")
    idle = f"{args.gap_ms:g} ms idle before each prepared act" if args.gap_ms else "back-to-back"
    save_results("policy_tick", args.name, f"Policy tick, 2 objects x 512 points, 10-step history, {torch.get_num_threads()} "
                 f"torch threads, {idle}, configurations in turns of {args.turn} ticks", table,
                 ticks=args.ticks, gap_ms=args.gap_ms, turn=args.turn, rows=rows)


if __name__ == "__main__":
    main()
