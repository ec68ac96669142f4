"""ControlLoop: the enable gate, warm-up, the safety rule (missing, stale by receive time, refused input → zero twist
at once, and resume), non-finite actions never becoming commands, speed limits, reset;
BackgroundActing: the network on a worker thread (never blocks the taker, newest observation wins, reset discards)."""

import threading
from dataclasses import replace

import numpy as np
import pytest
import torch

from groot_perception.pointcloud import load_workspace
from groot_policy.control import (INVALID, MAX_LINEAR_SPEED, MISSING, POLICY, STALE, WARMUP, BackgroundActing,
                                  ControlLoop, NonFiniteCommand, PhaseLock, SpeedLimits)
from groot_policy.factory import config_named
from groot_policy.model import GrootPolicyNet
from groot_policy.policy import Observation, Policy
from groot_policy.processing import points_by_object

CONFIG = config_named("cpu", group_size=16, gmm_hidden=(64, 64), history=4)


def make_loop(fed_at=0.0, **kwargs):
    """A loop over the streams points and joint_states, both received at ``fed_at`` (None: nothing received)."""
    torch.manual_seed(0)
    loop = ControlLoop(Policy(GrootPolicyNet(CONFIG), load_workspace(), sample=False), **kwargs)
    if fed_at is not None:
        feed(loop, fed_at)
    return loop


def feed(loop, at):
    for stream in loop.guard.streams:
        loop.guard.accept(stream, at)


def observation(seed=0):
    rng = np.random.default_rng(seed)
    return Observation(rng.normal([0.5, 0.0, 0.0], 0.02, (2, 64, 3)).astype(np.float32),
                       rng.normal(0, 0.5, 7), np.array([0.04]), ee_position=rng.normal([0.5, 0, 1.0], 0.05))


def test_disabled_loop_publishes_nothing_and_enabling_starts_fresh():
    loop = make_loop(enabled=False)
    assert loop.tick(observation(), 1, 0.0) is None and len(loop.policy.history) == 0
    loop.set_enabled(True)
    assert loop.tick(observation(), 1, 0.0).kind == POLICY
    loop.set_enabled(False)
    assert len(loop.policy.history) == 0 and loop.tick(observation(), 2, 0.0) is None


def test_missing_and_stale_input_give_zero_twist_then_the_policy_resumes():
    loop = make_loop(fed_at=None, enabled=True, stale_after_s=0.15)
    missing = loop.tick(observation(), 1, 0.0)
    assert missing.kind == MISSING and not missing.linear.any() and not missing.angular.any()
    assert missing.gripper == -1.0 and loop.stalled and loop.violation.stream == "points"
    feed(loop, 0.0)
    fresh = loop.tick(observation(), 1, 0.01)
    assert fresh.kind == POLICY and not loop.stalled
    stale = loop.tick(observation(1), 2, 0.151)   # received 151 ms ago
    assert stale.kind == STALE and not stale.linear.any() and stale.gripper == fresh.gripper  # gripper held
    feed(loop, 0.16)
    resumed = loop.tick(observation(2), 3, 0.17)
    assert resumed.kind == POLICY
    assert loop.counts == {POLICY: 2, WARMUP: 0, MISSING: 1, STALE: 1, INVALID: 0}


def test_freshness_is_by_receive_time_whatever_the_stamps_say():
    loop = make_loop(fed_at=10.0, enabled=True, stale_after_s=0.1)
    future_stamp = 10**18   # a frame stamped far ahead: its stamp keeps nothing alive
    assert loop.tick(observation(), future_stamp, 10.05).kind == POLICY
    assert loop.tick(observation(1), future_stamp + 1, 10.11).kind == STALE
    assert loop.guard.stamp_problem(future_stamp, 0) is not None        # and a receiver refuses such a stamp
    assert loop.guard.stamp_problem(50_000_000, 0) is None               # 50 ms ahead: within the tolerance


def test_a_refused_stream_stops_the_arm_at_once_until_valid_input_arrives():
    loop = make_loop(fed_at=0.0, enabled=True, stale_after_s=0.1)
    assert loop.tick(observation(), 1, 0.01).kind == POLICY
    loop.guard.reject("joint_states", "/joint_states: expected panda_joint1..7")
    refused = loop.tick(observation(1), 2, 0.02)          # long before anything is stale
    assert refused.kind == INVALID and not refused.linear.any()
    assert "panda_joint" in str(loop.violation) and loop.violation.stream == "joint_states"
    loop.guard.accept("joint_states", 0.03)
    assert loop.tick(observation(2), 3, 0.04).kind == POLICY
    assert loop.statistics()["joint_states_rejected"] == 1


