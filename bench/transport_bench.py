#!/usr/bin/env python3
"""Transport benchmark: 640×480 rgb8 + 16UC1 at 30 Hz, sensor-data QoS, between two processes.

Runs the exchange twice in one invocation — with the project's Fast DDS profile and with Fast DDS' defaults
(both with localhost-only discovery) — and prints received/sent and latency (median, p99, max; header stamp
set just before ``publish()`` to callback entry, one host clock). Results go to ``bench/results/transport/``.

    .venv/bin/python bench/transport_bench.py [--duration 20] [--rate 30]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from results_io import results_dir, save_results

TOPICS = {"color": ("/bench/color", "rgb8"), "depth": ("/bench/depth", "16UC1")}
SETTLE_S = 1.0
CONFIGS = {"project profile": "", "Fast DDS defaults": "default"}


def run_publisher(count: int, rate: float) -> None:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    from groot_common.messages import array_to_image
    from groot_common.runtime import configure_ros_environment
    from groot_common.topics import SENSOR_DATA

    configure_ros_environment()
    rclpy.init()
    node = Node("bench_publisher")
    publishers = {k: node.create_publisher(Image, topic, SENSOR_DATA) for k, (topic, _) in TOPICS.items()}
    deadline = time.monotonic() + 15.0
    while any(p.get_subscription_count() == 0 for p in publishers.values()) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    # Matching is reported before the data path (shared-memory ports) is fully open; best-effort samples
    # sent in that window are lost on any configuration, so the measurement starts after a settle time.
    settle_end = time.monotonic() + SETTLE_S
    while time.monotonic() < settle_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    rng = np.random.default_rng(0)
    frames = {"color": rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
              "depth": rng.integers(0, 5000, (480, 640), dtype=np.uint16)}
    messages = {k: array_to_image(frames[k], TOPICS[k][1], frame_id="camera") for k in TOPICS}
    start = time.monotonic()
    for i in range(count):
        target = start + i / rate
        while time.monotonic() < target:
            time.sleep(min(0.002, max(0.0, target - time.monotonic())))
        for key, publisher in publishers.items():
            msg = messages[key]
            now = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
            publisher.publish(msg)
    time.sleep(1.0)  # let the last frames drain before the participant goes away
    node.destroy_node()
    rclpy.try_shutdown()


def run_subscriber(count: int, duration: float, out_path: str) -> None:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    from groot_common.runtime import configure_ros_environment
    from groot_common.topics import SENSOR_DATA

    configure_ros_environment()
    rclpy.init()
    node = Node("bench_subscriber")
    latencies = {k: [] for k in TOPICS}

    def callback(key):
        def on_image(msg):
            now = time.time_ns()
            latencies[key].append((now - (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)) / 1e6)
        return on_image

    subscriptions = [node.create_subscription(Image, topic, callback(k), SENSOR_DATA) for k, (topic, _) in TOPICS.items()]
    print("ready", flush=True)
    deadline = time.monotonic() + duration + 20.0
    while time.monotonic() < deadline and min(len(v) for v in latencies.values()) < count:
        rclpy.spin_once(node, timeout_sec=0.1)
        if any(latencies.values()) and time.monotonic() > deadline - 15.0:
            break  # publisher has finished well before this point
    Path(out_path).write_text(json.dumps(latencies))
    del subscriptions
    node.destroy_node()
    rclpy.try_shutdown()


def run_config(name: str, profile_override: str, count: int, rate: float, duration: float, domain_id: int) -> dict:
    from groot_common.runtime import ros_child_environment

    env = ros_child_environment(domain_id=domain_id, GROOT_FASTDDS_PROFILE=profile_override)
    if not profile_override:
        env.pop("GROOT_FASTDDS_PROFILE", None)
    out_path = results_dir("transport") / f"transport-{domain_id}.tmp"
    script = str(Path(__file__).resolve())
    sub = subprocess.Popen([sys.executable, script, "--role", "sub", "--count", str(count), "--duration",
                            str(duration), "--out", str(out_path)], env=env, stdout=subprocess.PIPE, text=True)
    sub.stdout.readline()  # "ready"
    pub = subprocess.Popen([sys.executable, script, "--role", "pub", "--count", str(count), "--rate", str(rate)],
                           env=env)
    pub.wait(timeout=duration + 60)
    sub.wait(timeout=duration + 60)
    latencies = json.loads(out_path.read_text())
    out_path.unlink()
    row = {"config": name, "sent": count}
    for key, values in latencies.items():
        v = np.asarray(values) if values else np.asarray([np.nan])
        row[key] = {"received": len(values), "median_ms": float(np.median(v)),
                    "p99_ms": float(np.percentile(v, 99)), "max_ms": float(np.max(v))}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--role", choices=["bench", "pub", "sub"], default="bench", help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per configuration (default 20)")
    parser.add_argument("--rate", type=float, default=30.0, help="frames per second (default 30)")
    parser.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--out", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "pub":
        return run_publisher(args.count, args.rate)
    if args.role == "sub":
        return run_subscriber(args.count, args.duration, args.out)

    count = int(round(args.duration * args.rate))
    rows = []
    for index, (name, override) in enumerate(CONFIGS.items()):
        print(f"running '{name}': {count} frames of each stream at {args.rate:g} Hz ...", flush=True)
        rows.append(run_config(name, override, count, args.rate, args.duration, 90 + index))
    header = "| config | stream | received/sent | median ms | p99 ms | max ms |\n|---|---|---|---|---|---|\n"
    lines = [f"| {r['config']} | {k} 640x480 {TOPICS[k][1]} | {r[k]['received']}/{r['sent']} | "
             f"{r[k]['median_ms']:.2f} | {r[k]['p99_ms']:.2f} | {r[k]['max_ms']:.2f} |" for r in rows for k in TOPICS]
    table = header + "\n".join(lines)
    save_results("transport", "transport", "Transport benchmark", table, rate_hz=args.rate, duration_s=args.duration,
                 qos="sensor data (best effort, keep last 1)", rows=rows)


if __name__ == "__main__":
    main()
