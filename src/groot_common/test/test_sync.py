"""The stamp synchronizer: pairs jittery streams with drops, keeps its bound, never pairs across the slop."""

import numpy as np
import pytest

from groot_common.sync import StampSynchronizer

MS = 1_000_000


def collect(sync):
    matches = []
    sync.on_match = lambda *messages: matches.append(messages)
    return matches


def test_pairs_jittered_streams_with_drops():
    rng = np.random.default_rng(1)
    sync = StampSynchronizer(["color", "depth"], slop=0.005, queue_size=4)
    matches = collect(sync)
    events = []
    dropped_color, dropped_depth = set(rng.choice(300, 30, replace=False)), set(rng.choice(300, 30, replace=False))
    for frame in range(300):
        t = (frame + 10) * 33 * MS  # offset keeps jittered stamps positive
        # Stamps jitter by up to ±2 ms; arrival order between the two streams jitters too.
        if frame not in dropped_color:
            events.append((t + rng.uniform(0, 3) * MS, "color", t + int(rng.uniform(-2, 2) * MS), frame))
        if frame not in dropped_depth:
            events.append((t + rng.uniform(0, 3) * MS, "depth", t + int(rng.uniform(-2, 2) * MS), frame))
    for _, stream, stamp, frame in sorted(events):
        sync.add(stream, stamp, (stamp, frame))
    expected = 300 - len(dropped_color | dropped_depth)
    assert len(matches) == expected == sync.stats.matched
    assert all(color[1] == depth[1] for color, depth in matches)  # always the same frame
    assert all(abs(color[0] - depth[0]) <= 5 * MS for color, depth in matches)


def test_never_pairs_across_the_slop():
    sync = StampSynchronizer(2, slop=0.005)
    matches = collect(sync)
    sync.add(0, 100 * MS, "a")
    sync.add(1, 106 * MS, "b")  # 6 ms apart
    assert matches == []
    sync.add(0, 111 * MS, "c")  # 5 ms from b: allowed
    assert matches == [("c", "b")]


def test_three_streams_need_all_within_slop():
    sync = StampSynchronizer(["color", "depth", "info"], slop=0.004)
    matches = collect(sync)
    sync.add("color", 100 * MS, "c")
    sync.add("depth", 103 * MS, "d")
    sync.add("info", 97 * MS, "i")  # within 4 ms of color but 6 ms from depth: the set spans 6 ms
    assert matches == []
    sync.add("info", 101 * MS, "i2")
    assert matches == [("c", "d", "i2")]


def test_queue_stays_bounded_when_one_stream_is_silent():
    sync = StampSynchronizer(2, slop=0.001, queue_size=3)
    for k in range(1000):
        sync.add(0, k * 10 * MS, k)
    assert sync.queued(0) == 3 and sync.stats.dropped_overflow == 997
    match = sync.add(1, 999 * 10 * MS, "late depth")
    assert match == (999, "late depth")


def test_out_of_order_and_stale_messages_are_dropped():
    sync = StampSynchronizer(2, slop=0.002)
    matches = collect(sync)
    sync.add(0, 200 * MS, "a")
    sync.add(1, 200 * MS, "b")
    assert matches == [("a", "b")]
    assert sync.add(0, 150 * MS, "old") is None  # older than what was already matched
    sync.add(0, 300 * MS, "c")
    assert sync.add(0, 250 * MS, "out of order") is None
    assert sync.stats.dropped_out_of_order == 2


def test_picks_the_closest_candidate_and_discards_older_ones():
    sync = StampSynchronizer(2, slop=0.010)
    matches = collect(sync)
    for stamp in (90, 95, 99, 104):
        sync.add(0, stamp * MS, stamp)
    sync.add(1, 100 * MS, "depth")
    assert matches == [(99, "depth")]
    assert sync.stats.dropped_unmatched == 2 and sync.queued(0) == 1  # 90 and 95 passed over, 104 kept


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="at least 2 streams"):
        StampSynchronizer(1, slop=0.01)
    with pytest.raises(ValueError, match="slop"):
        StampSynchronizer(2, slop=-1)
    with pytest.raises(ValueError, match="unknown stream 'ir'"):
        StampSynchronizer(["color", "depth"], slop=0.01).add("ir", 0, None)


def test_a_future_stamped_message_is_dropped_and_does_not_block_the_stream():
    drops, matched = [], []
    clock = [10 * 10**9]
    sync = StampSynchronizer(["a", "b"], slop=0.0, clock=lambda: clock[0], future_tolerance_s=0.1,
                             on_drop=lambda kind, stream, stamp: drops.append((kind, stream)),
                             on_match=lambda *m: matched.append(m))
    hour = 3600 * 10**9
    assert sync.add("a", clock[0] + hour, "future") is None and sync.add("b", clock[0] + hour, "future") is None
    assert drops == [("future", "a"), ("future", "b")] and sync.stats.dropped_future == 2
    for k in range(1, 4):   # the correctly stamped frames after it all match
        clock[0] += 50_000_000
        sync.add("a", clock[0], k)
        sync.add("b", clock[0], k)
    assert [m[0] for m in matched] == [1, 2, 3]


def test_stamps_that_jump_back_restart_the_matching_instead_of_dropping_the_stream():
    drops, matched = [], []
    sync = StampSynchronizer(["a", "b"], slop=0.0, jump_back_s=1.0, on_drop=lambda *d: drops.append(d[0]),
                             on_match=lambda *m: matched.append(m))
    for stamp in (100 * 10**9, 100 * 10**9 + 50_000_000):
        sync.add("a", stamp, stamp)
        sync.add("b", stamp, stamp)
    sync.add("a", 100 * 10**9, "late")              # just out of order: dropped
    assert drops == ["out of order"]
    restarted = 5 * 10**9                            # the source restarted: its clock is 95 s back
    sync.add("a", restarted, "new")
    sync.add("b", restarted, "new")
    assert "restart" in drops and sync.stats.restarts >= 1 and matched[-1] == ("new", "new")
