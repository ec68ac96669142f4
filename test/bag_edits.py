"""Shared by the tests that feed tools edited copies of the sample bags."""

import json
from pathlib import Path

from groot_common import topics
from groot_common.bags import deserialize, iter_messages


def rewritten_bag(bag: Path, out: Path, edit) -> Path:
    """A copy of ``bag`` where ``edit(topic, type_name, bag_time, raw)`` gives each message's replacements, as a
    list of (bag_time, raw) (the same message untouched: ``[(bag_time, raw)]``)."""
    from groot_common.bags import BagWriter, bag_topics
    writer = BagWriter(out)
    for topic in bag_topics(bag):
        writer.add_topic(topic.name, topic.type_name, topic.qos)
    for topic, type_name, bag_time, raw in iter_messages(bag):
        for when, data in edit(topic, type_name, bag_time, raw):
            writer.write(topic, when, data)
    writer.close()
    return out


def end_event_copy(bag: Path, out: Path, replace) -> Path:
    """``bag`` rewritten with its /groot/episode end event replaced by ``replace(event)``."""
    from groot_common.bags import TYPESTORE

    def edit(topic, type_name, bag_time, raw):
        if topic == topics.EPISODE.name:
            msg = deserialize(raw, type_name)
            event = json.loads(msg.data)
            if event.get("event") == "end":
                msg.data = json.dumps(replace(event))
                raw = TYPESTORE.serialize_cdr(msg, type_name)
        return [(bag_time, raw)]

    return rewritten_bag(bag, out, edit)


def failed_copy(bag: Path, out: Path) -> Path:
    """``bag`` with its end event reporting success=false."""
    return end_event_copy(bag, out, lambda event: {**event, "success": False})
