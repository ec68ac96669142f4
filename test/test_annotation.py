"""First-frame annotation: scribbles → masks against the simulator's truth, the folder, the tool."""

import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from groot_bridge.settings import SETTINGS
from groot_bridge.sim import SimTask
from groot_perception.annotation import (iou, load_annotation, load_scribbles, masks_from_scribbles,
                                         scribbles_from_masks, write_annotation)
from groot_common.runtime import resolve_executable

SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample" / "lift-canonical-seed7"


@pytest.mark.parametrize("setting", ["canonical", "background-hard", "camera-hard"])
def test_sim_scribbles_give_masks_matching_the_simulator(setting):
    sim = SimTask("stack", perturbation=SETTINGS[setting])
    try:
        for seed in range(2):
            obs = sim.reset(seed=seed)
            names = ["red cube", "green cube", "robot"]
            labels = masks_from_scribbles(obs.rgb, scribbles_from_masks(obs.masks, names, np.random.default_rng(0)))
            scores = [iou(labels == k, obs.masks == k) for k in (1, 2, 3)]
            assert min(scores[:2]) >= 0.9, (setting, seed, scores)  # the task objects: the acceptance bar
            assert scores[2] >= 0.8, (setting, seed, scores)        # the robot (optional, large, thin links)
    finally:
        sim.close()


def test_contested_pixels_stay_with_the_earlier_object():
    rgb = np.full((60, 60, 3), 90, np.uint8)
    rgb[20:40, 20:40] = (200, 30, 30)   # the cube
    rgb[15:45, 40:56] = (230, 230, 230)  # the gripper right beside it
    truth = np.zeros((60, 60), np.uint8)
    truth[20:40, 20:40] = 1
    objects = scribbles_from_masks(truth, ["cube"], np.random.default_rng(0))
    objects.append(type(objects[0])("robot", [np.array([[48, 30]], np.int32), np.array([[48, 20]], np.int32)]))
    labels = masks_from_scribbles(rgb, objects)
    assert iou(labels == 1, truth == 1) > 0.9
    assert not np.any((labels == 2) & (truth == 1))  # the robot (later) never takes the cube's pixels
    assert (labels == 2).sum() > 200


def test_bad_scribbles_are_refused(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("objects:\n  - name: cube\n    positive: []\n")
    with pytest.raises(ValueError, match=r"objects\[0\] \(cube\): expected at least one positive stroke"):
        load_scribbles(path)
    path.write_text("objects:\n  - name: cube\n    positive: [[[500, 5]]]\n")
    with pytest.raises(ValueError, match="points outside the 60x60 frame"):
        masks_from_scribbles(np.zeros((60, 60, 3), np.uint8), load_scribbles(path))


def test_annotation_folder_round_trip_and_no_overwrite(tmp_path):
    frame = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    labels = np.zeros((32, 32), np.uint8)
    labels[5:10, 5:10] = 1
    folder = write_annotation(tmp_path / "ann", frame, labels, ["cube"], source_bag="b", stamp_ns=7)
    back = load_annotation(folder)
    assert np.array_equal(back.frame, frame) and np.array_equal(back.labels, labels) and back.names == ["cube"]
    assert back.info["stamp_ns"] == 7 and back.info["backend"] == "grabcut"
    with pytest.raises(FileExistsError):
        write_annotation(tmp_path / "ann", frame, labels, ["cube"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ann"]  # nothing half-written left behind


def test_groot_annotate_on_a_sample_bag(tmp_path, ros_env):
    tool = resolve_executable("groot_perception", "groot_annotate")
    out = tmp_path / "lift"
    result = subprocess.run([tool, str(SAMPLE), "--scribbles-from-sim-masks", "--names", "cube,robot", "--out",
                             str(out)], capture_output=True, text=True, timeout=120, env=ros_env)
    assert result.returncode == 0, result.stderr
    info = yaml.safe_load((out / "annotation.yaml").read_text())
    assert [o["name"] for o in info["objects"]] == ["cube", "robot"] and info["source_bag"] == str(SAMPLE)
    assert min(info["iou_vs_sim"].values()) >= 0.9
    # The saved scribbles reproduce the annotation through the --scribbles path a person uses.
    again = subprocess.run([tool, str(SAMPLE), "--scribbles", str(out / "scribbles.yaml"), "--out",
                            str(tmp_path / "again")], capture_output=True, text=True, timeout=120, env=ros_env)
    assert again.returncode == 0, again.stderr
    assert np.array_equal(load_annotation(tmp_path / "again").labels, load_annotation(out).labels)
    missing = subprocess.run([tool, str(tmp_path / "nope"), "--scribbles-from-sim-masks", "--names", "cube",
                              "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60, env=ros_env)
    assert missing.returncode != 0 and "bag" in missing.stderr and "not found" in missing.stderr
