"""Back-projection to base-frame object points, fixed point counts, reuse on empty masks, grouping."""

from pathlib import Path

import numpy as np
import pytest

from groot_common.camera import CameraIntrinsics
from groot_perception.pointcloud import (ObjectCloudState, Workspace, backproject, extent_centre,
                                         farthest_point_sample, group_points, load_workspace, object_points,
                                         squared_distances)
from groot_common.transforms import make_transform, matrix_to_quaternion, rotation_about_axis

REPO = Path(__file__).resolve().parents[3]
K = np.array([[200.0, 0, 111.5], [0, 200.0, 111.5], [0, 0, 1]])
CAMERA = CameraIntrinsics(224, 224, K)


def plane_scene(depth=1.0):
    """A fronto-parallel plane at ``depth`` with a 40x40 px object (id 1) and robot pixels (id 2)."""
    d = np.full((224, 224), depth, np.float32)
    masks = np.zeros((224, 224), np.uint8)
    masks[90:130, 100:140] = 1
    masks[0:20, :] = 2
    return d, masks


def test_backprojection_inverts_the_pinhole_projection():
    d, _ = plane_scene(0.8)
    p = backproject(d, CAMERA).reshape(224, 224, 3)
    u, v = 150, 40
    assert np.allclose(p[v, u], [(u - 111.5) * 0.8 / 200, (v - 111.5) * 0.8 / 200, 0.8], atol=1e-6)


def test_points_land_in_the_base_frame_with_the_extrinsics():
    d, masks = plane_scene(1.0)
    T = make_transform([0.5, 0.0, 1.0], matrix_to_quaternion(rotation_about_axis([1, 0, 0], np.pi)))
    points = object_points(d, masks, CAMERA, T, [1], rng=np.random.default_rng(0))
    assert points.shape == (1, 512, 3) and points.dtype == np.float32
    assert np.allclose(points[0, :, 2], 0.0, atol=1e-6)  # camera 1 m above, looking down: the plane is z = 0
    u = np.arange(100, 140)
    assert points[0, :, 0].min() >= 0.5 + (100 - 111.5) / 200 - 1e-6
    assert points[0, :, 0].max() <= 0.5 + (139 - 111.5) / 200 + 1e-6


def test_invalid_depth_is_dropped_and_the_robot_ignored():
    d, masks = plane_scene(1.0)
    d[90:110, 100:140] = np.nan
    d[110:120, 100:140] = 0.0
    points = object_points(d, masks, CAMERA, np.eye(4), [1], rng=np.random.default_rng(0))
    rows = np.round(points[0, :, 1] * 200 + 111.5)
    assert rows.min() >= 120  # only the valid rows of the object remain, never robot rows 0..19


def test_fixed_count_by_subsampling_or_duplicate_padding():
    d, masks = plane_scene()
    many = object_points(d, masks, CAMERA, np.eye(4), [1], rng=np.random.default_rng(0))[0]
    assert len(np.unique(many, axis=0)) == 512  # 1600 pixels: a subset without repeats
    masks[:] = 0
    masks[100:110, 100:110] = 1  # 100 pixels
    few = object_points(d, masks, CAMERA, np.eye(4), [1], rng=np.random.default_rng(0))[0]
    assert few.shape == (512, 3) and len(np.unique(few, axis=0)) == 100


def test_empty_mask_reuses_the_previous_points_and_counts_it():
    d, masks = plane_scene()
    state = ObjectCloudState()
    first = object_points(d, masks, CAMERA, np.eye(4), [1], state=state, rng=np.random.default_rng(0))
    masks[:] = 0
    again = object_points(d, masks, CAMERA, np.eye(4), [1], state=state, rng=np.random.default_rng(1))
    assert np.array_equal(first, again) and state.reused == {1: 1}
    with pytest.raises(ValueError, match="object 1: no valid points in this frame and none before it"):
        object_points(d, masks, CAMERA, np.eye(4), [1])


def test_workspace_crop_removes_points_outside():
    d, masks = plane_scene(1.0)
    ws = Workspace((-1.0, -1.0, 0.5), (0.0, 1.0, 1.5))  # keeps x <= 0: the left part of the object
    points = object_points(d, masks, CAMERA, np.eye(4), [1], workspace=ws, rng=np.random.default_rng(0))
    assert points[0, :, 0].max() <= 0.0
    assert np.allclose(ws.normalize(np.array([[-1.0, 0.0, 1.5]])), [[0.0, 0.5, 1.0]])


def test_workspace_file_is_the_one_in_config():
    ws = load_workspace(REPO / "config" / "workspace.yaml")
    assert ws.contains(np.array([[0.5, 0.0, -0.1]]))[0]  # a cube on the sim table
    with pytest.raises(ValueError, match="expected 3 finite minima below 3 maxima"):
        Workspace((0, 0, 0), (1, -1, 1))


