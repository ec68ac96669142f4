"""groot_calibrate: the stand-in check against its truth, solving a samples folder, capturing from ROS topics."""

import subprocess
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from groot_bridge.calibrate_tool import SIM_MAX_DEG, SIM_MAX_MM
from groot_perception.calibration_samples import save_samples
from groot_bridge.calibration_sim import SIM_BOARD, simulate_hand_eye
from groot_common import topics
from groot_perception.calibration import pose_difference, render_board_view
from groot_common.camera import CameraIntrinsics
from groot_common.messages import array_to_image, intrinsics_to_camera_info, matrix_to_pose
from groot_perception.rgbd import load_calibration
from groot_common.runtime import resolve_executable
from groot_common.transforms import make_transform, matrix_to_quaternion, rotation_about_axis

INTRINSICS = CameraIntrinsics(640, 480, np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]))
T_BASE_CAMERA = make_transform([1.0, 0.0, 0.45], matrix_to_quaternion(
    rotation_about_axis([0, 1, 0], -np.pi / 2) @ rotation_about_axis([0, 0, 1], -np.pi / 2)))
# The board on the hand, readable from the camera at the nominal pose (OpenCV's board frame: z into the board).
T_EE_BOARD = np.linalg.inv(make_transform([0.5, 0.0, 0.4], [0, 0, 0, 1])) @ T_BASE_CAMERA @ make_transform(
    [-0.08, -0.1, 0.6], [0, 0, 0, 1])


def synthetic_samples(n, seed=0):
    """End-effector poses and the grey views a camera at T_BASE_CAMERA has of a board on the hand."""
    rng = np.random.default_rng(seed)
    images, poses = [], []
    for _ in range(n):
        axis = rng.normal(size=3)
        T = make_transform(rng.uniform([0.45, -0.05, 0.35], [0.55, 0.05, 0.45]), matrix_to_quaternion(
            rotation_about_axis(axis / np.linalg.norm(axis), rng.uniform(0.15, 0.35))))
        view = render_board_view(np.linalg.inv(T_BASE_CAMERA) @ T @ T_EE_BOARD, INTRINSICS, SIM_BOARD, 80)
        images.append(np.repeat(view[:, :, None], 3, axis=2))
        poses.append(T)
    return images, poses


def calibrate(*args, **kwargs):
    return subprocess.run([resolve_executable("groot_bridge", "groot_calibrate"), *map(str, args)], capture_output=True,
                          text=True, timeout=kwargs.pop("timeout", 300), **kwargs)


def test_the_stand_in_check_meets_its_bounds():
    check = simulate_hand_eye(poses=15, seed=1, progress=False)
    assert check.views_found == 15
    assert check.error_mm <= SIM_MAX_MM and check.error_deg <= SIM_MAX_DEG, (check.error_mm, check.error_deg)
    assert abs(check.intrinsics["fx_rel"]) < 0.02 and abs(check.intrinsics["fy_rel"]) < 0.02


def test_a_samples_folder_is_solved_into_the_calibration_file(tmp_path):
    images, poses = synthetic_samples(16)
    save_samples(tmp_path / "samples", INTRINSICS, "camera_color_optical_frame", images, poses)
    out = tmp_path / "camera.yaml"
    board = ["--squares-x", 4, "--squares-y", 5, "--square", 0.04, "--marker", 0.03]
    solved = calibrate("solve", tmp_path / "samples", "--out", out, *board)
    assert solved.returncode == 0, solved.stderr + solved.stdout
    assert "(chosen)" in solved.stdout and "intrinsics from the same detections" in solved.stdout
    calibration = load_calibration(out)
    dt, dr = pose_difference(calibration.T_base_camera, T_BASE_CAMERA)
    assert dt < 0.01 and dr < 0.5, (dt, dr)   # the accuracy bound itself is the stand-in check above
    assert calibration.child_frame == "camera_color_optical_frame"
    few = tmp_path / "few"
    save_samples(few, INTRINSICS, "camera_color_optical_frame", images[:6], poses[:6])
    refused = calibrate("solve", few, "--out", tmp_path / "no.yaml", *board)
    assert refused.returncode == 1 and "6 poses with the board found (of 6): need at least 15" in refused.stderr
    assert not (tmp_path / "no.yaml").exists()


def test_capture_keeps_image_and_pose_pairs_from_the_graph(ros_context, ros_env, tmp_path):
    images, poses = synthetic_samples(1)
    node = Node("camera_and_arm", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    color = node.create_publisher(Image, topics.CAMERA_COLOR.name, topics.CAMERA_COLOR.qos)
    info = node.create_publisher(CameraInfo, topics.CAMERA_INFO.name, topics.CAMERA_INFO.qos)
    ee = node.create_publisher(PoseStamped, topics.EE_POSE.name, topics.EE_POSE.qos)
    capture = subprocess.Popen([resolve_executable("groot_bridge", "groot_calibrate"), "capture", "--out",
                                str(tmp_path / "samples")], env=ros_env, stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stamp = [1_000_000_000]

    def publish():
        stamp[0] += 33_000_000
        color.publish(array_to_image(images[0], "rgb8", stamp_ns=stamp[0], frame_id="camera_color_optical_frame"))
        info.publish(intrinsics_to_camera_info(INTRINSICS, stamp_ns=stamp[0], frame_id="camera_color_optical_frame"))
        msg = PoseStamped(pose=matrix_to_pose(poses[0]))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp[0] + 2_000_000, 10**9)
        msg.header.frame_id = "panda_link0"
        ee.publish(msg)

    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and capture.poll() is None:
            publish()
            executor.spin_once(timeout_sec=0.03)
            if color.get_subscription_count() and ee.get_subscription_count():
                break
        for _ in range(30):   # frames flowing before and between the key presses
            publish()
            executor.spin_once(timeout_sec=0.03)
        for _ in range(3):
            capture.stdin.write("\n")
            capture.stdin.flush()
            for _ in range(5):
                publish()
                executor.spin_once(timeout_sec=0.03)
        out, _ = capture.communicate("q\n", timeout=60)
    finally:
        if capture.poll() is None:
            capture.kill()
        executor.shutdown()
        node.destroy_node()
    assert capture.returncode == 0, out
    assert "3 samples" in out
    saved = sorted((tmp_path / "samples").glob("sample_*.png"))
    assert len(saved) == 3 and (tmp_path / "samples" / "camera.yaml").is_file()
