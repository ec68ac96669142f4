"""A recorded episode replayed through rgbd_node → vos_node → pointcloud_node as real processes."""

import subprocess
from pathlib import Path

import numpy as np

from groot_common import topics
from groot_perception.annotation import iou
from groot_common.bags import bag_topics, deserialize, header_stamp_ns, iter_messages
from groot_common.messages import cloud_to_object_points, image_to_array, pose_to_matrix
from groot_perception.rgbd import crop_resize
from groot_common.runtime import resolve_executable

from annotate import annotate_sample

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "bags" / "sample" / "lift-canonical-seed7"


def test_every_frame_becomes_object_points(tmp_path, ros_env):
    # at the model resolution rgbd_node outputs by default
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "perception"
    launch = subprocess.run(
        [resolve_executable("groot_common", "groot_launch"), str(REPO / "config/graphs/perception_replay.yaml"),
         "-p", f"player.bag={SAMPLE}", "-p", f"vos_node.annotation={annotation}", "-p",
         "pointcloud_node.object_ids=[1]", "-p", f"recorder.output_dir={out}"], capture_output=True, text=True, timeout=300, env=ros_env)
    assert launch.returncode == 0, launch.stdout[-4000:]
    assert "lockstep: nothing on" not in launch.stdout, launch.stdout[-4000:]  # no frame was skipped
    bag = next(p for p in out.iterdir() if (p / "metadata.yaml").is_file())
    source_frames = [header_stamp_ns(raw) for *_, raw in iter_messages(SAMPLE, [topics.CAMERA_COLOR.name])]
    counts = {t.name: t.count for t in bag_topics(bag)}
    assert counts[topics.OBJECT_POINTS.name] == len(source_frames)
    truth = {header_stamp_ns(raw): crop_resize(image_to_array(deserialize(raw, t)), 224, 224, nearest=True)
             for _, t, _, raw in iter_messages(bag, ["/sim/masks"])}
    scores = []
    for _, type_name, _, raw in iter_messages(bag, [topics.MASKS.name]):
        msg = deserialize(raw, type_name)
        scores.append(iou(image_to_array(msg) == 1, truth[header_stamp_ns(raw)] == 1))
    assert np.mean(scores) > 0.85
    true_positions = {header_stamp_ns(raw): pose_to_matrix(deserialize(raw, t).poses[0])[:3, 3]
                      for _, t, _, raw in iter_messages(SAMPLE, ["/sim/object_poses"])}
    stamps, errors = [], []
    for _, type_name, _, raw in iter_messages(bag, [topics.OBJECT_POINTS.name]):
        xyz, ids = cloud_to_object_points(deserialize(raw, type_name))
        assert xyz.shape == (512, 3) and np.all(ids == 1)
        stamps.append(header_stamp_ns(raw))
        errors.append(np.linalg.norm(xyz.mean(0) - true_positions[stamps[-1]]))
    assert stamps == source_frames
    # The visible surface's centroid sits about a centimetre towards the camera from the cube's centre.
    assert np.median(errors) < 0.025, np.median(errors)


def test_training_set_points_agree_with_the_live_pipeline(tmp_path, ros_env):
    """groot_bag2dataset and the node graph (rgbd → vos → pointcloud) on the same bag and annotation."""
    import h5py
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "perception"
    launch = subprocess.run(
        [resolve_executable("groot_common", "groot_launch"), str(REPO / "config/graphs/perception_replay.yaml"),
         "-p", f"player.bag={SAMPLE}", "-p", f"vos_node.annotation={annotation}", "-p",
         "pointcloud_node.object_ids=[1]", "-p", f"recorder.output_dir={out}"], capture_output=True, text=True,
        timeout=300, env=ros_env)
    assert launch.returncode == 0, launch.stdout[-3000:]
    bag = next(p for p in out.iterdir() if (p / "metadata.yaml").is_file())
    live = {header_stamp_ns(raw): cloud_to_object_points(deserialize(raw, t))[0].mean(0)
            for _, t, _, raw in iter_messages(bag, [topics.OBJECT_POINTS.name])}
    dataset = tmp_path / "lift.hdf5"
    subprocess.run([resolve_executable("groot_policy", "groot_bag2dataset"), str(SAMPLE), "--annotation",
                    str(annotation), "--out", str(dataset), "--width", "224", "--height", "224"], check=True,
                   capture_output=True, timeout=300, env=ros_env)
    with h5py.File(dataset) as f:
        stamps = f["data/demo_0/stamps_ns"][:]
        stored = f["data/demo_0/obs/object_points"][:, 0].mean(axis=1)
    distances = [np.linalg.norm(stored[i] - live[int(s)]) for i, s in enumerate(stamps)]
    assert len(distances) >= len(live) - 2
    assert np.median(distances) < 0.003 and np.percentile(distances, 90) < 0.01, np.percentile(distances, [50, 90])
