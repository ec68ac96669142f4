"""Message ⇄ numpy conversions: round trips, layouts, and malformed input (docs/architecture.md)."""

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from groot_common.camera import CameraIntrinsics
from groot_common.messages import (
    OBJECT_POINT_DTYPE, array_to_cloud, array_to_image, camera_info_to_intrinsics, cloud_to_array,
    cloud_to_object_points, depth_to_metres, image_to_array, intrinsics_to_camera_info, joint_positions,
    make_joint_state, matrix_to_transform, ns_to_stamp, object_points_to_cloud, stamp_to_ns, transform_to_matrix)
from groot_common.transforms import make_transform, rotation_about_axis

RNG = np.random.default_rng(0)

SAMPLES = {
    "rgb8": RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8),
    "bgr8": RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8),
    "mono8": RNG.integers(0, 256, (5, 7), dtype=np.uint8),
    "16UC1": RNG.integers(0, 65536, (5, 7), dtype=np.uint16),
    "32FC1": RNG.standard_normal((5, 7)).astype(np.float32),
}


def raw_image(array, encoding, step, big_endian=False):
    """An Image built by hand with ``step`` bytes per row (padding filled with 0xAB)."""
    msg = Image(height=array.shape[0], width=array.shape[1], encoding=encoding, is_bigendian=int(big_endian),
                step=step)
    stored = array.astype(array.dtype.newbyteorder(">")) if big_endian else array
    rows = stored.reshape(array.shape[0], -1).view(np.uint8)
    padded = np.full((array.shape[0], step), 0xAB, np.uint8)
    padded[:, : rows.shape[1]] = rows
    msg.data = padded.tobytes()
    return msg


@pytest.mark.parametrize("encoding", sorted(SAMPLES))
def test_image_round_trip_every_encoding(encoding):
    array = SAMPLES[encoding]
    msg = array_to_image(array, encoding, stamp_ns=1_500_000_123, frame_id="camera")
    assert msg.step == array.shape[1] * array.itemsize * (3 if array.ndim == 3 else 1)
    assert stamp_to_ns(msg.header.stamp) == 1_500_000_123 and msg.header.frame_id == "camera"
    out = image_to_array(msg)
    assert out.dtype == array.dtype and np.array_equal(out, array)


def test_image_read_is_zero_copy():
    msg = array_to_image(SAMPLES["rgb8"], "rgb8")
    out = image_to_array(msg)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))


@pytest.mark.parametrize("encoding", ["rgb8", "16UC1", "32FC1"])
def test_padded_rows_are_read_without_the_padding(encoding):
    array = SAMPLES[encoding]
    row_bytes = array.shape[1] * array.itemsize * (3 if array.ndim == 3 else 1)
    msg = raw_image(array, encoding, step=row_bytes + 12)
    assert np.array_equal(image_to_array(msg), array)


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_big_endian_images_are_swapped_to_native(encoding):
    array = SAMPLES[encoding]
    msg = raw_image(array, encoding, step=array.shape[1] * array.itemsize, big_endian=True)
    out = image_to_array(msg)
    assert out.dtype.isnative and np.array_equal(out, array)


def test_32fc1_nan_and_inf_survive_the_round_trip():
    depth = np.array([[0.5, np.nan], [np.inf, -np.inf]], np.float32)
    out = image_to_array(array_to_image(depth, "32FC1"))
    assert np.array_equal(out, depth, equal_nan=True)


def test_depth_to_metres_marks_invalid_pixels_nan():
    mm = np.array([[0, 1000], [1500, 65535]], np.uint16)
    metres = depth_to_metres(mm, "16UC1")
    assert np.isnan(metres[0, 0]) and metres[0, 1] == pytest.approx(1.0) and metres[1, 0] == pytest.approx(1.5)
    m = depth_to_metres(np.array([[0.0, np.nan, 0.7, -1.0]], np.float32), "32FC1")
    assert np.isnan(m[0, [0, 1, 3]]).all() and m[0, 2] == pytest.approx(0.7)
    with pytest.raises(ValueError, match="expected encoding 16UC1 or 32FC1, got 'rgb8'"):
        depth_to_metres(SAMPLES["rgb8"], "rgb8", source="/groot/rgbd/depth")


