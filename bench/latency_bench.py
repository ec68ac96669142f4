#!/usr/bin/env python3
"""Latency of the realtime closed loop: camera stamp → command, command period jitter, policy tick time.

Runs ``config/graphs/closed_loop.yaml`` in realtime (the stand-in at 20 Hz wall clock, policy_node on its
20 Hz timer) with the default VOS for ``--duration`` seconds, and listens beside it. With ``--bag`` the camera is
a recorded episode played as a live camera instead (``config/graphs/closed_loop_live.yaml``: frames at their
recorded 20 Hz spacing, stamped with the wall time they go out, nothing acting on the commands) — how a robot's
camera driver feeds the graph, without the simulator's physics and rendering on the same two cores.

- stamp → points: arrival of ``/groot/object_points`` − its camera stamp (rgbd + vos + pointcloud + transport);
- stamp → command: first arrival of ``/groot/cmd/twist`` carrying a camera stamp − that stamp (the frame it
  answers; between frames the node re-sends the newest frame's command each tick);
- command period jitter: |interval between consecutive commands − 50 ms|, as this listener receives them and (trigger
  timer) as policy_node published them (its /diagnostics, over every tick since it was enabled);
- policy tick: ``Policy.act`` time as policy_node reports it on ``/diagnostics``, with the acting thread's CPU time
  in it (the rest is waiting for a CPU) and the time ``Policy.prepare`` takes between frames;
- per run, where the CPU went: the host's steal time (``/proc/stat``: the hypervisor running another guest on
  this machine's CPUs) and, per node, its CPU time and its time runnable but waiting for a CPU per frame (its
  threads' ``schedstat``) — which tells a noisy host from the graph's own processes competing.

    .venv/bin/python bench/latency_bench.py --checkpoint checkpoints/stack/policy.pt \\
        --annotation checkpoints/stack/annotation [--duration 30] [--repeats 3] [--bag BAG]

``make bench-latency`` records a stack bag at the model resolution once and runs this with ``--bag`` on it.
``--repeats N`` starts the graph N times: the table pools the samples and gives each run's p99 beside (a shared
machine's disturbances land in one run or another, so one run's p99 says little). ``--against KEY=VALUE`` (policy
parameters, repeatable) measures a second configuration in the same session, its runs interleaved with the first's
(A, B, A, B, …: this machine's load drifts by the hour, so only runs side by side compare), and adds a table of
the two side by side; ``env:NAME=VALUE`` in ``--policy`` / ``--against`` sets an environment variable of every graph
process instead (e.g. ``--against env:GROOT_ROS_EXECUTOR=single``).

Arrival times are taken by this listener (one more DDS hop, ~0.5 ms). Results: bench/results/latency/latency.{json,md}.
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

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 140
PERIOD_S = 0.05
ENV_PREFIX = "env:"   # --policy / --against env:NAME=VALUE: an environment variable of every graph process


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
    parser.add_argument("--duration", type=float, default=30.0, help="seconds measured after the warm-up, per run")
    parser.add_argument("--warmup", type=float, default=3.0, help="seconds ignored after the first command")
    parser.add_argument("--repeats", type=int, default=1, help="runs of the graph, one after the other")
    parser.add_argument("--policy", action="append", default=[], metavar="KEY=VALUE",
                        help="a policy_node parameter, e.g. trigger=frame or group_masking=masked; "
                             "env:NAME=VALUE sets an environment variable of every graph process instead, e.g. "
                             "env:GROOT_ROS_EXECUTOR=single")
    parser.add_argument("--bag", type=Path, default=None,
                        help="play this recorded episode as the live camera (looped) instead of the simulator")
    parser.add_argument("--stages", action="store_true",
                        help="also time camera stamp → rgbd output and → masks (this listener then receives the "
                             "images too, which loads the machine a little more)")
    parser.add_argument("--against", action="append", default=[], metavar="KEY=VALUE",
                        help="also measure the configuration with these policy_node parameters (or env:NAME=VALUE) "
                             "on top of --policy, its runs interleaved with the first's (--repeats each)")
    parser.add_argument("--name", default="latency", help="results file name (bench/results/latency/NAME.{json,md})")
    args = parser.parse_args()
    if args.repeats < 1:
        raise SystemExit(f"--repeats {args.repeats}: expected at least 1")
    for kv in args.policy + args.against:
        if "=" not in kv:
            raise SystemExit(f"policy parameter {kv!r}: expected KEY=VALUE")
    if args.bag is not None and not (args.bag / "metadata.yaml").is_file():
        raise SystemExit(f"--bag {args.bag}: not a rosbag2 folder (no metadata.yaml); record one with "
                         f"`make collect TASK={args.task} N=1 OUT=bags/collected/latency`")

    from groot_common.runtime import configure_ros_environment
    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
    configure_ros_environment()
    import rclpy
    rclpy.init()
    configurations = [args.policy] + ([args.policy + args.against] if args.against else [])
    order = [c for _ in range(args.repeats) for c in range(len(configurations))]   # interleaved: A, B, A, B, ...
    runs = [[] for _ in configurations]
    try:
        for index, c in enumerate(order):
            runs[c].append(measure(args, index, len(order), configurations[c]))
    finally:
        rclpy.shutdown()
    rows = [summary_rows(r) for r in runs]
    tables = [format_table(r, rs) for r, rs in zip(rows, runs)]
    if args.against:
        tables = [side_by_side(configurations, rows)] + [f"**{describe(p)}**\n\n{t}"
                                                          for p, t in zip(configurations, tables)]
    camera = "simulated stand-in" if args.bag is None else f"recorded episode {args.bag.name} played live"
    compared = f", against {', '.join(args.against)} (runs interleaved)" if args.against else ""
    save_results("latency", args.name, f"Realtime closed loop, {args.task}, {camera}, tabletop VOS, checkpoint "
                 f"{args.checkpoint.name}{', policy ' + ', '.join(args.policy) if args.policy else ''}{compared}, "
                 f"{args.repeats} x {args.duration:.0f} s each",
                 "\n\n".join(tables),
                 configurations=[{"policy_parameters": policy, "rows": r,
                                  "runs": [{k: v for k, v in run.items() if k != "samples"} for run in rs]}
                                 for policy, r, rs in zip(configurations, rows, runs)],
                 rows=rows[0], duration_s=args.duration, repeats=args.repeats, policy_parameters=args.policy,
                 against=args.against, camera=camera)


def host_cpu_jiffies() -> tuple:
    """(steal, total) jiffies of all CPUs so far (/proc/stat): time the hypervisor ran something else."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    return fields[7], sum(fields)


