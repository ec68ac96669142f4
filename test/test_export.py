"""groot_export --format lerobot on the sample bags, read back by LeRobot's own loaders and by FFmpeg (PyAV)."""

import ast
import json
import subprocess
import types
from pathlib import Path

import numpy as np
import pytest

from groot_common.runtime import resolve_executable

from annotate import SAMPLE_BAGS as BAGS
from bag_edits import end_event_copy, failed_copy

#: The info.json keys of the LeRobot v3.0 format (lerobot's create_empty_dataset_info) and a video feature's info
#: keys (its get_video_info).
INFO_KEYS = {"codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
             "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
             "features"}
VIDEO_INFO_KEYS = {"video.height", "video.width", "video.codec", "video.pix_fmt", "video.is_depth_map", "video.fps",
                   "video.channels", "has_audio"}
EPISODE_COLUMNS = {"episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                   "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index"}
STATS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
#: LeRobot's video decoder matches a frame to a query timestamp within this (its tolerance_s default).
TOLERANCE_S = 1e-4


def lerobot_utils() -> types.ModuleType:
    """lerobot-dataset's ``ledataset.datasets.utils`` (LeRobot's metadata and parquet loaders) from its source,
    less its one ``from torchvision import transforms`` line: torchvision has no CPU build for this torch, and the
    functions used here (load_info, load_tasks, load_episodes, load_stats, load_nested_dataset,
    get_hf_features_from_features, validate_frame, check_version_compatibility) do not touch it."""
    import ledataset
    source = Path(list(ledataset.__path__)[0]) / "datasets" / "utils.py"
    tree = ast.parse(source.read_text())
    tree.body = [node for node in tree.body
                 if not (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("torchvision"))]
    module = types.ModuleType("ledataset.datasets.utils")
    module.__file__ = str(source)
    exec(compile(tree, str(source), "exec"), module.__dict__)
    return module


def export(bags, out: Path, *extra, timeout=300):
    return subprocess.run([resolve_executable("groot_policy", "groot_export"), *map(str, bags), "--out", str(out),
                           *extra], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "lift"
    run = export(BAGS, out)
    assert run.returncode == 0, run.stderr + run.stdout
    return out


def decoded_frames(path: Path) -> dict:
    """Every frame of an mp4 by its presentation time (s), as RGB arrays."""
    import av
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {float(frame.pts * stream.time_base): frame.to_ndarray(format="rgb24")
                for frame in container.decode(stream)}


def test_lerobot_s_loaders_read_every_frame_of_the_export(exported):
    from groot_policy.dataset import episode_steps
    utils = lerobot_utils()
    info = utils.load_info(exported)
    assert set(info) == INFO_KEYS and info["codebase_version"] == "v3.0"
    utils.check_version_compatibility("groot/lift", info["codebase_version"], "v3.0")
    assert info["fps"] == 20 and info["total_episodes"] == 2 and info["splits"] == {"train": "0:2"}
    camera = "observation.images.agentview"
    video = info["features"][camera]
    assert video["dtype"] == "video" and set(video["info"]) == VIDEO_INFO_KEYS
    assert video["info"]["video.codec"] == "av1" and video["info"]["video.fps"] == 20
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert info["features"][key]["shape"] == (1,)

    frames = utils.load_nested_dataset(exported / "data",
                                       features=utils.get_hf_features_from_features(info["features"]))
    assert len(frames) == info["total_frames"]
    assert list(frames["index"]) == list(range(info["total_frames"]))
    tasks = utils.load_tasks(exported)
    assert list(tasks.index) == ["lift the cube"] and list(tasks["task_index"]) == [0]
    episodes = utils.load_episodes(exported)
    assert EPISODE_COLUMNS <= set(episodes.column_names) and len(episodes) == 2
    stats = utils.load_stats(exported)
    assert set(stats) == set(info["features"]) and all(set(s) == STATS for s in stats.values())
    assert stats[camera]["mean"].shape == (3, 1, 1)

    video_file = exported / info["video_path"].format(video_key=camera, chunk_index=0, file_index=0)
    decoded = decoded_frames(video_file)
    times = np.array(sorted(decoded))
    assert len(times) == info["total_frames"]
    for e, bag in enumerate(BAGS):
        episode = episodes[e]
        recorded, actions, stamps, _, _ = episode_steps(bag)
        rows = frames.select(range(episode["dataset_from_index"], episode["dataset_to_index"]))
        assert episode["length"] == len(stamps) == len(rows) and episode["tasks"] == ["lift the cube"]
        assert set(rows["episode_index"]) == {e} and list(rows["frame_index"]) == list(range(len(stamps)))
        shown = []
        for row, stamp in zip(rows, stamps):
            source = recorded[stamp]
            np.testing.assert_allclose(row["observation.state"], np.r_[source["joints"], source["fingers"]],
                                       rtol=0, atol=1e-6)
            np.testing.assert_allclose(row["observation.ee_pose"][:3], source["ee"][:3, 3], atol=1e-6)
            np.testing.assert_allclose(row["action"], actions[stamp], atol=1e-6)
            # LeRobotDataset's video query: the episode's from_timestamp + the frame's timestamp, within tolerance
            query = episode[f"videos/{camera}/from_timestamp"] + row["timestamp"]
            nearest = times[np.argmin(np.abs(times - query))]
            assert abs(nearest - query) < TOLERANCE_S
            image = decoded[nearest]
            assert np.abs(image.astype(int) - source["rgb"].astype(int)).mean() < 4.0   # AV1 at crf 30: lossy
            shown.append(image)
            # the frame as LeRobot's writer validates one against the features
            frame = {key: np.asarray(row[key], np.float32) for key in
                     ("observation.state", "observation.ee_pose", "action")}
            assert utils.validate_frame({**frame, camera: image, "task": "lift the cube"}, info["features"]) is None
        # each query gave its own frame, not a neighbour: the recording matches the decoded frames one to one
        # (mean error 1.9 of 255 on the sample) far better than shifted by one frame (5.6)
        recorded_rgb = np.stack([recorded[s]["rgb"] for s in stamps]).astype(int)
        aligned = np.abs(np.stack(shown) - recorded_rgb).mean()
        assert aligned < 0.5 * np.abs(np.stack(shown)[1:] - recorded_rgb[:-1]).mean()
        assert episode[f"videos/{camera}/to_timestamp"] == pytest.approx(
            episode[f"videos/{camera}/from_timestamp"] + len(stamps) / 20.0)


def test_failed_episodes_are_left_out_a_real_robot_s_needs_its_task_and_nothing_is_overwritten(exported, tmp_path):
    failed = failed_copy(BAGS[1], tmp_path / "failed")
    run = export([BAGS[0], failed], tmp_path / "one")
    assert run.returncode == 0, run.stderr + run.stdout
    assert "failed demonstration" in run.stdout
    assert json.loads((tmp_path / "one/meta/info.json").read_text())["total_episodes"] == 1

    untasked = end_event_copy(BAGS[0], tmp_path / "untasked", lambda event: {k: v for k, v in event.items()
                                                                              if k != "task"})
    run = export([untasked], tmp_path / "robot")
    assert run.returncode != 0 and "--task" in run.stderr and not (tmp_path / "robot").exists()
    run = export([untasked], tmp_path / "robot", "--task", "pick up the cube")
    assert run.returncode == 0, run.stderr
    assert "pick up the cube" in (tmp_path / "robot/meta/tasks.parquet").read_bytes().decode("latin-1")

    before = (exported / "meta/info.json").read_bytes()
    run = export(BAGS, exported)
    assert run.returncode != 0 and "exists" in run.stderr
    assert (exported / "meta/info.json").read_bytes() == before
    assert not list(exported.parent.glob(".lift.*"))   # no temporary folder left behind