def test_step_shorter_than_a_row_is_rejected_naming_step():
    msg = raw_image(SAMPLES["16UC1"], "16UC1", step=14)
    msg.step = 10
    msg.data = bytes(5 * 10)
    with pytest.raises(ValueError, match=r"Image on /cam: step 10 .* expected step >= width\*channels\*bytes = 14"):
        image_to_array(msg, source="/cam")


def test_data_shorter_than_height_times_step_is_rejected():
    msg = array_to_image(SAMPLES["rgb8"], "rgb8")
    msg.data = bytes(msg.data)[:-1]
    with pytest.raises(ValueError, match=r"data has 104 bytes, expected height\*step = 5\*21 = 105"):
        image_to_array(msg)


def test_unknown_encoding_is_rejected_naming_the_encoding():
    msg = array_to_image(SAMPLES["rgb8"], "rgb8")
    msg.encoding = "yuv422"
    with pytest.raises(ValueError, match="unknown encoding 'yuv422', expected one of rgb8"):
        image_to_array(msg)


def test_unexpected_encoding_is_rejected_with_what_was_expected():
    msg = array_to_image(SAMPLES["rgb8"], "rgb8")
    with pytest.raises(ValueError, match="Image on /groot/rgbd/depth: expected encoding 16UC1 or 32FC1, got 'rgb8'"):
        image_to_array(msg, source="/groot/rgbd/depth", expected_encodings=("16UC1", "32FC1"))


def test_array_to_image_rejects_wrong_dtype_and_shape():
    with pytest.raises(ValueError, match="expected dtype uint16"):
        array_to_image(SAMPLES["mono8"], "16UC1")
    with pytest.raises(ValueError, match=r"expected shape \(H, W, 3\)"):
        array_to_image(SAMPLES["mono8"], "rgb8")


def test_camera_info_round_trip():
    k = np.array([[300.0, 0, 111.5], [0, 301.0, 112.5], [0, 0, 1]])
    intrinsics = CameraIntrinsics(224, 224, k, "plumb_bob", (0.1, -0.01, 0.0, 0.0, 0.001))
    msg = intrinsics_to_camera_info(intrinsics, stamp_ns=42, frame_id="cam")
    back = camera_info_to_intrinsics(msg)
    assert back.width == 224 and back.height == 224 and np.array_equal(back.k, k)
    assert back.d == intrinsics.d and back.distortion_model == "plumb_bob"
    assert np.allclose(np.asarray(msg.p).reshape(3, 4)[:, :3], k)


def test_uncalibrated_camera_info_is_rejected():
    msg = CameraInfo(width=640, height=480)
    with pytest.raises(ValueError, match="CameraInfo on /camera/color/camera_info: .*positive focal lengths"):
        camera_info_to_intrinsics(msg, source="/camera/color/camera_info")


def test_transform_round_trip():
    matrix = make_transform([0.5, -0.2, 1.4], [0, 0, 0, 1])
    matrix[:3, :3] = rotation_about_axis([1, 2, 3], 2.5)
    msg = matrix_to_transform(matrix, "panda_link0", "camera_color_optical_frame", stamp_ns=7)
    back, parent, child = transform_to_matrix(msg)
    assert parent == "panda_link0" and child == "camera_color_optical_frame"
    assert np.allclose(back, matrix, atol=1e-12)


def test_transform_with_bad_quaternion_or_frames_is_rejected():
    msg = matrix_to_transform(np.eye(4), "base", "camera")
    msg.transform.rotation.w = 0.0
    with pytest.raises(ValueError, match="expected a unit quaternion, got norm 0.0000"):
        transform_to_matrix(msg, source="/groot/camera_extrinsics")
    msg = matrix_to_transform(np.eye(4), "base", "camera")
    msg.child_frame_id = ""
    with pytest.raises(ValueError, match="expected header.frame_id .* and child_frame_id"):
        transform_to_matrix(msg)
    with pytest.raises(ValueError, match="not orthonormal"):
        matrix_to_transform(np.diag([2.0, 1, 1, 1]), "base", "camera")