def test_mismatched_sizes_are_refused():
    d, masks = plane_scene()
    with pytest.raises(ValueError, match="mask 100x100 and depth 224x224"):
        object_points(d, masks[:100, :100], CAMERA, np.eye(4), [1])


def test_grouping_matches_brute_force_point_mae():
    rng = np.random.default_rng(0)
    points = rng.standard_normal((2, 512, 3)).astype(np.float32)
    centres, neighbourhoods = group_points(points, 10, 64)
    assert centres.shape == (2, 10, 3) and neighbourhoods.shape == (2, 10, 64, 3)
    for b in range(2):
        indices = farthest_point_sample(points[b:b + 1], 10)[0]
        assert indices[0] == 0
        assert indices[1] == np.argmax(np.linalg.norm(points[b] - points[b, 0], axis=1))
        assert np.allclose(centres[b], points[b, indices])
        for g in range(10):
            distance = np.linalg.norm(points[b] - centres[b, g], axis=1)
            expected = points[b, np.argsort(distance)[:64]] - centres[b, g]
            assert np.allclose(neighbourhoods[b, g], expected, atol=1e-6)


def test_squared_distances_are_the_broadcast_sums_bit_for_bit():
    # the datasets' groups were made with the broadcast form: the same bits keep FPS and kNN ties (rounded
    # coordinates have many) choosing the same points
    rng = np.random.default_rng(2)
    for points in (rng.standard_normal((3, 700, 3)).astype(np.float32),
                   np.round(rng.uniform(0.4, 0.6, (2, 512, 3)), 2).astype(np.float32)):
        centres = points[:, ::50]
        assert np.array_equal(squared_distances(centres, points),
                              np.sum((centres[:, :, None, :] - points[:, None, :, :]) ** 2, axis=-1))


def test_grouping_keeps_leading_dimensions():
    points = np.random.default_rng(1).standard_normal((3, 2, 512, 3)).astype(np.float32)
    centres, neighbourhoods = group_points(points)
    assert centres.shape == (3, 2, 10, 3) and neighbourhoods.shape == (3, 2, 10, 64, 3)


def test_extent_centre_finds_the_centre_the_mean_of_a_visible_surface_misses():
    rng = np.random.default_rng(0)
    centre, half = np.array([0.55, -0.05, 0.84]), 0.025
    # what a camera in front of and above a cube sees: its top face and the two faces turned towards it
    top = np.column_stack([rng.uniform(-half, half, (400, 2)), np.full(400, half)])
    front = np.column_stack([np.full(300, -half), rng.uniform(-half, half, (300, 2))])
    side = np.column_stack([rng.uniform(-half, half, 300), np.full(300, -half), rng.uniform(-half, half, 300)])
    visible = centre + np.concatenate([top, front, side])
    assert np.linalg.norm(visible.mean(0) - centre) > 0.01
    assert np.linalg.norm(extent_centre(visible) - centre) < 0.002
    batch = np.stack([visible, visible + [0.1, 0.0, 0.0]])
    assert np.allclose(extent_centre(batch), [extent_centre(visible), extent_centre(visible) + [0.1, 0, 0]],
                       atol=1e-6)
    with pytest.raises(ValueError, match=r"expected \(\.\.\., N, 3\)"):
        extent_centre(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="trim_percent 60"):
        extent_centre(visible, trim_percent=60)


def test_a_frames_subsample_depends_on_its_stamp_not_on_the_frames_before_it():
    from groot_perception.pointcloud import frame_rng, resample
    points = np.random.default_rng(1).normal(size=(2000, 3)).astype(np.float32)
    first = resample(points, 512, frame_rng(0, 1_050_000_000))
    resample(points, 512, frame_rng(0, 1_000_000_000))                     # another frame processed in between
    assert np.array_equal(resample(points, 512, frame_rng(0, 1_050_000_000)), first)
    assert not np.array_equal(resample(points, 512, frame_rng(0, 1_100_000_000)), first)
    assert not np.array_equal(resample(points, 512, frame_rng(1, 1_050_000_000)), first)
    with pytest.raises(ValueError, match="stamp"):
        frame_rng(0, -1)


def test_invalid_depth_gives_no_points_not_the_previous_ones():
    d, masks = plane_scene()
    state = ObjectCloudState()
    object_points(d, masks, CAMERA, np.eye(4), [1], state=state, rng=np.random.default_rng(0))
    for invalid in (np.zeros_like(d), np.full_like(d, np.nan)):
        with pytest.raises(ValueError, match="% of its pixels valid"):
            object_points(invalid, masks, CAMERA, np.eye(4), [1], state=state)
    holes = d.copy()
    holes[masks == 1] = 0.0   # the object's own depth missing (a shiny surface), the rest of the frame fine
    with pytest.raises(ValueError, match="object 1: none of its .* mask pixels has valid depth"):
        object_points(holes, masks, CAMERA, np.eye(4), [1], state=state)
    assert state.reused == {}