def node_schedstats(launcher_pid: int) -> dict:
    """Each graph node's (CPU ns, runnable-but-waiting ns) so far, summed over its threads (schedstat)."""
    out = {}
    try:
        children = Path(f"/proc/{launcher_pid}/task/{launcher_pid}/children").read_text().split()
    except OSError:
        return out
    for pid in children:
        try:
            name = re.search(r"__node:=(\S+)", Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " "))
            if name is None:
                continue
            totals = [0, 0]
            for task in Path(f"/proc/{pid}/task").iterdir():
                cpu, wait = Path(task, "schedstat").read_text().split()[:2]
                totals[0] += int(cpu)
                totals[1] += int(wait)
        except (OSError, ValueError):   # the process or a thread ended meanwhile
            continue
        out[name.group(1)] = tuple(totals)
    return out


def describe(policy) -> str:
    return ", ".join(policy) if policy else "defaults"


def summary_rows(runs) -> list:
    """Each quantity over the runs of one configuration: pooled samples, and each run's p99."""
    rows = [{"quantity": q, **percentiles(np.concatenate([r["samples"][q] for r in runs])),
             "p99_per_run": [percentiles(r["samples"][q])["p99"] for r in runs]} for q in runs[0]["samples"]]
    for key, label in (("node_jitter", "command period jitter at policy_node (its /diagnostics)"),
                       ("tick", "policy tick (Policy.act, from /diagnostics)"),
                       ("tick_cpu", "... of which CPU time of the acting thread"),
                       ("prepare", "Policy.prepare between frames (off the tick)")):
        if all(key in r for r in runs):   # node jitter: trigger timer only (the node's own publish times)
            per_run = [r[key] for r in runs]
            rows.append({"quantity": label, "n": sum(v["n"] for v in per_run),
                         "median": float(np.median([v["median"] for v in per_run])),
                         "p99": float(max(v["p99"] for v in per_run)), "max": float(max(v["max"] for v in per_run)),
                         "p99_per_run": [v["p99"] for v in per_run]})
    return rows


