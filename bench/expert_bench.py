#!/usr/bin/env python3
"""Scripted-expert success through the ROS graph (sim bridge + expert teleop, lockstep), per task.

    .venv/bin/python bench/expert_bench.py [--episodes 20] [--tasks lift stack pick_place_can] [--seed 0]

Prints a table (successes, mean/min/max steps, wall time per episode) and saves bench/results/expert/expert.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import time
from pathlib import Path

import numpy as np
from results_io import save_results


from groot_common.runtime import resolve_executable, ros_child_environment

REPO = Path(__file__).resolve().parents[1]
ENDED = re.compile(r"episode (\d+) ended: success=(True|False) after (\d+) steps")


def run_task(task: str, episodes: int, seed: int, domain_id: int) -> dict:
    command = [resolve_executable("groot_common", "groot_launch"), str(REPO / "config/graphs/sim_expert.yaml"),
               "-p", f"sim_bridge.task={task}", "-p", f"expert_teleop.task={task}", "-p",
               f"sim_bridge.episodes={episodes}", "-p", f"sim_bridge.seed={seed}"]
    start = time.monotonic()
    result = subprocess.run(command, env=ros_child_environment(domain_id=domain_id), capture_output=True,
                            text=True, timeout=3600)
    wall = time.monotonic() - start
    if result.returncode != 0:
        raise SystemExit(f"{task}: graph failed (exit {result.returncode})\n{result.stdout[-3000:]}")
    ends = [(int(i), s == "True", int(n)) for i, s, n in ENDED.findall(result.stdout)]
    steps = np.array([n for _, _, n in ends])
    return {"task": task, "episodes": len(ends), "successes": sum(s for _, s, _ in ends),
            "mean_steps": float(steps.mean()), "min_steps": int(steps.min()), "max_steps": int(steps.max()),
            "wall_s": wall, "wall_per_episode_s": wall / max(len(ends), 1), "seed": seed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--tasks", nargs="+", default=["lift", "stack", "pick_place_can"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = []
    for index, task in enumerate(args.tasks):
        print(f"{task}: {args.episodes} episodes through the graph ...", flush=True)
        rows.append(run_task(task, args.episodes, args.seed, 120 + index))
    table = ("| task | success | mean steps (min-max) | wall s / episode |\n|---|---|---|---|\n" + "\n".join(
        f"| {r['task']} | {r['successes']}/{r['episodes']} | {r['mean_steps']:.1f} ({r['min_steps']}-{r['max_steps']})"
        f" | {r['wall_per_episode_s']:.2f} |" for r in rows))
    save_results("expert", "expert", "Scripted expert through the graph (lockstep, agentview 224x224 RGB-D)", table,
                 clock="lockstep", rows=rows)


if __name__ == "__main__":
    main()
