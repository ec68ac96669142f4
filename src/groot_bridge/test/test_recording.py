"""Episode-split recording: routing by stamp across reordered boundaries, latched state, failures."""

import errno
import json
import random

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, String

from groot_bridge.recording import EpisodeRecorder
from groot_common.bags import BagError, bag_qos, bag_topics, header_stamp_ns, iter_messages, with_header_stamp
from groot_common.messages import array_to_image, matrix_to_transform

MS = 1_000_000


def image(stamp_ns):
    return serialize_message(array_to_image(np.full((4, 4), stamp_ns // MS % 256, np.uint8), "mono8",
                                            stamp_ns=stamp_ns))


def event(kind, episode_id, stamp_ns):
    return serialize_message(String(data=json.dumps({"event": kind, "episode_id": episode_id, "stamp_ns": stamp_ns})))


def make_recorder(tmp_path):
    recorder = EpisodeRecorder(tmp_path / "bags", close_grace_s=0.3)
    recorder.add_topic("/camera", "sensor_msgs/msg/Image", bag_qos(False), latched=False)
    recorder.add_topic("/gripper", "std_msgs/msg/Float32", bag_qos(True), latched=False)
    recorder.add_topic("/groot/episode", "std_msgs/msg/String", bag_qos(True, True), latched=True)
    recorder.add_topic("/extrinsics", "geometry_msgs/msg/TransformStamped", bag_qos(True, True), latched=True)
    return recorder


def camera_stamps(bag):
    return [header_stamp_ns(raw) for topic, _, _, raw in iter_messages(bag, ["/camera"])]


def test_header_stamp_is_read_from_the_cdr_bytes():
    assert header_stamp_ns(image(1_234_567_890_123)) == 1_234_567_890_123


def test_header_stamp_is_replaced_in_the_cdr_bytes_and_nothing_else():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    raw = image(1_234_567_890_123)
    restamped = with_header_stamp(raw, 1_797_000_000_999_999_999)
    assert header_stamp_ns(restamped) == 1_797_000_000_999_999_999 and header_stamp_ns(raw) == 1_234_567_890_123
    assert restamped[12:] == raw[12:]
    message = deserialize_message(restamped, Image)
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (1_797_000_000, 999_999_999)
    with pytest.raises(BagError, match="negative"):
        with_header_stamp(raw, -1)
    with pytest.raises(BagError, match="too short"):
        with_header_stamp(raw[:8], 0)


def test_messages_reordered_around_boundaries_land_in_their_episode(tmp_path):
    recorder = make_recorder(tmp_path)
    rng = random.Random(0)
    arrivals = []  # (arrival order key, topic, raw)
    for episode, (start, end) in enumerate([(1000, 1500), (1500, 2000)]):
        arrivals.append((start + 0.5, "/groot/episode", event("start", f"ep{episode}", start * MS)))
        for stamp in range(start + 50, end + 1, 50):
            # Frames arrive up to 40 ms late relative to the events: across each boundary.
            arrivals.append((stamp + rng.uniform(-40, 40), "/camera", image(stamp * MS)))
        arrivals.append((end + 1, "/groot/episode", event("end", f"ep{episode}", end * MS)))
    now = 0.0
    for key, topic, raw in sorted(arrivals, key=lambda a: a[0]):
        now = key / 1000.0
        recorder.record(topic, int(key * MS), raw, now_s=now)
    recorder.expire(now + 1.0)
    assert [p.name for p in recorder.written] == ["ep0", "ep1"]
    assert camera_stamps(recorder.written[0]) == [s * MS for s in range(1050, 1501, 50)]
    assert camera_stamps(recorder.written[1]) == [s * MS for s in range(1550, 2001, 50)]


def test_latched_state_is_written_into_every_episode_bag(tmp_path):
    recorder = make_recorder(tmp_path)
    extrinsics = serialize_message(matrix_to_transform(np.eye(4), "base", "camera", stamp_ns=5))
    recorder.record("/extrinsics", 1, extrinsics, now_s=0.0)  # before any episode
    for index in range(2):
        recorder.record("/groot/episode", 10 + index, event("start", f"e{index}", 100 * index), now_s=0.1)
        recorder.record("/gripper", 11 + index, serialize_message(Float32(data=1.0)), now_s=0.1)
        recorder.record("/groot/episode", 12 + index, event("end", f"e{index}", 100 * index + 50), now_s=0.2)
    recorder.close()
    for bag in recorder.written:
        counts = {t.name: t.count for t in bag_topics(bag)}
        assert counts["/extrinsics"] == 1 and counts["/groot/episode"] == 2 and counts["/gripper"] == 1


def test_close_mid_episode_leaves_a_readable_bag(tmp_path):
    recorder = make_recorder(tmp_path)
    recorder.record("/groot/episode", 1, event("start", "cut", 0), now_s=0.0)
    for stamp in range(1, 11):
        recorder.record("/camera", stamp, image(stamp * MS), now_s=0.0)
    recorder.close()  # what SIGINT/SIGTERM do in the node
    assert camera_stamps(tmp_path / "bags" / "cut") == [s * MS for s in range(1, 11)]


def test_an_unreadable_episode_event_is_kept_and_splits_nothing(tmp_path):
    recorder = make_recorder(tmp_path)
    recorder.record("/groot/episode", 1, event("start", "kept", 0), now_s=0.0)
    recorder.record("/camera", 2, image(1 * MS), now_s=0.0)
    for text in ("not json", json.dumps(["start"]), json.dumps({"event": "start", "stamp_ns": "soon"})):
        recorder.record("/groot/episode", 3, serialize_message(String(data=text)), now_s=0.0)
    recorder.record("/camera", 4, image(2 * MS), now_s=0.0)
    recorder.record("/groot/episode", 5, event("end", "kept", 3 * MS), now_s=0.0)
    recorder.expire(1.0)
    assert [p.name for p in recorder.written] == ["kept"]
    assert camera_stamps(recorder.written[0]) == [1 * MS, 2 * MS]
    assert {t.name: t.count for t in bag_topics(recorder.written[0])}["/groot/episode"] == 5


def test_an_existing_bag_is_never_overwritten(tmp_path):
    recorder = make_recorder(tmp_path)
    for _ in range(2):
        recorder.record("/groot/episode", 1, event("start", "same", 0), now_s=0.0)
        recorder.record("/groot/episode", 2, event("end", "same", 0), now_s=0.0)
    recorder.close()
    assert sorted(p.name for p in recorder.written) == ["same", "same_1"]


def test_write_failure_is_an_error_naming_the_bag(tmp_path, monkeypatch):
    recorder = make_recorder(tmp_path)
    recorder.record("/groot/episode", 1, event("start", "full", 0), now_s=0.0)
    writer = recorder.current.writer._writer

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(writer, "write", disk_full)
    with pytest.raises(BagError, match=r"bag .*full: write failed on /camera \(\[Errno 28\] No space left"):
        recorder.record("/camera", 2, image(MS), now_s=0.0)


def test_unwritable_output_folder_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(BagError, match="recorder output folder .*file/bags: cannot create"):
        EpisodeRecorder(blocker / "bags")


def test_a_truncated_bag_is_named_in_the_error(tmp_path):
    recorder = make_recorder(tmp_path)
    recorder.record("/groot/episode", 1, event("start", "trunc", 0), now_s=0.0)
    for stamp in range(1, 200):
        recorder.record("/camera", stamp, image(stamp * MS), now_s=0.0)
    recorder.close()
    mcap = next((tmp_path / "bags" / "trunc").glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(BagError, match="bag .*trunc"):
        list(iter_messages(tmp_path / "bags" / "trunc"))


def episode_events(bag):
    from groot_common.bags import deserialize
    return [json.loads(deserialize(raw, t).data) for _, t, _, raw in iter_messages(bag, ["/groot/episode"])]


def test_a_recorder_stopped_mid_episode_marks_the_episode_interrupted(tmp_path):
    recorder = make_recorder(tmp_path)
    recorder.record("/groot/episode", 1, event("start", "ep0", 1000 * MS), now_s=0.0)
    for k in range(5):
        recorder.record("/camera", (1001 + k) * MS, image((1001 + k) * MS), now_s=0.01 * k)
    recorder.close()   # SIGINT/SIGTERM while the episode runs
    bag = tmp_path / "bags" / "ep0"
    assert len(camera_stamps(bag)) == 5
    end = episode_events(bag)[-1]
    assert end["event"] == "end" and end["interrupted"] is True and end["episode_id"] == "ep0"


def test_a_killed_recorders_bag_is_recovered_with_every_flushed_message(tmp_path):
    import shutil
    from groot_common.bags import open_bag, recover_bag
    recorder = make_recorder(tmp_path)
    recorder.flush_period_s = 0.05
    recorder.record("/groot/episode", 1, event("start", "ep0", 1000 * MS), now_s=0.0)
    for k in range(40):
        recorder.record("/camera", (1001 + k) * MS, image((1001 + k) * MS), now_s=0.01 * k)
    # SIGKILL: the bag stays as it is on disk at this moment (a copy, as the writer still holds the file open)
    killed = tmp_path / "killed" / "ep0"
    shutil.copytree(tmp_path / "bags" / "ep0", killed)
    with pytest.raises(BagError, match="no metadata.yaml"):
        open_bag(killed)
    recovery = recover_bag(killed)
    recovered = camera_stamps(killed)
    assert len(recovered) >= 35 and recovered == sorted(recovered)   # all but the last flush period's
    assert recovery.marked_interrupted and episode_events(killed)[-1]["interrupted"] is True
    assert (killed / "ep0.mcap.partial").is_file()
    with pytest.raises(BagError, match="complete already"):
        recover_bag(killed)
