"""RGB-D preparation: crop + resize with matching intrinsics, frame checks, stamps, calibration files."""

import numpy as np
import pytest

from groot_common.camera import CameraIntrinsics
from groot_perception.rgbd import RgbdFrame, StampGuard, check_frame, crop_box, load_calibration, prepare_frame

K = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]])


def project(k, point):
    uvw = k @ point
    return uvw[:2] / uvw[2]


def frame_with_marker(point):
    color = np.zeros((480, 640, 3), np.uint8)
    u, v = np.round(project(K, point)).astype(int)
    color[v - 6:v + 7, u - 6:u + 7] = 255
    depth = np.full((480, 640), 1000, np.uint16)
    depth[v - 6:v + 7, u - 6:u + 7] = 700
    return RgbdFrame(color, depth, CameraIntrinsics(640, 480, K))


def test_crop_and_resize_keep_projection_and_content_aligned():
    point = np.array([0.12, -0.05, 0.7])
    out = prepare_frame(frame_with_marker(point), 224, 224)
    assert out.color.shape == (224, 224, 3) and out.depth.shape == (224, 224)
    assert (out.intrinsics.width, out.intrinsics.height) == (224, 224)
    expected = project(out.intrinsics.k, point)
    weight = out.color[:, :, 0].astype(float)  # area resampling preserves the marker's intensity centroid
    v, u = np.indices(weight.shape)
    assert np.allclose([(u * weight).sum() / weight.sum(), (v * weight).sum() / weight.sum()], expected, atol=0.2)
    dv, du = np.nonzero(out.depth == 700)  # nearest sampling: within half a source pixel
    assert np.allclose([du.mean(), dv.mean()], expected, atol=0.5)


def test_depth_is_resized_without_inventing_values():
    out = prepare_frame(frame_with_marker(np.array([0.0, 0.0, 0.7])), 224, 224)
    assert set(np.unique(out.depth)) <= {700, 1000}


def test_crop_box_is_centred_for_either_aspect():
    assert crop_box(640, 480, 224, 224) == (80, 0, 480, 480)
    assert crop_box(480, 640, 224, 224) == (0, 80, 480, 480)
    assert crop_box(224, 224, 224, 224) == (0, 0, 224, 224)


def test_bad_frames_are_refused_with_the_reason():
    f = frame_with_marker(np.array([0.0, 0.0, 0.7]))
    with pytest.raises(ValueError, match="expected depth registered to color"):
        check_frame(f.color, f.depth[:, :600], f.intrinsics)
    with pytest.raises(ValueError, match=r"camera_info 320x240 and color 640x480"):
        check_frame(f.color, f.depth, CameraIntrinsics(320, 240, K))
    with pytest.raises(ValueError, match="depth image: expected"):
        check_frame(f.color, f.depth.astype(np.int32), f.intrinsics)


def test_stamp_guard_drops_out_of_order_and_stale_frames():
    guard = StampGuard(max_age_ns=200_000_000)
    assert guard.check(1_000, now_ns=1_000) == ""
    assert "out of order" in guard.check(900, now_ns=2_000)
    assert guard.check(1_000, now_ns=2_000) == ""          # a re-sent frame passes (lockstep recovery)
    assert "stale" in guard.check(2_000, now_ns=500_000_000)
    assert guard.check(400_000_000, now_ns=500_000_000) == ""


def test_calibration_file(tmp_path):
    path = tmp_path / "cam.yaml"
    path.write_text("parent_frame: panda_link0\nchild_frame: camera_color_optical_frame\n"
                    "translation: [1.0, 0.0, 0.5]\nrotation: [0.0, 0.0, 0.0, 1.0]\n")
    calibration = load_calibration(path)
    assert calibration.parent_frame == "panda_link0" and np.allclose(calibration.T_base_camera[:3, 3], [1, 0, 0.5])
    path.write_text("parent_frame: a\nchild_frame: b\ntranslation: [1, 0]\nrotation: [0, 0, 0, 1]\n")
    with pytest.raises(ValueError, match="translation: expected 3 finite values"):
        load_calibration(path)
    path.write_text("translation: [1, 0, 0]\n")
    with pytest.raises(ValueError, match="expected parent_frame, child_frame"):
        load_calibration(path)
    with pytest.raises(ValueError, match="not found"):
        load_calibration(tmp_path / "missing.yaml")
