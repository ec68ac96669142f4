"""groot_train end to end on a tiny dataset: loss falls, checkpoints load, resume continues, bad config refused;
the object-scale augmentation."""

import json
import math
import stat
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from groot_policy.checkpoint import load_checkpoint
from groot_policy.factory import config_named
from groot_policy.train import default_train_config_path, load_train_config, scale_gripper_closure, scale_objects
from groot_common.runtime import resolve_executable

from annotate import SAMPLE_BAGS as BAGS, annotate_sample

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    work = tmp_path_factory.mktemp("train")
    annotation = annotate_sample(work / "annotation")
    path = work / "lift.hdf5"
    subprocess.run([resolve_executable("groot_policy", "groot_bag2dataset"), *map(str, BAGS), "--annotation",
                    str(annotation), "--out", str(path), "--vos", "oracle"], check=True, capture_output=True,
                   timeout=300)
    return path


def test_training_lowers_the_loss_keeps_the_best_and_resumes(dataset, tmp_path):
    tool = resolve_executable("groot_policy", "groot_train")
    out = tmp_path / "run"
    base = [tool, "--config", str(REPO / "config" / "train_cpu.yaml"), "--dataset", str(dataset), "--out", str(out),
            "--set", "lr=0.001", "--set", "restart_epochs=3"]
    first = subprocess.run(base + ["--set", "epochs=6"], capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    log = json.loads((out / "log.json").read_text())
    losses = [e["loss"] for e in log["epochs"]]
    assert len(losses) == 6 and min(losses[-2:]) < losses[0] - 0.5, losses
    net, workspace, metadata = load_checkpoint(out / "best.pt", expected=config_named("cpu-ee", num_objects=1))
    # the end effector is put in the centres' units with the training set's workspace centre
    assert np.allclose(net.centre_origin.numpy(), (np.asarray(workspace.minimum) + workspace.maximum) / 2)
    assert metadata["loss"] == min(losses) and (out / "loss.png").stat().st_size > 1000
    # every file the pipeline writes gets the mode a plain file gets (no private 0600 temporaries)
    modes = {stat.S_IMODE(p.stat().st_mode) for p in (dataset, out / "best.pt", out / "last.pt", out / "log.json")}
    assert len(modes) == 1, modes
    again = subprocess.run(base + ["--set", "epochs=8", "--resume"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    epochs = json.loads((out / "log.json").read_text())["epochs"]
    assert [e["epoch"] for e in epochs] == list(range(8))
    # The cosine cycles end on epoch boundaries, across the resume too: the rate logged after epoch e is the one
    # the next epoch starts at, back at its maximum after every third epoch.
    expected = [0.5e-3 * (1 + math.cos(math.pi * ((e + 1) % 3) / 3)) for e in range(8)]
    assert np.allclose([e["lr"] for e in epochs], expected, rtol=1e-6), [e["lr"] for e in epochs]
    other = subprocess.run(base[:-1] + ["restart_epochs=4", "--set", "epochs=9", "--resume"], capture_output=True,
                           text=True, timeout=600)
    assert other.returncode != 0 and "learning-rate schedule" in other.stderr, other.stderr


def test_bad_training_config_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"unknown keys \['learning_rate'\]"):
        load_train_config(None, ["learning_rate=1"])
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        load_train_config(None, ["epochs"])
    assert load_train_config(REPO / "config" / "train_paper.yaml", ["epochs=3"]).model == "paper"
    assert load_train_config(None, ["object_scale=[0.8, 1.5]"]).object_scale == (0.8, 1.5)
    for bad in ("[1.5, 0.8]", "[0, 1]", "[1.2]"):
        with pytest.raises(ValueError, match="object_scale"):
            load_train_config(None, [f"object_scale={bad}"])
    assert load_train_config(None, ["gripper_closure_scale=[0.35, 1.0]"]).gripper_closure_scale == (0.35, 1.0)
    for bad in ("[1.0, 0.5]", "[0, 1]", "[0.5, 1.2]", "[0.5]"):
        with pytest.raises(ValueError, match="gripper_closure_scale"):
            load_train_config(None, [f"gripper_closure_scale={bad}"])


def test_object_scale_augmentation_stretches_each_object_about_its_centroid():
    rng = np.random.default_rng(0)
    centres = torch.from_numpy(rng.normal(0, 1, (4, 3, 2, 10, 3)).astype(np.float32))        # B, T, O, G, 3
    neighbourhoods = torch.from_numpy(rng.normal(0, 1, (4, 3, 2, 10, 8, 3)).astype(np.float32))
    batch = {"centres": centres.clone(), "neighbourhoods": neighbourhoods.clone(), "actions": torch.zeros(4, 3, 7)}
    scale_objects(batch, 0.8, 1.5, torch.Generator().manual_seed(0))
    # the centroid of every object at every step stays; the spread about it changes by one factor per axis,
    # the same for the centres and the neighbourhood offsets, the same at every step of a window
    assert torch.allclose(batch["centres"].mean(3), centres.mean(3), atol=1e-5)
    factors = (batch["centres"] - batch["centres"].mean(3, keepdim=True)) / (centres - centres.mean(3, keepdim=True))
    assert torch.allclose(factors, factors[:, :1, :, :1], atol=1e-3)
    per_window = factors[:, 0, :, 0]                                                            # B, O, 3
    assert per_window.min() >= 0.8 - 1e-4 and per_window.max() <= 1.5 + 1e-4 and per_window.std() > 0.05
    assert torch.allclose(batch["neighbourhoods"], neighbourhoods * per_window[:, None, :, None, None], atol=1e-5)
    again = {"centres": centres.clone(), "neighbourhoods": neighbourhoods.clone()}
    scale_objects(again, 0.8, 1.5, torch.Generator().manual_seed(0))
    assert torch.equal(again["centres"], batch["centres"])                                     # seeded


def test_grasp_size_augmentation_keeps_open_fingers_open_and_widens_a_closed_grasp():
    open_width = 0.08
    closing = torch.tensor([0.08, 0.07, 0.05, 0.04, 0.04], dtype=torch.float32)   # one grasp, m
    batch = {"gripper": closing.repeat(64, 1)[..., None].clone()}                # B, T, 1
    scale_gripper_closure(batch, open_width, 0.35, 1.0, torch.Generator().manual_seed(0))
    gripper = batch["gripper"][..., 0]
    assert torch.allclose(gripper[:, 0], torch.full((64,), open_width))          # fully open stays so
    # one factor per window: the distance from open shrinks by the same k at every step
    k = (open_width - gripper) / (open_width - closing)
    assert torch.allclose(k[:, 1:], k[:, 1:2].expand(-1, 4), atol=1e-4)
    assert k[:, 1].min() >= 0.35 - 1e-4 and k[:, 1].max() <= 1.0 + 1e-4 and k[:, 1].std() > 0.1
    # a closed grasp reads as wider (never narrower) and the order of the steps (closing) is kept
    assert torch.all(gripper[:, -1] >= 0.04 - 1e-6) and torch.all(gripper[:, 1:] <= gripper[:, :-1] + 1e-6)
    same = {"gripper": closing.repeat(64, 1)[..., None].clone()}
    scale_gripper_closure(same, open_width, 1.0, 1.0, torch.Generator().manual_seed(0))
    assert torch.allclose(same["gripper"][..., 0], closing.repeat(64, 1))        # high = low = 1: no change


def test_non_finite_data_or_loss_stops_training_with_a_named_error(dataset, tmp_path):
    import shutil
    tool = resolve_executable("groot_policy", "groot_train")
    broken = tmp_path / "nan.hdf5"
    shutil.copyfile(dataset, broken)
    with h5py.File(broken, "r+") as f:
        f["data/demo_0/actions"][3, 0] = np.nan
    out = tmp_path / "run"
    run = subprocess.run([tool, "--config", str(REPO / "config" / "train_cpu.yaml"), "--dataset", str(broken),
                          "--out", str(out), "--set", "epochs=2"], capture_output=True, text=True, timeout=600)
    assert run.returncode != 0 and "demo_0 actions has 1 non-finite values" in run.stderr, run.stderr
    assert not (out / "best.pt").exists()
    # A learning rate that blows the loss up: stopped by name before NaN weights are saved as the best.
    run = subprocess.run([tool, "--config", str(REPO / "config" / "train_cpu.yaml"), "--dataset", str(dataset),
                          "--out", str(out), "--set", "epochs=3", "--set", "lr=1e30", "--set", "grad_clip=1e30"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode != 0 and "the loss is" in run.stderr and "training stopped" in run.stderr, run.stderr
    if (out / "best.pt").exists():
        net, _, _ = load_checkpoint(out / "best.pt")
        assert all(torch.isfinite(p).all() for p in net.parameters())


def test_without_config_groot_train_uses_the_shipped_cpu_config():
    shipped = load_train_config(REPO / "config" / "train_cpu.yaml", [])
    assert load_train_config(default_train_config_path(), []) == shipped and shipped.model == "cpu-ee"
    usage = subprocess.run([resolve_executable("groot_policy", "groot_train"), "--help"], capture_output=True,
                           text=True, timeout=60).stdout
    assert "default: the shipped config/train_cpu.yaml" in " ".join(usage.split())


def test_torchrun_ranks_train_as_one_process_and_resume_across_world_sizes(dataset, tmp_path):
    """Two gloo ranks on this CPU: the same global batches, the same losses, one set of weights on both ranks,
    every target once per epoch; the run then resumes in one process. Random masking and dropout off (each rank
    draws its own), augmentation off."""
    import os
    import sys
    common = ["--config", str(REPO / "config" / "train_cpu.yaml"), "--dataset", str(dataset), "--set", "batch_size=4",
              "--set", "gripper_closure_scale=[]", "--set", "save_every=0",
              "--set", "model_overrides={dropout: 0.0, mask_ratio: 0.0}"]
    env = {**os.environ, "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1"}   # loopback only
    train = [resolve_executable("groot_policy", "groot_train"), *common]
    one = subprocess.run(train + ["--set", "epochs=3", "--out", str(tmp_path / "one")], capture_output=True, text=True,
                         timeout=600, env=env)
    assert one.returncode == 0, one.stderr
    torchrun = Path(sys.executable).parent / "torchrun"
    two = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "groot_policy.train", *common,
                          "--set", "epochs=3", "--out", str(tmp_path / "two")], capture_output=True, text=True,
                         timeout=600, env=env)
    assert two.returncode == 0, two.stderr[-3000:]
    single, parallel = (json.loads((tmp_path / run / "log.json").read_text()) for run in ("one", "two"))
    assert parallel["world_size"] == 2 and single["world_size"] == 1
    np.testing.assert_allclose([e["loss"] for e in parallel["epochs"]], [e["loss"] for e in single["epochs"]],
                               rtol=1e-4)
    with h5py.File(dataset) as f:
        frames = int(f["data"].attrs["total"])
    assert [e["targets"] for e in parallel["epochs"]] == [frames] * 3   # every target once an epoch
    first, second = parallel["rank_weights_sha256"]
    assert first == second   # both ranks hold the same weights
    assert sorted(p.name for p in (tmp_path / "two").iterdir()) == ["best.pt", "last.pt", "log.json", "loss.png"]
    resumed = subprocess.run(train + ["--set", "epochs=4", "--out", str(tmp_path / "two"), "--resume"],
                             capture_output=True, text=True, timeout=600, env=env)
    assert resumed.returncode == 0, resumed.stderr
    log = json.loads((tmp_path / "two" / "log.json").read_text())
    assert len(log["epochs"]) == 4 and log["world_size"] == 1


def test_bad_model_overrides_are_refused_by_name():
    with pytest.raises(ValueError, match=r"model_overrides \['dropot'\]: not fields of model 'cpu-ee'"):
        load_train_config(default_train_config_path(), ["model_overrides={dropot: 0.0}"])
