"""``groot_calibrate capture``: keep (camera image, end-effector pose) pairs from the live graph on Enter.

Subscribes ``/camera/color/image_raw``, ``/camera/color/camera_info`` and ``/robot/ee_pose``. Move the arm to a
pose (the whole board in view, the arm still), press Enter: the newest image and the end-effector pose nearest
its stamp (within ``MAX_POSE_GAP_S``) are kept. ``q`` (or end of input) writes the samples folder.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import List, Optional, TextIO

import numpy as np

from groot_common import topics
from groot_common.messages import camera_info_to_intrinsics, color_image_to_rgb, pose_to_matrix, stamp_to_ns
from groot_common.runtime import configure_ros_environment
from groot_perception.calibration_samples import save_samples

MAX_POSE_GAP_S = 0.05


def capture_samples(folder: Path, stdin: TextIO, timeout_s: float = 30.0, log=print) -> int:
    configure_ros_environment()
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo, Image

    rclpy.init()
    node = rclpy.create_node("groot_calibrate_capture")
    lock = threading.Lock()
    latest = {"image": None, "info": None}
    poses: List = []   # (stamp_ns, 4x4), the newest 200

    def on_image(msg):
        with lock:
            latest["image"] = msg

    def on_info(msg):
        with lock:
            latest["info"] = msg

    def on_pose(msg):
        with lock:
            poses.append((stamp_to_ns(msg.header.stamp), pose_to_matrix(msg.pose)))
            del poses[:-200]

    node.create_subscription(Image, topics.CAMERA_COLOR.name, on_image, topics.CAMERA_COLOR.qos)
    node.create_subscription(CameraInfo, topics.CAMERA_INFO.name, on_info, topics.CAMERA_INFO.qos)
    node.create_subscription(PoseStamped, topics.EE_POSE.name, on_pose, topics.EE_POSE.qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, name="capture-spin", daemon=True)
    spinner.start()
    images, kept, intrinsics, frame_id = [], [], None, "camera_color_optical_frame"
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with lock:
                ready = latest["image"] is not None and latest["info"] is not None and poses
            if ready:
                break
            time.sleep(0.05)
        else:
            raise RuntimeError(f"nothing on {topics.CAMERA_COLOR.name}, {topics.CAMERA_INFO.name} and "
                               f"{topics.EE_POSE.name} within {timeout_s:g} s: are the camera and the arm driver up?")
        log("ready: move the arm, keep the board in view, press Enter to keep a sample, q to finish")
        for line in stdin:
            if line.strip().lower() == "q":
                break
            with lock:
                image_msg, info_msg, pose_list = latest["image"], latest["info"], list(poses)
            stamp = stamp_to_ns(image_msg.header.stamp)
            gap, pose = min(((abs(s - stamp), p) for s, p in pose_list), key=lambda item: item[0])
            if gap > MAX_POSE_GAP_S * 1e9:
                log(f"not kept: the nearest end-effector pose is {gap / 1e6:.0f} ms from the image (limit "
                    f"{MAX_POSE_GAP_S * 1e3:.0f} ms); is the arm driver publishing?")
                continue
            images.append(np.ascontiguousarray(color_image_to_rgb(image_msg, source=topics.CAMERA_COLOR.name)))
            kept.append(pose)
            intrinsics = camera_info_to_intrinsics(info_msg, source=topics.CAMERA_INFO.name)
            frame_id = info_msg.header.frame_id or frame_id
            log(f"sample {len(kept)} kept")
    finally:
        # Join the spinner before tearing down: Executor.shutdown destroys the guard condition a thread still
        # inside spin() waits on, which aborted the process at exit ("terminate called without an active
        # exception").
        stop.set()
        spinner.join(timeout=5.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if kept:
        save_samples(Path(folder), intrinsics, frame_id, images, kept)
    return len(kept)