def test_a_non_finite_action_is_a_fault_never_a_command():
    loop = make_loop(enabled=True)
    loop.policy.act = lambda observation, mode=True: np.full(7, np.nan)
    with pytest.raises(NonFiniteCommand, match="non-finite"):
        loop.tick(observation(), 1, 0.0)
    assert loop.counts[POLICY] == 0


def test_an_observation_is_given_to_the_policy_once():
    loop = make_loop(enabled=True)
    assert loop.tick(observation(), 5, 0.0).kind == POLICY
    assert loop.tick(observation(), 5, 0.01) is None   # same frame again: the consumer holds the command
    assert len(loop.policy.history) == 1


def test_warmup_fills_the_history_with_zero_commands():
    loop = make_loop(enabled=True, warmup_observations=2)
    kinds = [loop.tick(observation(i), i + 1, 0.0) for i in range(3)]
    assert [c.kind for c in kinds] == [WARMUP, WARMUP, POLICY]
    assert not kinds[0].linear.any() and len(loop.policy.history) == 3


def test_reset_clears_history_and_restarts_warmup():
    loop = make_loop(enabled=True, warmup_observations=1)
    first = [loop.tick(observation(i), i + 1, 0.0) for i in range(3)]
    loop.reset()
    assert len(loop.policy.history) == 0 and loop.gripper == -1.0
    again = [loop.tick(observation(i), i + 1, 0.0) for i in range(3)]   # same stamps accepted after a reset
    assert [c.kind for c in again] == [c.kind for c in first]
    assert all(np.allclose(a.linear, b.linear) for a, b in zip(first, again))


def test_commands_are_clipped_to_the_speed_limits():
    loop = make_loop(enabled=True, limits=SpeedLimits(linear=0.01, angular=0.02))
    for i in range(5):
        command = loop.tick(observation(i), i + 1, 0.0)
        assert np.all(np.abs(command.linear) <= 0.01 + 1e-12) and np.all(np.abs(command.angular) <= 0.02 + 1e-12)


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="speed limits"):
        SpeedLimits(linear=2 * MAX_LINEAR_SPEED)
    with pytest.raises(ValueError, match="stale limit"):
        make_loop(stale_after_s=0.0)


def test_points_by_object_orders_by_id_and_checks_counts():
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    points = points_by_object(xyz, np.array([2, 1, 2, 1], np.uint8), 2)
    assert points.shape == (2, 2, 3) and np.array_equal(points[0], xyz[[1, 3]])
    with pytest.raises(ValueError, match="expected 2 for this policy"):
        points_by_object(xyz, np.ones(4, np.uint8), 2)
    with pytest.raises(ValueError, match="equal counts"):
        points_by_object(xyz, np.array([1, 1, 1, 2], np.uint8), 2)


class GatedPolicy:
    """A real policy whose ``act`` waits for ``gate``: lets a test hold an inference in flight."""

    def __init__(self, policy):
        self.policy, self.gate, self.acting, self.answered = policy, threading.Semaphore(0), threading.Event(), []

    @property
    def history(self):
        return self.policy.history

    @property
    def prefix(self):
        return self.policy.prefix

    def prepare(self):
        self.policy.prepare()

    def act(self, observation, mode=True):
        self.acting.set()
        assert self.gate.acquire(timeout=20), "test never released the inference"
        self.answered.append(observation)
        return self.policy.act(observation, mode=mode)

    def reset(self):
        self.policy.reset()


def wait_for(predicate, timeout=20.0):
    event = threading.Event()
    for _ in range(int(timeout / 0.005)):
        if predicate():
            return True
        event.wait(0.005)
    return predicate()


@pytest.fixture
def gated():
    loop = make_loop(enabled=True)
    loop.policy = GatedPolicy(loop.policy)
    acting = BackgroundActing(loop)
    yield loop, acting
    for _ in range(10):
        loop.policy.gate.release()
    acting.close()


