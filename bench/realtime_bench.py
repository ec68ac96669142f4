"""Does the realtime stand-in hold 20 Hz with the whole closed-loop graph running on this machine?

    .venv/bin/python bench/realtime_bench.py [--task lift] [--setting canonical] [--seed 0] [--episodes 3]

Runs the graph a ``groot_eval --clock realtime`` cell runs (``CellSpec.launch_command``: the shipped checkpoint of
the task, tabletop VOS, the evaluation seed's episodes, no simulator masks rendered) and reads the stand-in's own
``/diagnostics`` (its realtime clock: achieved rate, step periods, late steps, the work per step, for physics and
for the camera) and the episodes' outcomes from its log. The bar: step period p99 ≤ 55 ms and no step later than
100 ms. Results: bench/results/realtime/.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results_io import save_results

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 72
MIN_PERIODS = 100   # a window's p99 over fewer periods is its maximum
ENDED = re.compile(r"episode (\d+) ended: success=(True|False) after (\d+) steps")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="lift", choices=["lift", "stack"])
    parser.add_argument("--setting", default="canonical")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (groot_eval --seeds), its episodes")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--name", help="results file name (bench/results/realtime/NAME.*; default realtime_TASK)")
    parser.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE", help="a sim_bridge parameter")
    parser.add_argument("--policy", action="append", default=[], metavar="KEY=VALUE", help="a policy_node parameter")
    args = parser.parse_args()
    from groot_common.runtime import configure_ros_environment, resolve_executable, ros_child_environment
    from groot_policy.evaluation import CellSpec
    configure_ros_environment()
    import os
    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    log_path = Path(tempfile.gettempdir()) / f"groot_realtime_bench_{args.task}.log"
    log = open(log_path, "w")
    spec = CellSpec("realtime_bench", args.task, args.setting, args.seed, args.episodes,
                    f"checkpoints/{args.task}/policy.pt", "", f"checkpoints/{args.task}/annotation", "tabletop",
                    sim_parameters={"clock_mode": "realtime", **dict(kv.split("=", 1) for kv in args.sim)},
                    policy_parameters={"clock_mode": "realtime", **dict(kv.split("=", 1) for kv in args.policy)})
    command = spec.launch_command(resolve_executable("groot_common", "groot_launch"), REPO)
    graph = subprocess.Popen(command, env=ros_child_environment(domain_id=DOMAIN_ID), stdout=log,
                             stderr=subprocess.STDOUT)
    rclpy.init()
    node = Node("realtime_bench")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    reports = {"physics": [], "camera": []}   # the stand-in's two clocks, each report a window of statistics

    def on_diagnostics(message) -> None:
        for status in message.status:
            for clock, suffix in (("physics", "sim_bridge: realtime clock"), ("camera", "sim_bridge: camera")):
                if status.name == suffix:
                    reports[clock].append({kv.key: float(kv.value) for kv in status.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    started = time.monotonic()
    try:
        while graph.poll() is None and time.monotonic() - started < 60 + 30 * args.episodes:
            executor.spin_once(timeout_sec=0.1)
    finally:
        if graph.poll() is None:
            graph.terminate()
        graph.wait(timeout=60)
        node.destroy_node()
        rclpy.try_shutdown()
        log.close()
    episodes = [(int(i), s == "True", int(n)) for i, s, n in ENDED.findall(log_path.read_text())]
    nan = float("nan")
    rows, worst_of = [], {}
    for clock, unit in (("physics", "steps"), ("camera", "frames")):
        windows = reports[clock]
        last = windows[-1] if windows else {}
        # A window holds the last 400 step periods (over episodes, resets left out): its p99 means something only
        # over enough of them, so the p99 is the worst among windows of >= MIN_PERIODS; the max over every window.
        worst = max((r["period_ms_max"] for r in windows if r.get("window_periods", 0) > 0), default=nan)
        p99 = max((r["period_ms_p99"] for r in windows if r.get("window_periods", 0) >= MIN_PERIODS), default=nan)
        worst_of[clock] = (p99, worst)
        rows.append(f"| {args.task} | {clock} | {len(episodes)} ({sum(e[1] for e in episodes)}) | "
                    f"{int(last.get('steps', 0))} {unit} | {last.get('rate_hz', nan):.1f} | "
                    f"{last.get('period_ms_median', nan):.1f} / {p99:.1f} / {worst:.1f} | "
                    f"{int(last.get('late_steps', 0))} | {last.get('work_ms_median', nan):.1f} / "
                    f"{last.get('work_ms_p99', nan):.1f} | " + (
                        f"{100 * last.get('steps_one_command', nan):.0f} / {100 * last.get('steps_repeated', nan):.0f}"
                        f" / {last.get('commands_lost_per_step', nan):.2f} | "
                        f"{last.get('command_age_ms_median', nan):.0f} / {last.get('command_age_ms_p99', nan):.0f} |"
                        if clock == "physics" else "— | — |"))
    table = ("| task | clock | episodes (successes) | count | achieved rate Hz | period median / p99 / max ms | "
             "late (> 2 periods) | work median / p99 ms | steps with one new command % / with none (repeated) % / "
             "commands lost per step | applied command's observation age median / p99 ms |\n"
             "|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows))
    p99, worst = worst_of["physics"]
    save_results("realtime", args.name or f"realtime_{args.task}", f"Realtime stand-in in the closed-loop graph ({args.task}, "
                 f"{args.setting}, evaluation seed {args.seed}: a groot_eval --clock realtime cell's graph, the shipped "
                 "checkpoint, tabletop VOS; the stand-in's /diagnostics, p99: the worst window of >= 100 periods, max: of every window)", table,
                 task=args.task, setting=args.setting, seed=args.seed, episodes=episodes,
                 reports={clock: windows[-5:] for clock, windows in reports.items()},
                 worst_windows={clock: max((r for r in windows if r.get("window_periods", 0) > 0),
                                           key=lambda r: r["period_ms_max"], default=None)
                                for clock, windows in reports.items()}, graph_exit=graph.returncode)
    held = p99 <= 55.0 and worst <= 100.0
    print(f"\nthe bar (period p99 <= 55 ms, no step > 100 ms): {'held' if held else 'not held'}; graph log: {log_path}")
    sys.exit(0 if held else 1)


if __name__ == "__main__":
    main()
