#!/usr/bin/env python3
"""Training throughput: this project's loop (non-overlapping windows, every step supervised, each frame
encoded once) against the straightforward loop (a window ending at every step, its last step supervised, each
frame encoded ``history`` times), same model, same data loading path, same run.

    .venv/bin/python bench/train_bench.py --dataset data/stack.hdf5 [--model cpu] [--batches 8]

Reports supervised targets per second, seconds per batch and the implied time for 100 epochs.
Results: bench/results/train/train.{json,md}.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from results_io import save_results

from groot_policy.train import network_for
from groot_policy.windows import epoch_windows, overlapping_windows


def measure(net, data, windows, batch_size, batches, last_only):
    optimizer = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=1e-4)
    times, targets = [], 0
    for i in range(batches + 1):
        chunk = windows[i * batch_size:(i + 1) * batch_size]
        start = time.perf_counter()
        batch = data.batch(chunk, "cpu", net.observation_keys)
        if last_only:  # the straightforward loop: only the window's last step is a target
            batch["valid"] = torch.zeros_like(batch["valid"])
            batch["valid"][:, -1] = 1.0
        loss = net.loss(batch)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 100.0)
        optimizer.step()
        if i:  # the first batch warms up
            times.append(time.perf_counter() - start)
            targets += int(batch["valid"].sum())
    return targets / sum(times), float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--model", default="cpu")
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=16)
    args = parser.parse_args()
    torch.manual_seed(0)
    data, config, net = network_for(args.dataset, args.model)   # the network groot_train builds
    net.train()
    rng = np.random.default_rng(0)
    ours = epoch_windows(data.lengths, config.history, rng)
    straight = overlapping_windows(data.lengths, config.history)
    straight = [w for w in straight if w.start + w.length - 1 < data.lengths[w.demo]]  # windows ending in the demo
    rng.shuffle(straight)
    rate_ours, batch_ours = measure(net, data, ours, args.batch_size, args.batches, last_only=False)
    rate_straight, batch_straight = measure(net, data, straight, args.batch_size, args.batches, last_only=True)
    frames = sum(data.lengths)
    epoch_ours = len(ours) / args.batch_size * batch_ours
    epoch_straight = len(straight) / args.batch_size * batch_straight
    table = ("| loop | targets/s | s/batch | windows/epoch | est. s/epoch | est. 100 epochs |\n|---|---|---|---|---|---|\n"
             f"| non-overlapping, all steps | {rate_ours:.0f} | {batch_ours:.2f} | {len(ours)} | {epoch_ours:.0f} | "
             f"{epoch_ours * 100 / 60:.0f} min |\n"
             f"| overlapping, last step | {rate_straight:.0f} | {batch_straight:.2f} | {len(straight)} | "
             f"{epoch_straight:.0f} | {epoch_straight * 100 / 3600:.1f} h |\n\n"
             f"speed-up in supervised targets per second: {rate_ours / rate_straight:.1f}x "
             f"({len(data.lengths)} demos, {frames} frames, model '{args.model}', batch {args.batch_size})")
    save_results("train", "train", "Training throughput, same model and data path", table, model=args.model,
                 demos=len(data.lengths), frames=frames, ours_targets_per_s=rate_ours,
                 straightforward_targets_per_s=rate_straight, speedup=rate_ours / rate_straight)


if __name__ == "__main__":
    main()