def format_table(rows, runs) -> str:
    return ("| quantity | samples | median ms | p99 ms | max ms | p99 per run |\n|---|---|---|---|---|---|\n" +
            "\n".join(f"| {r['quantity']} | {r['n']} | {r['median']:.2f} | {r['p99']:.2f} | {r['max']:.2f} | "
                      + " / ".join(f"{v:.1f}" for v in r["p99_per_run"]) + " |" for r in rows) +
            "\n\n(from /diagnostics, over each run: the median of the runs' medians, the largest p99 and max)\n" +
            "\n".join(f"run {i + 1}: {r['summary']}" for i, r in enumerate(runs)))


def side_by_side(configurations, rows) -> str:
    """The configurations' median and p99 (each run's p99 in brackets) of each quantity."""
    head = " | ".join(f"{describe(p)}: median / p99 ms (p99 per run)" for p in configurations)
    lines = [f"| quantity | {head} |", "|---" * (1 + len(configurations)) + "|"]
    for cells in zip(*rows):
        lines.append(f"| {cells[0]['quantity']} | " + " | ".join(
            f"{c['median']:.2f} / {c['p99']:.2f} ({' / '.join(f'{v:.1f}' for v in c['p99_per_run'])})"
            for c in cells) + " |")
    return "\n".join(lines)


