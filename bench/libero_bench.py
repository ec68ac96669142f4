#!/usr/bin/env python3
"""The LIBERO stand-in: the scripted expert over LIBERO's init states, and the stand-in's speed (docs/libero.md).

Runs in the LIBERO venv (robosuite 1.4, numpy 2). Per task: the expert's success by LIBERO's own goal predicate
from every shipped init state (the benchmark's 50 and the 50 demonstrations start from), steps per episode, and
steps per second of one expert episode in three configurations: physics only, the 224² RGB-D camera, and the
camera with the instance masks (what ``sim_bridge_node`` renders by default); in each setting asked for (a scene
built with background-hard has other textures and LIBERO objects standing beside the task's).

    .venv-libero/bin/python bench/libero_bench.py [--tasks libero_moka_pot ...] [--settings canonical background-hard]
        [--init-states 100] [--size 224]

Results: bench/results/libero/libero.{json,md}; a run keeps the rows of the (task, setting) pairs it did not run.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from results_io import code_version, results_dir, save_results
from tqdm import tqdm

from groot_bridge.expert import ScriptedExpert
from groot_bridge.libero_sim import BENCHMARK_INIT_STATES
from groot_bridge.settings import perturbation_for_task
from groot_bridge.simulators import make_sim_task
from groot_common.tasks import EVAL_SEED_BASE, LIBERO_NEW_OBJECT_SETTINGS, TASKS

LIBERO_TASKS = [name for name, spec in TASKS.items() if spec.backend == "libero"]


def seed_of(init_state: int) -> int:
    """The episode seed that starts from ``init_state`` (evaluation seeds take the benchmark's 50)."""
    return EVAL_SEED_BASE + init_state if init_state < BENCHMARK_INIT_STATES else init_state - BENCHMARK_INIT_STATES


def expert_episode(sim, task: str, seed: int):
    """One scripted episode: (success, steps, seconds)."""
    obs, expert = sim.reset(seed=seed), ScriptedExpert(task)
    start = time.perf_counter()
    while not obs.success and obs.step < sim.spec.horizon:
        obs = sim.step(expert.act(obs.ee_pose, obs.object_poses, obs.target_pose))
    return bool(obs.success), int(obs.step), time.perf_counter() - start


def bench_task(task: str, setting: str, init_states: int, size: int) -> dict:
    perturbation = perturbation_for_task(task, setting)
    start = time.perf_counter()
    physics = make_sim_task(task, render=False, perturbation=perturbation)
    build_s = time.perf_counter() - start
    outcomes = [expert_episode(physics, task, seed_of(i))
                for i in tqdm(range(min(init_states, len(physics.init_states))), desc=f"{task} {setting} expert")]
    physics.close()
    steps = np.array([n for _, n, _ in outcomes])
    failed = [i for i, (ok, _, _) in enumerate(outcomes) if not ok]
    speed = {"physics": float(steps.sum() / sum(s for _, _, s in outcomes))}
    for name, masks in (("rgbd", False), ("rgbd_masks", True)):
        sim = make_sim_task(task, width=size, height=size, render_masks=masks, perturbation=perturbation)
        _, n, seconds = expert_episode(sim, task, seed_of(0))
        speed[name] = n / seconds
        sim.close()
    return {"task": task, "setting": setting, "commit": code_version(), "init_states": len(outcomes),
            "successes": len(outcomes) - len(failed), "failed_init_states": failed, "mean_steps": float(steps.mean()),
            "max_steps": int(steps.max()), "build_s": build_s, "steps_per_s": speed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=LIBERO_TASKS, choices=LIBERO_TASKS)
    parser.add_argument("--settings", nargs="+", default=["canonical"], choices=LIBERO_NEW_OBJECT_SETTINGS)
    parser.add_argument("--init-states", type=int, default=100, help="how many of the shipped init states (0..N-1)")
    parser.add_argument("--size", type=int, default=224, help="camera resolution (square)")
    args = parser.parse_args()
    rows = []
    for task in args.tasks:
        for setting in args.settings:
            rows.append(bench_task(task, setting, args.init_states, args.size))
            print(f"{task} {setting}: {rows[-1]['successes']}/{rows[-1]['init_states']}, steps/s "
                  f"{rows[-1]['steps_per_s']}", flush=True)
    # pairs not run this time keep their rows from the last results (each row says the commit it came from)
    previous = results_dir("libero") / "libero.json"
    ran = {(r["task"], r["setting"]) for r in rows}
    if previous.is_file():
        kept = [dict(r, setting=r.get("setting", "canonical")) for r in json.loads(previous.read_text()).get("rows", [])]
        rows = [r for r in kept if (r["task"], r["setting"]) not in ran] + rows
    rows = sorted(rows, key=lambda r: (LIBERO_TASKS.index(r["task"]), LIBERO_NEW_OBJECT_SETTINGS.index(r["setting"])))
    table = (f"| task | setting | expert success (init states) | mean steps (max) | steps/s physics | steps/s "
             f"{args.size}² RGB-D | steps/s {args.size}² RGB-D + masks |\n|---|---|---|---|---|---|---|\n" + "\n".join(
                 f"| {r['task']} | {r['setting']} | {r['successes']}/{r['init_states']} | {r['mean_steps']:.0f} "
                 f"({r['max_steps']}) | {r['steps_per_s']['physics']:.0f} | {r['steps_per_s']['rgbd']:.1f} | "
                 f"{r['steps_per_s']['rgbd_masks']:.1f} |" for r in rows))
    save_results("libero", "libero", "LIBERO stand-in: scripted expert over the shipped init states, and speed "
                 "(in-process, lockstep)", table, size=args.size, rows=rows)


if __name__ == "__main__":
    main()
