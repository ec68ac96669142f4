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
               "-p", "expert_teleop.task=libero_moka_pot", "-p", f"recorder.output_dir={out}",
               "-p", "sim_bridge.width=128", "-p", "sim_bridge.height=128", *extra]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)
    return result.returncode, result.stdout + result.stderr


def test_a_moka_pot_demonstration_is_collected_through_the_graph(tmp_path, request):
    env = ros_child_environment(domain_id=module_domain_id(request))
    code, text = collect(tmp_path, env, "-p", "sim_bridge.episodes=1", "-p", "sim_bridge.seed=5")
    assert code == 0, text
    assert "runs in LIBERO's simulator: continuing in" in text
    bag = tmp_path / "libero_moka_pot-canonical-seed5"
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