def test_background_acting_never_blocks_the_taker_and_the_newest_observation_wins(gated):
    loop, acting = gated
    acting.submit(observation(0), 1)
    assert loop.policy.acting.wait(20)
    assert acting.take() is None            # inference in flight: the taker gets nothing and goes on
    acting.submit(observation(1), 2)
    acting.submit(observation(2), 3)        # replaces 2 before the worker is free
    loop.policy.gate.release()
    assert wait_for(lambda: acting._ready is not None)
    command, ready_at = acting.take()
    assert command.kind == POLICY and command.stamp_ns == 1 and ready_at > 0
    loop.policy.gate.release()
    assert wait_for(lambda: acting._ready is not None)
    assert acting.take()[0].stamp_ns == 3 and acting.dropped == 1
    assert acting.take() is None and len(loop.policy.history) == 2


def test_background_acting_discards_what_an_exclusive_change_overtakes(gated):
    loop, acting = gated
    acting.submit(observation(0), 1)
    assert loop.policy.acting.wait(20)
    acting.submit(observation(1), 2)        # queued behind the inference in flight
    entered = threading.Event()

    def reset():
        with acting.exclusive() as held:    # waits for the inference in flight, then resets
            held.reset()
            entered.set()

    resetter = threading.Thread(target=reset)
    resetter.start()
    loop.policy.gate.release()
    resetter.join(20)
    assert entered.is_set() and acting.take() is None    # the in-flight command and the queued frame are gone
    assert len(loop.policy.history) == 0 and len(loop.policy.answered) == 1
    with acting.exclusive() as held:
        held.set_enabled(False)
    acting.submit(observation(2), 3)        # disabled: the worker does not act
    assert wait_for(lambda: acting._pending is None)
    loop.policy.gate.release()
    assert acting.take() is None and len(loop.policy.answered) == 1


def test_background_acting_prepares_the_next_step_after_each_command_and_a_reset_drops_it(gated):
    loop, acting = gated
    loop.policy.gate.release()
    acting.submit(observation(0), 1)
    assert wait_for(lambda: loop.prepare_ms)   # the worker went on to the next step's work, after the command
    assert acting.take()[0].stamp_ns == 1 and loop.policy.prefix is not None
    stats = loop.statistics()
    assert stats["prepare_ms_median"] > 0 and stats["tick_ms_median"] > 0
    assert 0 < stats["tick_cpu_ms_median"] <= stats["tick_ms_median"] * 1.05 + 0.1   # CPU time within the wall time
    with acting.exclusive() as held:
        held.reset()
    assert loop.policy.prefix is None and len(loop.policy.history) == 0
    with acting.exclusive() as held:
        held.set_enabled(False)
        held.prepare()                          # disabled: nothing to prepare for
    assert loop.policy.prefix is None and len(loop.prepare_ms) == 1


def test_background_acting_survives_a_bad_observation(gated):
    loop, acting = gated
    for _ in range(2):
        loop.policy.gate.release()
    bad = Observation(np.zeros((3, 64, 3), np.float32), np.zeros(7), np.array([0.04]), ee_position=np.zeros(3))
    acting.submit(bad, 1)                   # three objects for a two-object policy: refused, logged
    assert wait_for(lambda: len(loop.policy.answered) == 1)
    acting.submit(observation(1), 2)
    assert wait_for(lambda: acting._ready is not None)
    assert acting.take()[0].stamp_ns == 2


def simulate_phase_lock(lock, ready_offset_s, ticks, period_s=0.05, drift_s=0.0):
    """Commands ready at ``ready_offset_s`` (+ ``drift_s`` per period) after t = 0, a tick driven by ``lock``:
    the periods it chose and the waits it saw."""
    tick, ready, periods, waits = 0.0, ready_offset_s, [], []
    for _ in range(ticks):
        while ready + period_s + drift_s <= tick:   # the newest command finished before this tick
            ready += period_s + drift_s
        wait = tick - ready
        if wait >= 0:
            lock.observe(wait)
            waits.append(wait)
        periods.append(lock.next_period())
        tick += periods[-1]
    return np.array(periods), np.array(waits)


@pytest.mark.parametrize("ready_offset_s", [0.002, 0.02, 0.048])
def test_phase_lock_brings_the_tick_to_the_margin_without_a_period_off_by_more_than_the_slew(ready_offset_s):
    lock = PhaseLock(0.05, margin_s=0.003, slew_s=0.001)
    periods, waits = simulate_phase_lock(lock, ready_offset_s, 200)
    assert np.all(np.abs(periods - 0.05) <= 0.001 + 1e-12)
    assert abs(waits[-20:].mean() - 0.003) < 0.0005      # locked: each command waits the margin
    assert abs(lock.error_s) < 0.0005


