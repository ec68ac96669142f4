"""Hand-eye calibration core: board detection, every OpenCV method, refusals, the YAML rgbd_node reads."""

import cv2
import numpy as np
import pytest

from groot_perception.calibration import (BoardSpec, BoardView, CalibrationError, check_intrinsics, find_board,
                                          pose_difference, render_board_view, solve_hand_eye, write_calibration)
from groot_common.camera import CameraIntrinsics
from groot_perception.rgbd import load_calibration
from groot_common.transforms import make_transform, matrix_to_quaternion, rotation_about_axis

K = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
INTRINSICS = CameraIntrinsics(640, 480, K)
SPEC = BoardSpec()
# The camera 1 m in front of the robot looking back at it (optical z towards -x of the base), 0.5 m up.
T_BASE_CAMERA = make_transform([1.0, 0.05, 0.5], matrix_to_quaternion(
    rotation_about_axis([0, 1, 0], -np.pi / 2) @ rotation_about_axis([0, 0, 1], -np.pi / 2)))
T_EE_BOARD = make_transform([0.0, 0.0, 0.08], matrix_to_quaternion(rotation_about_axis([1, 0, 0], 0.1)))


def ee_poses(n, rng, axes=None):
    poses = []
    for _ in range(n):
        axis = rng.normal(size=3) if axes is None else np.asarray(axes, float)
        R = rotation_about_axis(axis / np.linalg.norm(axis), rng.uniform(-0.5, 0.5))
        poses.append(make_transform(rng.uniform([0.4, -0.15, 0.2], [0.6, 0.15, 0.4]), matrix_to_quaternion(R)))
    return poses


def views_for(poses, rng=None, noise=0.0):
    views = []
    for T in poses:
        B = np.linalg.inv(T_BASE_CAMERA) @ T @ T_EE_BOARD
        if rng is not None and noise:
            B = B @ make_transform(rng.normal(0, noise, 3), matrix_to_quaternion(
                rotation_about_axis(rng.normal(size=3), rng.normal(0, noise * 10))))
        views.append(BoardView(B, 24, 0.1, np.zeros((0, 2)), np.zeros((0, 3))))
    return views


def render_board(T_camera_board, spec=SPEC):
    return render_board_view(T_camera_board, INTRINSICS, spec)


def test_the_board_pose_is_found_in_a_rendered_view():
    T = make_transform([-0.05, -0.07, 0.6], matrix_to_quaternion(rotation_about_axis([1, 0.3, 0], 0.4)))
    view = find_board(render_board(T), INTRINSICS, SPEC)
    assert view is not None and view.corners >= 20
    dt, dr = pose_difference(view.T_camera_board, T)
    # A 10 x 14 cm board about 120 px wide: position to a few mm, its tilt to a degree or two (PnP's limit here).
    assert dt < 0.004 and dr < 2.0 and view.reprojection_px < 0.5, (dt, dr, view.reprojection_px)
    assert find_board(np.full((480, 640), 128, np.uint8), INTRINSICS, SPEC) is None


def test_every_method_recovers_the_camera_and_the_best_is_kept():
    rng = np.random.default_rng(0)
    poses = ee_poses(20, rng)
    result = solve_hand_eye(poses, views_for(poses, rng, noise=0.0005), "eye_to_hand")
    dt, dr = pose_difference(result.transform, T_BASE_CAMERA)
    assert dt < 0.003 and dr < 0.2, (dt, dr)
    assert set(result.per_method) == {"tsai", "park", "horaud", "daniilidis", "andreff"}
    assert result.per_method[result.method]["residual_mm"] == min(r["residual_mm"] for r in result.per_method.values())
    assert any("(chosen)" in row for row in result.summary_rows())


def test_eye_in_hand_too():
    rng = np.random.default_rng(1)
    T_ee_camera = make_transform([0.05, 0.0, 0.04], matrix_to_quaternion(rotation_about_axis([0, 0, 1], np.pi / 2)))
    T_base_board = make_transform([0.6, 0.0, 0.0], [0, 0, 0, 1])
    poses = ee_poses(18, rng)
    views = [BoardView(np.linalg.inv(T @ T_ee_camera) @ T_base_board, 24, 0.1, np.zeros((0, 2)), np.zeros((0, 3)))
             for T in poses]
    result = solve_hand_eye(poses, views, "eye_in_hand")
    assert pose_difference(result.transform, T_ee_camera)[0] < 1e-4


def test_bad_sample_sets_are_refused_with_a_reason():
    rng = np.random.default_rng(2)
    poses = ee_poses(20, rng)
    views = views_for(poses)
    with pytest.raises(CalibrationError, match=r"7 poses with the board found \(of 20\): need at least 15"):
        solve_hand_eye(poses, views[:7] + [None] * 13)
    one_axis = ee_poses(20, rng, axes=[0, 0, 1])
    with pytest.raises(CalibrationError, match="about one axis"):
        solve_hand_eye(one_axis, views_for(one_axis))
    still = [make_transform(T[:3, 3], [0, 0, 0, 1]) for T in poses]
    with pytest.raises(CalibrationError, match="rotated at most 0.0°"):
        solve_hand_eye(still, views_for(still))
    with pytest.raises(CalibrationError, match="leaves the board moving"):
        solve_hand_eye(poses, views_for(poses[::-1]))   # images paired with the wrong poses
    with pytest.raises(ValueError, match="expected one of"):
        solve_hand_eye(poses, views, "eye_on_table")


def test_intrinsics_are_checked_from_the_same_detections():
    rng = np.random.default_rng(3)
    views = []
    for _ in range(8):
        T = make_transform(rng.uniform([-0.1, -0.1, 0.5], [0.0, 0.0, 0.7]), matrix_to_quaternion(
            rotation_about_axis(rng.normal(size=3), rng.uniform(0.2, 0.5))))
        views.append(find_board(render_board(T), INTRINSICS, SPEC))
    check = check_intrinsics(views, INTRINSICS)
    assert abs(check["fx_rel"]) < 0.04 and abs(check["cx_px"]) < 10 and check["rms_px"] < 0.5, check
    with pytest.raises(CalibrationError, match="need 5"):
        check_intrinsics(views[:3], INTRINSICS)


def test_the_written_file_is_what_rgbd_node_reads(tmp_path):
    path = tmp_path / "calibration" / "camera.yaml"
    write_calibration(path, T_BASE_CAMERA, "panda_link0", "camera_color_optical_frame")
    loaded = load_calibration(path)
    assert np.allclose(loaded.T_base_camera, T_BASE_CAMERA, atol=1e-6)
    assert (loaded.parent_frame, loaded.child_frame) == ("panda_link0", "camera_color_optical_frame")
