"""A LIBERO task through the graph: sim_bridge_node moves itself into the LIBERO venv, the rest stays here."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from groot_bridge.sim import SimTask
from groot_common import topics
from groot_common.bags import bag_topics, deserialize, iter_messages
from groot_common.messages import image_to_array
from groot_common.runtime import resolve_executable, ros_child_environment
from groot_common.testing import module_domain_id

REPO = Path(__file__).resolve().parents[3]
COLLECT = REPO / "config" / "graphs" / "collect.yaml"


def collect(out, env, *extra, timeout=240):
    command = [resolve_executable("groot_common", "groot_launch"), str(COLLECT), "-p", "sim_bridge.task=libero_moka_pot",
               "-p", "expert_teleop.task=libero_moka_pot", "-p", f"recorder.output_dir={out}", *extra]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)
    return result.returncode, result.stdout + result.stderr


@pytest.fixture(scope="module")
def moka_bag(tmp_path_factory, request):
    """One moka-pot demonstration collected through the graph."""
    out = tmp_path_factory.mktemp("libero")
    env = ros_child_environment(domain_id=module_domain_id(request))
    code, text = collect(out, env, "-p", "sim_bridge.episodes=1", "-p", "sim_bridge.seed=5")
    assert code == 0, text
    return out / "libero_moka_pot-canonical-seed5", text


def test_a_moka_pot_demonstration_is_collected_through_the_graph(moka_bag):
    bag, text = moka_bag
    assert "runs in LIBERO's simulator: continuing in" in text
    events = [json.loads(deserialize(raw, t).data) for _, t, _, raw in iter_messages(bag, [topics.EPISODE.name])]
    assert [e["event"] for e in events] == ["start", "end"] and events[1]["success"] is True, events
    steps = events[1]["steps"]
    counts = {t.name: t.count for t in bag_topics(bag)}
    for name in (topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name, topics.JOINT_STATES_TOPIC.name, "/sim/masks"):
        assert counts[name] == steps + 1, (name, counts[name], steps)
    _, typename, _, raw = next(iter_messages(bag, ["/sim/masks"]))
    labels, count = np.unique(image_to_array(deserialize(raw, typename)), return_counts=True)
    assert labels.tolist() == [0, 1, 2, 3] and count.min() > 30   # background, moka pot, stove, robot


def test_without_the_libero_venv_the_bridge_stops_and_says_where_it_looked(tmp_path, request):
    env = ros_child_environment(domain_id=module_domain_id(request))
    env["GROOT_LIBERO_PYTHON"] = str(tmp_path / "no-venv" / "bin" / "python")
    code, text = collect(tmp_path, env, "-p", "sim_bridge.episodes=1", timeout=60)
    assert code != 0
    assert "the LIBERO venv: no Python at" in text and "no-venv" in text and "scripts/setup.sh" in text


def test_a_libero_task_is_not_built_by_the_robosuite_stand_in():
    with pytest.raises(ValueError, match="libero simulator, not in robosuite: build it with"):
        SimTask("libero_moka_pot")


def test_the_closed_loop_runs_on_a_libero_scene(moka_bag, tmp_path, request):
    """Annotated from the demonstration's first frame, a (tiny, untrained) two-object policy runs a short
    camera-hard episode through rgbd -> vos -> pointcloud -> policy_node against the LIBERO stand-in."""
    import torch
    from groot_perception.pointcloud import load_workspace
    from groot_policy.checkpoint import save_checkpoint
    from groot_policy.evaluation import main as groot_eval
    from groot_policy.factory import config_named
    from groot_policy.model import GrootPolicyNet

    bag, _ = moka_bag
    annotation = tmp_path / "annotation"
    annotate = [resolve_executable("groot_perception", "groot_annotate"), str(bag), "--scribbles-from-sim-masks",
                "--names", "moka pot,stove,robot", "--out", str(annotation)]
    result = subprocess.run(annotate, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "IoU vs sim" in result.stdout
    torch.manual_seed(0)
    checkpoint = tmp_path / "tiny.pt"
    save_checkpoint(checkpoint, GrootPolicyNet(config_named("cpu-ee", num_objects=2, gmm_hidden=(64, 64))),
                    load_workspace(), {"epoch": 0})
    out = tmp_path / "eval"
    assert groot_eval(["--task", "libero_moka_pot", "--checkpoint", str(checkpoint), "--annotation", str(annotation),
                       "--episodes", "1", "--settings", "camera-hard", "--sim", "horizon=6", "--out", str(out),
                       "--domain-id", str(module_domain_id(request) + 1), "--cell-timeout", "240"]) == 0
    cell = json.loads((out / "cells" / "groot" / "camera-hard" / "seed0.json").read_text())
    assert cell["episodes"] == [{"episode": 0, "episode_id": "libero_moka_pot-camera-hard-seed100000",
                                 "success": False, "steps": 6}]
    log = (out / "logs" / "groot" / "camera-hard" / "seed0.log").read_text()
    assert "rejected" not in log and "no mask for this frame" not in log, log[-3000:]
