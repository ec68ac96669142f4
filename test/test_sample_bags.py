"""The shipped sample bags (bags/sample, made by `make sample-bags`) are complete, readable episodes."""

import json
from pathlib import Path

from groot_common import topics
from groot_common.bags import bag_topics, deserialize, iter_messages

SAMPLES = Path(__file__).resolve().parents[1] / "bags" / "sample"


def test_two_successful_lift_episodes_with_every_training_topic():
    bags = sorted(p for p in SAMPLES.iterdir() if (p / "metadata.yaml").is_file())
    assert len(bags) == 2
    for bag in bags:
        counts = {t.name: t.count for t in bag_topics(bag)}
        events = [json.loads(deserialize(raw, t).data) for _, t, _, raw in iter_messages(bag, [topics.EPISODE.name])]
        assert events[0]["event"] == "start" and events[-1]["event"] == "end" and events[-1]["success"]
        frames = events[-1]["steps"] + 1
        for spec in (topics.CAMERA_COLOR, topics.CAMERA_DEPTH, topics.CAMERA_INFO, topics.JOINT_STATES_TOPIC,
                     topics.EE_POSE):
            assert counts[spec.name] == frames, (bag.name, spec.name)
        assert counts[topics.SOURCE_EXTRINSICS.name] >= 1 and counts[topics.CMD_TWIST.name] >= frames - 1
