"""Intrinsics follow resizing and cropping: a 3-D point projects to the same image content."""

import numpy as np
import pytest

from groot_common.camera import CameraIntrinsics

K = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]])


def project(intrinsics, point):
    uvw = intrinsics.k @ point
    return uvw[:2] / uvw[2]


def test_crop_shifts_the_principal_point():
    cam = CameraIntrinsics(640, 480, K)
    crop = cam.cropped(80, 0, 480, 480)
    p = np.array([0.1, -0.05, 0.8])
    assert np.allclose(project(crop, p), project(cam, p) - [80, 0])
    assert (crop.width, crop.height) == (480, 480)


def test_resize_scales_pixel_centres():
    cam = CameraIntrinsics(480, 480, K - np.array([[0, 0, 80], [0, 0, 0], [0, 0, 0]]))
    small = cam.resized(224, 224)
    p = np.array([0.1, -0.05, 0.8])
    u, v = project(cam, p)
    s = 224 / 480
    assert np.allclose(project(small, p), [(u + 0.5) * s - 0.5, (v + 0.5) * s - 0.5])


def test_bad_intrinsics_and_crops_are_refused():
    with pytest.raises(ValueError, match="positive focal lengths"):
        CameraIntrinsics(640, 480, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="does not fit"):
        CameraIntrinsics(640, 480, K).cropped(400, 0, 480, 480)
