"""How fast policy_node stops the arm when its input stops: from the last valid input to the first zero twist.

    .venv/bin/python bench/watchdog_bench.py [--stops 30] [--checkpoint checkpoints/stack/policy.pt]

A probe feeds ``policy_node`` (realtime, the shipped checkpoint, its defaults) object points, joint states and the
end-effector pose at 20 Hz, as a camera and an arm would; after 1 s of valid input that moves the arm it stops all
of them at once, and the time from its last message to the first zero twist it receives is one stop. Repeated
``--stops`` times per condition: the camera's clock in sync with the robot's, 0.5 s ahead and 0.5 s behind. With
the default tolerances a camera clock off by 0.5 s is refused outright (no moving command at all, counted); with
``future_tolerance`` and ``max_stamp_skew`` raised to 1 s (a user who knows the offset) its frames are taken, and the
stop is still by receive time. The bar: p99 ≤ 100 ms in every condition. Results: bench/results/watchdog/.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from results_io import save_results

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 71
LOG_PATH = Path(tempfile.gettempdir()) / "groot_watchdog_bench_policy_node.log"
PERIOD_S = 0.05
CONDITIONS = [   # (name, camera clock offset s, policy_node parameters)
    ("in sync", 0.0, {}),
    ("camera 0.5 s ahead, defaults", 0.5, {}),
    ("camera 0.5 s behind, defaults", -0.5, {}),
    ("camera 0.5 s ahead, tolerances 1 s", 0.5, {"future_tolerance": 1.0, "max_stamp_skew": 1.0}),
    ("camera 0.5 s behind, tolerances 1 s", -0.5, {"max_stamp_skew": 1.0}),
]


def run_condition(name, offset_s, parameters, args, index):
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState, PointCloud2

    from groot_common import topics
    from groot_common.messages import make_header, make_joint_state, object_points_to_cloud
    from groot_common.osc import ARM_JOINT_NAMES, FINGER_JOINT_NAMES
    from groot_common.runtime import format_parameter, resolve_executable, ros_child_environment
    from groot_perception.pointcloud import load_workspace

    command = [resolve_executable("groot_policy", "policy_node"), "--ros-args", "--params-file",
               str(REPO / "config/policy_node.yaml"), "-p", f"checkpoint:={args.checkpoint.resolve()}",
               "-p", "enabled:=true"]
    for key, value in parameters.items():
        command += ["-p", f"{key}:={format_parameter(value)}"]
    log = open(LOG_PATH, "a")
    node_process = subprocess.Popen(command, env=ros_child_environment(domain_id=DOMAIN_ID), stdout=log,
                                    stderr=subprocess.STDOUT)
    node = Node(f"watchdog_bench_{index}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    points_pub = node.create_publisher(PointCloud2, topics.OBJECT_POINTS.name, topics.OBJECT_POINTS.qos)
    joints_pub = node.create_publisher(JointState, topics.JOINT_STATES_TOPIC.name, topics.JOINT_STATES_TOPIC.qos)
    ee_pub = node.create_publisher(PoseStamped, topics.EE_POSE.name, topics.EE_POSE.qos)
    twists = []
    node.create_subscription(TwistStamped, topics.CMD_TWIST.name, lambda m: twists.append((time.monotonic(), m)),
                             topics.CMD_TWIST.qos)
    workspace = load_workspace()
    centre = (np.asarray(workspace.minimum) + np.asarray(workspace.maximum)) / 2
    rng = np.random.default_rng(index)
    ids = np.repeat(np.array([1, 2], np.uint8), 512)

    def spin(seconds, publish):
        end, next_at, last = time.monotonic() + seconds, time.monotonic(), None
        while time.monotonic() < end:
            if publish and time.monotonic() >= next_at:
                stamp = node.get_clock().now().nanoseconds
                joints_pub.publish(make_joint_state(ARM_JOINT_NAMES + FINGER_JOINT_NAMES, [0.0] * 7 + [0.02, -0.02],
                                                    stamp_ns=stamp))
                ee = PoseStamped(header=make_header(stamp, "panda_link0"))
                ee.pose.position.x, ee.pose.position.z, ee.pose.orientation.w = centre[0], centre[2] + 0.1, 1.0
                ee_pub.publish(ee)
                xyz = rng.normal(centre, 0.02, (1024, 3)).astype(np.float32)
                points_pub.publish(object_points_to_cloud(xyz, ids, stamp_ns=stamp + int(offset_s * 1e9),
                                                          frame_id="panda_link0"))
                last = time.monotonic()
                next_at += PERIOD_S
            executor.spin_once(timeout_sec=0.002)
        return last

    moving = lambda m: any((m.twist.linear.x, m.twist.linear.y, m.twist.linear.z,
                            m.twist.angular.x, m.twist.angular.y, m.twist.angular.z))
    stops, moving_commands, refused_rounds = [], 0, 0
    try:
        deadline = time.monotonic() + 120
        while not (points_pub.get_subscription_count() and twists) and time.monotonic() < deadline:
            spin(0.2, publish=False)
        for _ in tqdm(range(args.stops), desc=name, unit="stop", leave=False):
            twists.clear()
            last = spin(1.0, publish=True)
            moved = [t for t, m in twists if moving(m)]
            moving_commands += len(moved)
            twists.clear()
            spin(0.4, publish=False)
            zeros = [t for t, m in twists if t >= last and not moving(m)]
            if not moved:
                refused_rounds += 1   # the arm never moved: nothing to stop
            elif zeros:
                stops.append((zeros[0] - last) * 1e3)
    finally:
        node_process.terminate()
        node_process.wait(timeout=30)
        node.destroy_node()
        log.close()
    return {"condition": name, "offset_s": offset_s, "parameters": parameters, "stops_ms": stops,
            "moving_commands": moving_commands, "rounds_without_motion": refused_rounds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--stops", type=int, default=30, help="stop events per condition")
    parser.add_argument("--checkpoint", type=Path, default=REPO / "checkpoints/stack/policy.pt")
    args = parser.parse_args()
    from groot_common.runtime import configure_ros_environment
    configure_ros_environment()
    import os
    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
    import rclpy
    LOG_PATH.write_text("")
    print(f"policy_node's log: {LOG_PATH}")
    rclpy.init()
    rows = []
    try:
        for index, (name, offset, parameters) in enumerate(CONDITIONS):
            rows.append(run_condition(name, offset, parameters, args, index))
    finally:
        rclpy.try_shutdown()
    lines = ["| camera clock | stops | last valid input → first zero twist: median / p99 / max ms | moving commands "
             "| rounds the arm never moved |", "|---|---|---|---|---|"]
    for r in rows:
        ms = np.asarray(r["stops_ms"])
        timing = (f"{np.median(ms):.1f} / {np.percentile(ms, 99):.1f} / {ms.max():.1f}" if ms.size else
                  "— (refused: no motion to stop)")
        lines.append(f"| {r['condition']} | {ms.size} | {timing} | {r['moving_commands']} | "
                     f"{r['rounds_without_motion']} of {args.stops} |")
    table = "\n".join(lines)
    save_results("watchdog", "watchdog", f"policy_node stop time, realtime, {args.checkpoint.parent.name} checkpoint, "
                 f"its defaults (stale_after 85 ms by receive time, checked at 200 Hz), 20 Hz input, {args.stops} "
                 "stops per condition", table, rows=rows)
    worst = max((np.percentile(r["stops_ms"], 99) for r in rows if r["stops_ms"]), default=float("nan"))
    print(f"\nworst p99: {worst:.1f} ms (bar 100 ms)")
    sys.exit(0 if worst <= 100.0 else 1)


if __name__ == "__main__":
    main()