def test_phase_lock_follows_a_camera_slower_than_the_tick():
    lock = PhaseLock(0.05, margin_s=0.003, slew_s=0.001)
    periods, waits = simulate_phase_lock(lock, 0.01, 400, drift_s=0.0002)   # frames every 50.2 ms
    assert np.all(np.abs(periods - 0.05) <= 0.001 + 1e-12)
    assert np.all(np.abs(waits[-50:] - 0.003) < 0.002)


def simulate_jittered_frames(lock, frames, period_s=0.05, offset_s=0.02, spread_s=0.015, seed=0):
    """Frame k captured at k·period, its command ready ``offset_s`` + U(0, ``spread_s``) later, a tick driven by
    ``lock`` publishing the newest ready command: each frame's latency (capture → the tick that published it;
    inf when a newer frame's command superseded it first) and the periods chosen."""
    ready = np.arange(frames) * period_s + offset_s + np.random.default_rng(seed).uniform(0, spread_s, frames)
    latency, periods = np.full(frames, np.inf), []
    tick, published = 0.0, -1
    while tick < ready[-1]:
        newest = int(np.searchsorted(ready, tick, side="right")) - 1
        if newest > published:
            latency[newest], published = tick - newest * period_s, newest
            lock.observe(tick - ready[newest])
        periods.append(lock.next_period())
        tick += periods[-1]
    return latency, np.array(periods)


def test_phase_lock_at_a_high_quantile_answers_nearly_every_frame_at_its_own_tick():
    """Readiness spread over 15 ms: locked to the typical command, many commands just miss their tick and wait a
    period (or are superseded); locked to the 0.99 quantile every frame is answered after a near-constant delay."""
    typical, _ = simulate_jittered_frames(PhaseLock(0.05, 0.003, 0.001, quantile=0.5), 1000)
    slowest, periods = simulate_jittered_frames(PhaseLock(0.05, 0.003, 0.001, quantile=0.99), 1000)
    settled = slice(300, None)
    assert np.mean(~np.isfinite(typical[settled])) > 0.1   # superseded before any tick published them
    assert np.mean(np.isfinite(slowest[settled])) > 0.98
    answered = slowest[settled][np.isfinite(slowest[settled])]
    assert np.percentile(answered, 99) < 0.02 + 0.015 + 0.003 + 0.004   # the slowest ready + margin, about
    assert np.all(np.abs(periods - 0.05) <= 0.001 + 1e-12)


def test_phase_lock_without_observations_keeps_the_nominal_period_and_refuses_bad_settings():
    assert PhaseLock(0.05, 0.003).next_period() == 0.05
    with pytest.raises(ValueError, match="phase lock"):
        PhaseLock(0.05, margin_s=0.06)
    with pytest.raises(ValueError, match="quantile"):
        PhaseLock(0.05, 0.003, quantile=1.0)


def test_prepare_ahead_off_leaves_all_the_work_to_act_with_the_same_commands():
    ahead, inline = make_loop(enabled=True), make_loop(enabled=True, prepare_ahead=False)
    for stamp in range(1, 6):
        a, b = ahead.tick(observation(stamp), stamp, 0.0), inline.tick(observation(stamp), stamp, 0.0)
        ahead.prepare()
        inline.prepare()
        assert ahead.policy.prefix is not None and inline.policy.prefix is None
        assert np.allclose(a.linear, b.linear, atol=1e-5) and np.allclose(a.angular, b.angular, atol=1e-5)
    assert len(ahead.prepare_ms) == 5 and not inline.prepare_ms


def test_background_acting_acts_on_the_refreshed_observation():
    """refresh (policy_node's robot_state: newest) runs in the worker right before the network acts: what the
    network sees is the frame's points with the state the refresh put in, taken at that moment."""
    loop = make_loop(enabled=True)
    loop.policy = GatedPolicy(loop.policy)
    newest = {"joints": np.full(7, 0.3)}
    refreshed = []

    def refresh(obs):
        refreshed.append(obs)
        return replace(obs, joints=newest["joints"].copy())

    acting = BackgroundActing(loop, refresh=refresh)
    try:
        frame = observation(0)
        newest["joints"] = np.full(7, 0.7)    # the arm moved after the frame was submitted
        acting.submit(frame, 1)
        loop.policy.gate.release()
        assert wait_for(lambda: acting._ready is not None)
        seen = loop.policy.answered[0]
        assert refreshed == [frame] and np.allclose(seen.joints, 0.7)
        assert seen.object_points is frame.object_points   # the frame's points, untouched
    finally:
        for _ in range(3):
            loop.policy.gate.release()
        acting.close()