def measure(args, index: int, total: int, policy) -> dict:
    """One run of the graph: the samples of each quantity (ms) and what policy_node's /diagnostics reported."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from groot_common import topics
    from groot_common.messages import stamp_to_ns
    from groot_common.runtime import resolve_executable, ros_child_environment
    from groot_common.tasks import TASKS

    environment = dict(kv[len(ENV_PREFIX):].split("=", 1) for kv in policy if kv.startswith(ENV_PREFIX))
    parameters = [kv for kv in policy if not kv.startswith(ENV_PREFIX)]
    steps = int((args.duration + args.warmup + 30) * 20)
    log_path = REPO / "bench/results/latency/latency_graph.log"
    graph_log = open(log_path, "w")
    if args.bag is None:
        source = ["config/graphs/closed_loop.yaml", "-p", f"sim_bridge.task={args.task}",
                  "-p", "sim_bridge.clock_mode=realtime", "-p", f"sim_bridge.horizon={steps}",
                  "-p", "sim_bridge.episodes=0"]   # episodes follow one another for the whole measurement
    else:
        source = ["config/graphs/closed_loop_live.yaml", "-p", f"player.bag={args.bag.resolve()}"]
    graph = subprocess.Popen(
        [resolve_executable("groot_common", "groot_launch"), str(REPO / source[0]), *source[1:],
         "-p", "policy_node.clock_mode=realtime", "-p", f"policy_node.checkpoint={args.checkpoint.resolve()}",
         "-p", f"vos_node.annotation={args.annotation.resolve()}",
         "-p", f"pointcloud_node.object_ids={json.dumps(TASKS[args.task].object_ids)}",
         *[a for kv in parameters for a in ("-p", f"policy_node.{kv}")]],
        env=ros_child_environment(domain_id=DOMAIN_ID, **environment), stdout=graph_log, stderr=subprocess.STDOUT)
    node = Node(f"latency_bench_{index}")
    clock = node.get_clock()
    points, commands, ticks = [], [], []
    stages = ({topics.CAMERA_COLOR.name: [], topics.RGBD_COLOR.name: [], topics.MASKS.name: []} if args.stages
              else {})   # per-stage arrivals

    def now_ns():
        return clock.now().nanoseconds

    def on_stage(name):
        return lambda m: stages[name].append((now_ns(), stamp_to_ns(m.header.stamp)))

    node.create_subscription(topics.OBJECT_POINTS.msg_type, topics.OBJECT_POINTS.name,
                             lambda m: points.append((now_ns(), stamp_to_ns(m.header.stamp))), topics.OBJECT_POINTS.qos)
    node.create_subscription(topics.CMD_TWIST.msg_type, topics.CMD_TWIST.name,
                             lambda m: commands.append((now_ns(), stamp_to_ns(m.header.stamp))), topics.CMD_TWIST.qos)
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: ticks.extend(   # policy_node's only: the
        status for status in m.status if status.name.startswith("policy_node")), 10)   # perception nodes report too
    for name in stages:
        node.create_subscription(topics.TOPICS[name].msg_type, name, on_stage(name), topics.TOPICS[name].qos)
    try:
        deadline = time.monotonic() + 180
        while not commands and time.monotonic() < deadline and graph.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
        if not commands:
            raise SystemExit(f"no command within 180 s; graph output in {log_path}")
        start = time.monotonic()
        print(f"run {index + 1}/{total} ({describe(policy)}): commands flowing; measuring {args.duration:.0f} s "
              f"after a {args.warmup:.0f} s warm-up ...", flush=True)
        while time.monotonic() < start + args.warmup and graph.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
        host_before, nodes_before = host_cpu_jiffies(), node_schedstats(graph.pid)
        while time.monotonic() < start + args.warmup + args.duration and graph.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
        host_after, nodes_after = host_cpu_jiffies(), node_schedstats(graph.pid)
    finally:
        graph.send_signal(2)
        try:
            graph.wait(timeout=30)
        except subprocess.TimeoutExpired:
            graph.kill()
        node.destroy_node()
    cut = now_ns() - int(args.duration * 1e9)
    measured_cmd = [(a, s) for a, s in commands if a >= cut]
    first_answer = {}
    frames = {s for _, s in points}
    for a, s in measured_cmd:   # a frame's command is re-sent each tick until the next frame: count its first
        if s in frames:         # (a zero command while no observation had arrived carries no camera stamp)
            first_answer.setdefault(s, a)
    arrivals = np.array([a for a, _ in measured_cmd], np.float64) / 1e6
    samples = {f"camera stamp → {name}": [(a - s) / 1e6 for a, s in got if a >= cut] for name, got in stages.items()}
    samples["camera stamp → object points"] = [(a - s) / 1e6 for a, s in points if a >= cut]
    samples["camera stamp → command"] = [(a - s) / 1e6 for s, a in first_answer.items()]
    samples["command period jitter |Δt − 50 ms|"] = (np.abs(np.diff(arrivals) - PERIOD_S * 1e3).tolist()
                                                     if arrivals.size > 1 else [])
    last = ticks[-1] if ticks else None
    values = {kv.key: kv.value for kv in last.values} if last else {}
    frames_measured = max(1, len(samples["camera stamp → object points"]))
    steal_pct = 100.0 * (host_after[0] - host_before[0]) / max(1, host_after[1] - host_before[1])
    per_frame = {name: {"cpu_ms": (nodes_after[name][0] - nodes_before[name][0]) / 1e6 / frames_measured,
                        "wait_ms": (nodes_after[name][1] - nodes_before[name][1]) / 1e6 / frames_measured}
                 for name in sorted(nodes_after) if name in nodes_before}
    run = {"samples": {k: np.asarray(v, np.float64) for k, v in samples.items()}, "diagnostics": values,
           "steal_pct": steal_pct, "per_frame": per_frame,
           "summary": f"{len(measured_cmd)} commands in {args.duration:.0f} s answering {len(first_answer)} distinct "
                      f"frames; stale commands: {values.get('stale_commands', '?')}, missing: "
                      f"{values.get('missing_commands', '?')}; host steal {steal_pct:.1f} % of CPU time; per frame, "
                      "CPU / waiting for a CPU (ms): " +
                      ", ".join(f"{n} {v['cpu_ms']:.1f} / {v['wait_ms']:.1f}" for n, v in per_frame.items())}
    for key in ("tick", "tick_cpu", "prepare"):
        if f"{key}_ms_p99" in values:
            run[key] = {"n": int(float(values.get("observations", 0))),
                        **{k: float(values[f"{key}_ms_{k}"]) for k in ("median", "p99", "max")}}
    if "period_jitter_ms_p99" in values:
        run["node_jitter"] = {"n": int(values["period_jitter_intervals"]),
                              **{k: float(values[f"period_jitter_ms_{k}"]) for k in ("median", "p99", "max")}}
    return run


if __name__ == "__main__":
    main()
