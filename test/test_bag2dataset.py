"""groot_bag2dataset on the sample bags: layout, alignment, VOS vs the oracle, atomic output, bad bags."""

import ast
import json
import os
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest

from groot_common import topics
from groot_common.bags import deserialize, header_stamp_ns, iter_messages
from groot_common.osc import twist_to_action
from groot_common.runtime import resolve_executable

from annotate import SAMPLE_BAGS as BAGS, annotate_sample
from bag_edits import end_event_copy, failed_copy, rewritten_bag



@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    work = tmp_path_factory.mktemp("dataset")
    annotation = annotate_sample(work / "annotation")
    convert = resolve_executable("groot_policy", "groot_bag2dataset")
    out = {}
    for backend in ("tabletop", "oracle"):
        path = work / f"{backend}.hdf5"
        run = subprocess.run([convert, *map(str, BAGS), "--annotation", str(annotation), "--out", str(path), "--vos",
                              backend], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr + run.stdout
        out[backend] = path
    return work, annotation, out


def test_robomimic_layout_with_annotation_and_provenance(converted):
    _, _, paths = converted
    with h5py.File(paths["tabletop"]) as f:
        data = f["data"]
        assert data.attrs["num_demos"] == 2
        assert data.attrs["total"] == sum(data[f"demo_{i}"].attrs["num_samples"] for i in range(2))
        demo = data["demo_0"]
        t = demo.attrs["num_samples"]
        assert demo["obs/object_points"].shape == (t, 1, 512, 3)
        assert demo["obs/centres"].shape == (t, 1, 10, 3) and demo["obs/neighbourhoods"].shape == (t, 1, 10, 64, 3)
        assert demo["obs/joint_states"].shape == (t, 7) and demo["obs/gripper_states"].shape == (t, 1)
        assert demo["actions"].shape == (t, 7) and np.abs(demo["actions"][:]).max() <= 1.0
        assert f["annotation/frame"].shape == (128, 128, 3) and json.loads(f["annotation"].attrs["names"]) == \
            ["cube", "robot"]
        provenance = json.loads(f.attrs["provenance"])
        assert provenance["vos_backend"] == "tabletop" and len(provenance["bags"][0]["sha256"]) == 64


def robomimic_env_metadata(path: Path) -> dict:
    """robomimic's own ``get_env_metadata_from_dataset``, taken from its source: robomimic.utils.file_utils imports
    the algorithms, which import torchvision at module level, and torchvision has no CPU build for this torch."""
    import robomimic
    source = Path(robomimic.__file__).parent / "utils" / "file_utils.py"
    function = next(node for node in ast.parse(source.read_text()).body
                    if isinstance(node, ast.FunctionDef) and node.name == "get_env_metadata_from_dataset")
    namespace = {"h5py": h5py, "json": json, "os": os}
    exec(compile(ast.Module([function], type_ignores=[]), str(source), "exec"), namespace)
    return namespace["get_env_metadata_from_dataset"](str(path))


def test_robomimic_s_loaders_read_the_set_with_their_defaults(converted):
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset
    _, _, paths = converted
    low_dim = ["joint_states", "gripper_states", "ee_pos", "ee_quat"]
    ObsUtils.initialize_obs_modality_mapping_from_dict({"low_dim": low_dim})
    common = dict(hdf5_path=str(paths["tabletop"]), obs_keys=low_dim, dataset_keys=("actions", "rewards", "dones"),
                  seq_length=10)
    train = SequenceDataset(filter_by_attribute="train", **common)   # load_next_obs, padding, no cache: defaults
    valid = SequenceDataset(filter_by_attribute="valid", **common)
    assert len(train.demos) == len(valid.demos) == 1 and set(train.demos) | set(valid.demos) == {"demo_0", "demo_1"}
    item = train[0]
    with h5py.File(paths["tabletop"]) as f:
        demo = f["data"][train.demos[0]]
        np.testing.assert_array_equal(item["actions"], demo["actions"][:10])
        np.testing.assert_array_equal(item["next_obs"]["ee_pos"], demo["obs/ee_pos"][1:11])   # obs shifted by one
        t = demo.attrs["num_samples"]
        np.testing.assert_array_equal(demo["next_obs/object_points"][t - 1], demo["obs/object_points"][t - 1])
        assert demo["rewards"][:].tolist() == [0.0] * (t - 1) + [1.0] and demo["dones"][-1] == 1
    assert item["obs"]["joint_states"].shape == (10, 7) and item["rewards"].shape == (10,)
    meta = robomimic_env_metadata(paths["tabletop"])
    assert meta["env_name"] == "Lift" and meta["type"] == 1 and meta["env_kwargs"]["control_freq"] == 20
    assert meta["groot"]["tasks"] == ["lift"]


def test_images_are_shaped_as_robomimic_processes_them(converted, tmp_path):
    import robomimic.utils.obs_utils as ObsUtils
    work, annotation, _ = converted
    path = tmp_path / "images.hdf5"
    run = subprocess.run([resolve_executable("groot_policy", "groot_bag2dataset"), str(BAGS[0]), "--annotation",
                          str(annotation), "--out", str(path), "--images", "32"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr + run.stdout
    ObsUtils.initialize_obs_modality_mapping_from_dict({"rgb": ["rgb"], "depth": ["depth"]})
    with h5py.File(path) as f:
        obs = f["data/demo_0/obs"]
        assert obs["depth"].shape[1:] == (32, 32, 1) and obs["rgb"].shape[1:] == (32, 32, 3)
        assert ObsUtils.process_obs(obs["depth"][:2], obs_modality="depth").shape == (2, 1, 32, 32)
        assert ObsUtils.process_obs(obs["rgb"][:2], obs_modality="rgb").shape == (2, 3, 32, 32)
        assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["camera_widths"] == 128
        assert len(f["mask/train"]) == 1 and len(f["mask/valid"]) == 0   # one demo: nothing held out


def test_workers_convert_the_same_set_as_one_process(converted, tmp_path):
    work, annotation, paths = converted
    path = tmp_path / "parallel.hdf5"
    run = subprocess.run([resolve_executable("groot_policy", "groot_bag2dataset"), *map(str, BAGS), "--annotation",
                          str(annotation), "--out", str(path), "--workers", "2"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr + run.stdout
    with h5py.File(paths["tabletop"]) as serial, h5py.File(path) as parallel:
        names = []
        serial.visit(names.append)
        other = []
        parallel.visit(other.append)
        assert names == other
        for name in names:
            if isinstance(serial[name], h5py.Dataset):
                np.testing.assert_array_equal(serial[name][()], parallel[name][()], err_msg=name)
            assert dict(serial[name].attrs).keys() == dict(parallel[name].attrs).keys()
        assert dict(serial["data"].attrs)["total"] == dict(parallel["data"].attrs)["total"]
    bad = subprocess.run([resolve_executable("groot_policy", "groot_bag2dataset"), str(BAGS[0]), "--annotation",
                          str(annotation), "--out", str(tmp_path / "x.hdf5"), "--workers", "0"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 1 and "--workers 0: expected 1..256 processes" in bad.stderr


def test_each_action_is_the_command_computed_from_its_frame(converted):
    _, _, paths = converted
    recorded = {}
    gripper = -1.0
    for topic, type_name, _, raw in iter_messages(BAGS[0], [topics.CMD_TWIST.name, topics.CMD_GRIPPER.name]):
        msg = deserialize(raw, type_name)
        if topic == topics.CMD_GRIPPER.name:
            gripper = msg.data
            continue
        lin, ang = msg.twist.linear, msg.twist.angular
        recorded[header_stamp_ns(raw)] = twist_to_action([lin.x, lin.y, lin.z], [ang.x, ang.y, ang.z], gripper)
    with h5py.File(paths["tabletop"]) as f:
        demo = f["data/demo_0"]
        for stamp, action in zip(demo["stamps_ns"][:], demo["actions"][:]):
            assert np.allclose(action, recorded[int(stamp)], atol=1e-6)


def test_weight_free_vos_points_agree_with_the_oracle(converted):
    _, _, paths = converted
    with h5py.File(paths["tabletop"]) as a, h5py.File(paths["oracle"]) as b:
        for i in range(2):
            ours = a[f"data/demo_{i}/obs/object_points"][:].mean(axis=2)
            truth = b[f"data/demo_{i}/obs/object_points"][:].mean(axis=2)
            assert np.median(np.linalg.norm(ours - truth, axis=-1)) < 0.01


def test_a_truncated_bag_is_named_and_can_be_skipped(converted, tmp_path):
    _, annotation, _ = converted
    broken = tmp_path / "broken"
    shutil.copytree(BAGS[1], broken)
    mcap = next(broken.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 3])
    convert = resolve_executable("groot_policy", "groot_bag2dataset")
    out = tmp_path / "out.hdf5"
    fail = subprocess.run([convert, str(BAGS[0]), str(broken), "--annotation", str(annotation), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert fail.returncode != 0 and str(broken) in fail.stderr and "--skip-bad" in fail.stderr
    assert not out.exists() and not list(tmp_path.glob(".out.hdf5*"))  # nothing half-written
    skip = subprocess.run([convert, str(BAGS[0]), str(broken), "--annotation", str(annotation), "--out", str(out),
                           "--skip-bad"], capture_output=True, text=True, timeout=300)
    assert skip.returncode == 0 and f"skipped {broken}" in skip.stdout
    with h5py.File(out) as f:
        assert f["data"].attrs["num_demos"] == 1


def test_a_failed_demonstration_is_left_out_unless_kept(converted, tmp_path):
    from groot_policy.dataset import episode_outcome
    _, annotation, _ = converted
    failed = failed_copy(BAGS[1], tmp_path / "failed")
    assert episode_outcome(BAGS[1]) is True and episode_outcome(failed) is False
    convert = resolve_executable("groot_policy", "groot_bag2dataset")
    for extra, demos in (([], 1), (["--keep-failed"], 2)):
        out = tmp_path / f"out{len(extra)}.hdf5"
        run = subprocess.run([convert, str(BAGS[0]), str(failed), "--annotation", str(annotation), "--out", str(out),
                              *extra], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr + run.stdout
        assert ("failed demonstration" in run.stdout) == (not extra)
        with h5py.File(out) as f:
            assert f["data"].attrs["num_demos"] == demos


def retimed_copy(bag, out):
    """``bag`` as a real robot would record it: joint states 3 ms and the end-effector pose 4 ms after each camera
    frame (plus 100 Hz joint states in between), teleop commands stamped 7 ms after the frame they follow."""
    from groot_common.bags import TYPESTORE
    from groot_common.messages import ns_to_stamp
    shift = {topics.JOINT_STATES_TOPIC.name: 3, topics.EE_POSE.name: 4, topics.CMD_TWIST.name: 7}

    def edit(topic, type_name, bag_time, raw):
        if topic not in shift:
            return [(bag_time, raw)]
        msg, stamp, copies = deserialize(raw, type_name), header_stamp_ns(raw), []
        extra = [(23, 1.01), (33, 1.02)] if topic == topics.JOINT_STATES_TOPIC.name else []
        for offset_ms, scale in [(shift[topic], 1.0)] + extra:   # the in-between states are off by a few per cent
            msg.header.stamp = ns_to_stamp(stamp + offset_ms * 1_000_000)
            if scale != 1.0:
                msg.position = np.asarray(msg.position) * scale
            copies.append((bag_time + offset_ms * 1_000_000, TYPESTORE.serialize_cdr(msg, type_name)))
        return copies

    return rewritten_bag(bag, out, edit)


def test_a_recording_with_separate_clocks_converts_like_the_stamped_one(converted, tmp_path):
    _, annotation, paths = converted
    retimed = retimed_copy(BAGS[0], tmp_path / "retimed")
    out = tmp_path / "retimed.hdf5"
    run = subprocess.run([resolve_executable("groot_policy", "groot_bag2dataset"), str(retimed), "--annotation",
                          str(annotation), "--out", str(out), "--vos", "oracle"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr + run.stdout
    with h5py.File(out) as f, h5py.File(paths["oracle"]) as g:
        a, b = f["data/demo_0"], g["data/demo_0"]
        assert a.attrs["num_samples"] == b.attrs["num_samples"]
        assert np.array_equal(a["actions"][:], b["actions"][:])
        assert np.array_equal(a["obs/joint_states"][:], b["obs/joint_states"][:])
        assert np.allclose(a["obs/object_points"][:], b["obs/object_points"][:])


def test_streams_are_taken_at_the_control_rate_with_the_nearest_state():
    from groot_policy.dataset import align_streams
    ms = 1_000_000
    frames = {int(round(i * 1000 / 30)) * ms: {"rgb": i, "depth": i, "intrinsics": i} for i in range(31)}   # 30 Hz
    for t in range(0, 1001, 10):                                                                        # 100 Hz arm
        frames.setdefault(t * ms + 2 * ms, {}).update(joints=t, fingers=t, ee=t)
    actions = {(t + 5) * ms: np.full(7, t) for t in range(0, 1000, 50)}                                # 20 Hz teleop
    kept, commands = align_streams(frames, actions)
    stamps = sorted(kept)
    assert 19 <= len(stamps) <= 21 and np.all(np.diff(stamps) >= 33 * ms) and np.all(np.diff(stamps) <= 67 * ms)
    for s in stamps:
        assert abs(kept[s]["joints"] * ms + 2 * ms - s) <= 5 * ms        # the nearest 100 Hz state
        assert 0 <= commands[s][0] * ms + 5 * ms - s < 50 * ms or s - (commands[s][0] + 5) * ms <= 100 * ms
    # No state near a frame: the frame is left out, not given a far-away state.
    sparse = {s: e for s, e in frames.items() if "rgb" in e}
    sparse[502 * ms] = {"joints": 1, "fingers": 1, "ee": 1}
    kept, _ = align_streams(sparse, actions)
    assert sorted(kept) and all(abs(s - 500 * ms) <= 25 * ms for s in kept)


def interrupted_copy(bag: Path, out: Path) -> Path:
    """``bag`` whose end event is the one a recorder stopped mid-episode writes (interrupted, no success)."""
    return end_event_copy(bag, out, lambda event: {"event": "end", "episode_id": event.get("episode_id"),
                                                   "interrupted": True,
                                                   "reason": "the recorder stopped before the episode ended"})


def nan_command_copy(bag: Path, out: Path) -> Path:
    """``bag`` with one teleop twist made NaN (a broken teleop device)."""
    from groot_common.bags import TYPESTORE
    done = []

    def edit(topic, type_name, bag_time, raw):
        if topic == topics.CMD_TWIST.name and not done:
            msg = deserialize(raw, type_name)
            msg.twist.linear.x = float("nan")
            raw = TYPESTORE.serialize_cdr(msg, type_name)
            done.append(True)
        return [(bag_time, raw)]

    return rewritten_bag(bag, out, edit)


def test_an_interrupted_episode_is_left_out_unless_kept_and_a_nan_command_refused(converted, tmp_path):
    _, annotation, _ = converted
    interrupted = interrupted_copy(BAGS[1], tmp_path / "interrupted")
    convert = resolve_executable("groot_policy", "groot_bag2dataset")
    for extra, demos in (([], 1), (["--keep-interrupted"], 2)):
        out = tmp_path / f"out{len(extra)}.hdf5"
        run = subprocess.run([convert, str(BAGS[0]), str(interrupted), "--annotation", str(annotation), "--out",
                              str(out), *extra], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr + run.stdout
        assert ("interrupted episode" in run.stdout) == (not extra)
        with h5py.File(out) as f:
            assert f["data"].attrs["num_demos"] == demos
    broken = nan_command_copy(BAGS[1], tmp_path / "nan")
    run = subprocess.run([convert, str(broken), "--annotation", str(annotation), "--out", str(tmp_path / "nan.hdf5")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode != 0 and "non-finite command" in run.stderr and "/groot/cmd/twist" in run.stderr
    assert not (tmp_path / "nan.hdf5").exists()


def test_ctrl_c_stops_a_conversion_and_writes_nothing(converted, tmp_path):
    import signal
    import time
    _, annotation, _ = converted
    out = tmp_path / "interrupted.hdf5"
    process = subprocess.Popen([resolve_executable("groot_policy", "groot_bag2dataset"), *map(str, BAGS * 40),
                                "--annotation", str(annotation), "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))  # as a shell's & job
    time.sleep(4.0)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode != 0 and "interrupted" in err and "Traceback" not in err, err
    assert not out.exists() and not list(tmp_path.glob("*.hdf5*"))
