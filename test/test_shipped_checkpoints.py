"""The checkpoints shipped in the repository (make demo uses them): each loads, matches its provenance, and a
point-cloud policy carries the annotation its VOS primes on."""

import json
from pathlib import Path

import pytest

from groot_policy.checkpoint import load_checkpoint
from groot_policy.checkpoint import file_sha256 as sha256

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "checkpoints").glob("*/policy.pt"))


def test_the_demo_tasks_are_shipped():
    assert {p.parent.name for p in SHIPPED} >= {"lift", "stack"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.parent.name)
def test_a_shipped_checkpoint_loads_and_matches_its_provenance(path):
    net, workspace, metadata = load_checkpoint(path)
    provenance = json.loads((path.parent / "provenance.json").read_text())
    assert provenance["checkpoint"]["sha256"] == sha256(path)
    assert provenance["checkpoint"]["model"] == net.config.name
    assert "make reproduce TASK=" in provenance["command"] and provenance["training"]["epochs"] >= 1
    assert path.stat().st_size < 8_000_000   # kept small: float16
    if net.config.observation == "points":
        annotation = path.parent / "annotation" / "annotation.yaml"
        assert annotation.is_file()
        assert net.config.num_objects == len(provenance["annotation"]["objects"]) - 1   # all but the robot