def test_object_points_cloud_round_trip():
    xyz = RNG.standard_normal((1024, 3)).astype(np.float32)
    ids = np.repeat([1, 2], 512).astype(np.uint8)
    msg = object_points_to_cloud(xyz, ids, stamp_ns=5, frame_id="panda_link0")
    assert [f.name for f in msg.fields] == ["x", "y", "z", "object"]
    assert msg.point_step == 16 and msg.row_step == 16 * 1024 and msg.height == 1
    out_xyz, out_ids = cloud_to_object_points(msg)
    assert np.array_equal(out_xyz, xyz) and np.array_equal(out_ids, ids)


def test_cloud_with_padded_rows_and_big_endian_fields():
    points = np.zeros(6, np.dtype([("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("object", "u1")]))
    points["x"], points["y"], points["z"], points["object"] = np.arange(6), -np.arange(6), 1.5, [1, 1, 1, 2, 2, 2]
    point_step = points.dtype.itemsize
    rows = points.view(np.uint8).reshape(2, 3 * point_step)
    padded = np.zeros((2, 3 * point_step + 8), np.uint8)
    padded[:, : 3 * point_step] = rows
    fields = [PointField(name=n, offset=o, datatype=d, count=1)
              for n, o, d in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("object", 12, 2))]
    msg = PointCloud2(height=2, width=3, fields=fields, is_bigendian=True, point_step=point_step,
                      row_step=3 * point_step + 8, is_dense=True)
    msg.data = padded.tobytes()
    xyz, ids = cloud_to_object_points(msg)
    assert np.array_equal(xyz[:, 0], np.arange(6)) and np.array_equal(xyz[:, 1], -np.arange(6))
    assert np.array_equal(ids, [1, 1, 1, 2, 2, 2])


def test_malformed_clouds_are_rejected():
    msg = object_points_to_cloud(np.zeros((4, 3), np.float32), np.ones(4, np.uint8))
    msg.data = bytes(msg.data)[:-3]
    with pytest.raises(ValueError, match=r"data has 61 bytes, expected height\*row_step = 1\*64 = 64"):
        cloud_to_array(msg)
    msg = object_points_to_cloud(np.zeros((4, 3), np.float32), np.ones(4, np.uint8))
    msg.fields[0].datatype = 42
    with pytest.raises(ValueError, match="field 'x' has datatype 42"):
        cloud_to_array(msg)
    cloud = array_to_cloud(np.zeros(3, np.dtype([("x", "f4"), ("y", "f4")])))
    with pytest.raises(ValueError, match=r"missing fields \['z', 'object'\]"):
        cloud_to_object_points(cloud, source="/groot/object_points")


def test_object_point_layout_is_the_contract():
    assert OBJECT_POINT_DTYPE.itemsize == 16
    assert [OBJECT_POINT_DTYPE.fields[n][1] for n in ("x", "y", "z", "object")] == [0, 4, 8, 12]


def test_joint_positions_reorders_and_validates():
    msg = make_joint_state(["b", "a", "c"], [2.0, 1.0, 3.0], stamp_ns=10)
    assert joint_positions(msg, ["a", "b"]).tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match=r"missing joints \['d'\]"):
        joint_positions(msg, ["a", "d"], source="/joint_states")
    msg.position = [1.0, float("nan"), 2.0]
    with pytest.raises(ValueError, match="non-finite joint positions"):
        joint_positions(msg, ["a"])


def test_stamp_conversion_round_trip():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_797_000_000_123_456_789):
        assert stamp_to_ns(ns_to_stamp(ns)) == ns
    with pytest.raises(ValueError):
        ns_to_stamp(-1)


def test_new_episode_id_reads_only_start_events_of_another_episode():
    from groot_common.messages import new_episode_id
    assert new_episode_id('{"event": "start", "episode_id": "a"}', None) == "a"
    assert new_episode_id('{"event": "start", "episode_id": "a"}', "a") is None     # latched re-delivery
    assert new_episode_id('{"event": "end", "episode_id": "b"}', "a") is None
    assert new_episode_id("not json", "a") is None and new_episode_id("[1]", None) is None


def test_episode_event_is_the_json_object_or_none():
    from groot_common.messages import episode_event
    assert episode_event('{"event": "end", "success": false}') == {"event": "end", "success": False}
    assert episode_event("not json") is None and episode_event("[1]") is None
