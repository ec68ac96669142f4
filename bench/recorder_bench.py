#!/usr/bin/env python3
"""Recorder benchmark: 30 Hz 640×480 rgb8 + 16UC1 + camera_info + joint_states into an MCAP bag.

A camera-like publisher process (sensor-data QoS for the camera, reliable joint states) runs for
``--duration`` seconds against (a) a bare raw subscriber that only counts — the baseline, DDS cost alone — and
(b) the real ``recorder_node``, in the same invocation. Reports messages received/sent, the subscriber's CPU
(cores, from /proc utime+stime over the publishing window) and, for the recorder, that the bag holds every
message with its original stamp. Results: bench/results/recorder/recorder.{json,md}.

    .venv/bin/python bench/recorder_bench.py [--duration 60] [--rate 30]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from results_io import save_results

REPO = Path(__file__).resolve().parents[1]
TOPICS = ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info",
          "/joint_states"]
LABELS = ["color rgb8", "depth 16UC1", "camera_info", "joint_states"]


def publish(count: int, rate: float, marker: str) -> None:
    """The camera + robot stand-in: waits for a subscriber on every topic, then publishes ``count`` frames."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import CameraInfo, Image, JointState

    from groot_common import topics
    from groot_common.camera import CameraIntrinsics
    from groot_common.messages import array_to_image, intrinsics_to_camera_info, make_joint_state
    from groot_common.runtime import configure_ros_environment

    configure_ros_environment()
    rclpy.init()
    node = Node("bench_camera")
    pubs = [node.create_publisher(Image, TOPICS[0], topics.SENSOR_DATA),
            node.create_publisher(Image, TOPICS[1], topics.SENSOR_DATA),
            node.create_publisher(CameraInfo, TOPICS[2], topics.SENSOR_DATA),
            node.create_publisher(JointState, TOPICS[3], topics.JOINT_STATES)]
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(1.0)  # settle: the data path opens shortly after matching is reported
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth = rng.integers(300, 3000, (480, 640), dtype=np.uint16)
    k = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]])
    Path(marker).write_text("start")
    start = time.monotonic()
    for i in range(count):
        while time.monotonic() < start + i / rate:
            time.sleep(0.001)
        stamp = time.time_ns()
        pubs[0].publish(array_to_image(rgb, "rgb8", stamp_ns=stamp, frame_id="camera"))
        pubs[1].publish(array_to_image(depth, "16UC1", stamp_ns=stamp, frame_id="camera"))
        pubs[2].publish(intrinsics_to_camera_info(CameraIntrinsics(640, 480, k), stamp_ns=stamp, frame_id="camera"))
        pubs[3].publish(make_joint_state([f"j{j}" for j in range(9)], np.zeros(9), stamp_ns=stamp))
    Path(marker).write_text("end")
    time.sleep(2.0)
    node.destroy_node()
    rclpy.try_shutdown()


def count_raw(out_path: str) -> None:
    """The baseline subscriber: raw subscriptions with the recorder's QoS choice, counting only."""
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from groot_common.runtime import configure_ros_environment
    from groot_common.topics import import_message_type

    configure_ros_environment()
    rclpy.init()
    node = Node("bench_counter")
    counts = {t: 0 for t in TOPICS}
    types = ["sensor_msgs/msg/Image", "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/JointState"]
    for topic, type_name in zip(TOPICS, types):
        reliability = ReliabilityPolicy.RELIABLE if topic == "/joint_states" else ReliabilityPolicy.BEST_EFFORT
        node.create_subscription(import_message_type(type_name), topic,
                                 lambda raw, t=topic: counts.__setitem__(t, counts[t] + 1),
                                 QoSProfile(depth=10, reliability=reliability), raw=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, Exception):
        pass
    Path(out_path).write_text(json.dumps(counts))
    rclpy.try_shutdown()


def cpu_seconds(pid: int) -> np.ndarray:
    """(user, system) CPU seconds of a process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return np.array([int(fields[11]), int(fields[12])]) / os.sysconf("SC_CLK_TCK")


def run(kind: str, count: int, rate: float, domain_id: int, work: Path) -> dict:
    from groot_common.bags import bag_topics, header_stamp_ns, iter_messages
    from groot_common.runtime import resolve_executable, ros_child_environment

    env = ros_child_environment(domain_id=domain_id)
    marker, counts_path = work / f"{kind}.marker", work / f"{kind}.counts"
    if kind == "recorder":
        command = [resolve_executable("groot_bridge", "recorder_node"), "--ros-args", "-p",
                   f"output_dir:={work}", "-p", "split_on_episode:=false", "-p", "bag_name:=bench", "-p",
                   "topics:=[" + ", ".join(f"'{t}'" for t in TOPICS) + "]"]
    else:
        command = [sys.executable, __file__, "--role", "count", "--out", str(counts_path)]
    subscriber = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    publisher = subprocess.Popen([sys.executable, __file__, "--role", "publish", "--count", str(count), "--rate",
                                  str(rate), "--out", str(marker)], env=env)
    while not marker.exists() or marker.read_text() != "start":
        time.sleep(0.01)
    cpu0, t0 = cpu_seconds(subscriber.pid), time.monotonic()
    while marker.read_text() != "end":
        time.sleep(0.05)
    time.sleep(0.5)  # the last frames in flight
    cpu1, t1 = cpu_seconds(subscriber.pid), time.monotonic()
    publisher.wait(timeout=60)
    subscriber.send_signal(signal.SIGINT)
    subscriber.wait(timeout=60)
    user, system = (cpu1 - cpu0) / (t1 - t0)
    row = {"subscriber": kind, "sent_per_topic": count, "cpu_cores": user + system, "user_cores": user,
           "system_cores": system, "window_s": t1 - t0}
    if kind == "recorder":
        bag = work / "bench"
        row["received"] = {t.name: t.count for t in bag_topics(bag)}
        stamps = [header_stamp_ns(raw) for *_, raw in iter_messages(bag, [TOPICS[0]])]
        row["color_stamps_unique_and_ordered"] = bool(len(set(stamps)) == len(stamps) and stamps == sorted(stamps))
        row["bag_mb"] = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
    else:
        row["received"] = json.loads(counts_path.read_text())
    row["lost"] = int(sum(count - row["received"].get(t, 0) for t in TOPICS))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--role", choices=["bench", "publish", "count"], default="bench", help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--out", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "publish":
        return publish(args.count, args.rate, args.out)
    if args.role == "count":
        return count_raw(args.out)
    count = int(round(args.duration * args.rate))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for index, kind in enumerate(["baseline", "recorder"]):
            print(f"{kind}: {count} frames per topic at {args.rate:g} Hz ...", flush=True)
            rows.append(run(kind, count, args.rate, 95 + index, Path(tmp)))
    table = ("| subscriber | " + " | ".join(LABELS) + " | lost | CPU cores (user + system) |\n|---|---|---|---|---|---|---|\n")
    table += "\n".join(f"| {r['subscriber']} | " + " | ".join(f"{r['received'].get(t, 0)}/{count}" for t in TOPICS)
                       + f" | {r['lost']} | {r['cpu_cores']:.3f} ({r['user_cores']:.3f} + {r['system_cores']:.3f}) |"
                       for r in rows)
    save_results("recorder", "recorder", f"Recorder benchmark (640x480 rgb8 + 16UC1 + camera_info + joint_states at "
                 f"{args.rate:g} Hz for {args.duration:g} s)", table, rate_hz=args.rate, duration_s=args.duration,
                 rows=rows)


if __name__ == "__main__":
    main()
