#!/usr/bin/env python3
"""Latency of the realtime closed loop: camera stamp → command, command period jitter, policy tick time.

Runs ``config/graphs/closed_loop.yaml`` in realtime (the stand-in at 20 Hz wall clock, policy_node on its
20 Hz timer) with the default VOS for ``--duration`` seconds, and listens beside it:

- stamp → points: arrival of ``/groot/object_points`` − its camera stamp (rgbd + vos + pointcloud + transport);
- stamp → command: first arrival of ``/groot/cmd/twist`` carrying a camera stamp − that stamp (the frame it
  answers; between frames the node re-sends the newest frame's command each tick);
- command period jitter: |interval between consecutive commands − 50 ms|, as this listener receives them and (trigger
  timer) as policy_node published them (its /diagnostics, over every tick since it was enabled);
- policy tick: ``Policy.act`` time as policy_node reports it on ``/diagnostics``.

    .venv/bin/python bench/latency_bench.py --checkpoint checkpoints/stack/policy.pt \\
        --annotation checkpoints/stack/annotation [--duration 30]

Arrival times are taken by this listener (one more DDS hop, ~0.5 ms). Results: bench/results/latency.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from results_io import save_results

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 140
PERIOD_S = 0.05


def percentiles(values_ms):
    v = np.asarray(values_ms, np.float64)
    return {"n": int(v.size), "median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max())} if v.size else {"n": 0, "median": float("nan"), "p99": float("nan"),
                                                   "max": float("nan")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=REPO / "checkpoints/stack/policy.pt")
    parser.add_argument("--annotation", type=Path, default=REPO / "checkpoints/stack/annotation")
    parser.add_argument("--task", default="stack")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds measured after the warm-up")
    parser.add_argument("--warmup", type=float, default=3.0, help="seconds ignored after the first command")
    parser.add_argument("--policy", action="append", default=[], metavar="KEY=VALUE",
                        help="a policy_node parameter, e.g. trigger=frame or group_masking=masked")
    parser.add_argument("--name", default="latency", help="results file name (bench/results/NAME.{json,md})")
    args = parser.parse_args()

    from groot_perception.runtime import configure_ros_environment, resolve_executable, ros_child_environment
    from groot_policy.evaluation import TASK_OBJECT_IDS
    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
    configure_ros_environment()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from groot_perception import topics
    from groot_perception.messages import stamp_to_ns

    steps = int((args.duration + args.warmup + 30) * 20)
    log_path = REPO / "bench/results/latency_graph.log"
    graph_log = open(log_path, "w")
    graph = subprocess.Popen(
        [resolve_executable("groot_bridge", "groot_launch"), str(REPO / "config/graphs/closed_loop.yaml"),
         "-p", f"sim_bridge.task={args.task}", "-p", "sim_bridge.clock_mode=realtime", "-p", f"sim_bridge.horizon={steps}",
         "-p", "sim_bridge.episodes=0",   # episodes follow one another for the whole measurement
         "-p", "policy_node.clock_mode=realtime", "-p", f"policy_node.checkpoint={args.checkpoint.resolve()}",
         "-p", f"vos_node.annotation={args.annotation.resolve()}",
         "-p", f"pointcloud_node.object_ids={json.dumps(TASK_OBJECT_IDS[args.task])}",
         *[a for kv in args.policy for a in ("-p", f"policy_node.{kv}")]],
        env=ros_child_environment(domain_id=DOMAIN_ID), stdout=graph_log, stderr=subprocess.STDOUT)
    rclpy.init()
    node = Node("latency_bench")
    clock = node.get_clock()
    points, commands, ticks = [], [], []

    def now_ns():
        return clock.now().nanoseconds

    node.create_subscription(topics.OBJECT_POINTS.msg_type, topics.OBJECT_POINTS.name,
                             lambda m: points.append((now_ns(), stamp_to_ns(m.header.stamp))), topics.OBJECT_POINTS.qos)
    node.create_subscription(topics.CMD_TWIST.msg_type, topics.CMD_TWIST.name,
                             lambda m: commands.append((now_ns(), stamp_to_ns(m.header.stamp))), topics.CMD_TWIST.qos)
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: ticks.append(m), 10)
    try:
        deadline = time.monotonic() + 180
        while not commands and time.monotonic() < deadline and graph.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
        if not commands:
            raise SystemExit(f"no command within 180 s; graph output in {log_path}")
        start = time.monotonic()
        print(f"commands flowing; measuring {args.duration:.0f} s after a {args.warmup:.0f} s warm-up ...", flush=True)
        while time.monotonic() < start + args.warmup + args.duration and graph.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
    finally:
        graph.send_signal(2)
        try:
            graph.wait(timeout=30)
        except subprocess.TimeoutExpired:
            graph.kill()
    cut = now_ns() - int(args.duration * 1e9)
    measured_cmd = [(a, s) for a, s in commands if a >= cut]
    measured_pts = [(a, s) for a, s in points if a >= cut]
    first_answer = {}
    frames = {s for _, s in points}
    for a, s in measured_cmd:
        if s not in frames:
            continue   # a zero command while no observation had arrived carries no camera stamp   # a frame's command is re-sent each tick until the next frame: count its first
        first_answer.setdefault(s, a)
    stamp_to_command = [(a - s) / 1e6 for s, a in first_answer.items()]
    stamp_to_points = [(a - s) / 1e6 for a, s in measured_pts]
    arrivals = np.array([a for a, _ in measured_cmd], np.float64) / 1e6
    jitter = np.abs(np.diff(arrivals) - PERIOD_S * 1e3) if arrivals.size > 1 else np.array([])
    answered = len(first_answer)
    last = ticks[-1].status[0] if ticks else None
    values = {kv.key: kv.value for kv in last.values} if last else {}
    rows = [
        {"quantity": "camera stamp → object points", **percentiles(stamp_to_points)},
        {"quantity": "camera stamp → command", **percentiles(stamp_to_command)},
        {"quantity": "command period jitter |Δt − 50 ms|", **percentiles(jitter)},
    ]
    if "period_jitter_ms_p99" in values:   # trigger timer: the node's own publish times (no DDS hop, no listener)
        rows.append({"quantity": "command period jitter at policy_node (its /diagnostics)",
                     "n": int(values["period_jitter_intervals"]),
                     **{k: float(values[f"period_jitter_ms_{k}"]) for k in ("median", "p99", "max")}})
    tick = {"median": float(values.get("tick_ms_median", "nan")), "p99": float(values.get("tick_ms_p99", "nan")),
            "max": float(values.get("tick_ms_max", "nan"))}
    table = ("| quantity | samples | median ms | p99 ms | max ms |\n|---|---|---|---|---|\n" + "\n".join(
        f"| {r['quantity']} | {r['n']} | {r['median']:.2f} | {r['p99']:.2f} | {r['max']:.2f} |" for r in rows) +
        f"\n| policy tick (Policy.act, from /diagnostics) | {values.get('observations', '?')} | {tick['median']:.2f} | "
        f"{tick['p99']:.2f} | {tick['max']:.2f} |\n\n"
        f"{len(measured_cmd)} commands in {args.duration:.0f} s answering {answered} distinct frames; "
        f"stale commands: {values.get('stale_commands', '?')}, missing: {values.get('missing_commands', '?')}.")
    save_results(args.name, f"Realtime closed loop, {args.task}, tabletop VOS, checkpoint {args.checkpoint.name}"
                 f"{', policy ' + ', '.join(args.policy) if args.policy else ''}",
                 table, rows=rows, policy_tick=tick, diagnostics=values, duration_s=args.duration,
                 policy_parameters=args.policy)


if __name__ == "__main__":
    main()
