"""ControlLoop: the enable gate, warm-up, stale/missing input → zero twist and resume, speed limits, reset."""

import numpy as np
import pytest
import torch

from groot_perception.pointcloud import load_workspace
from groot_policy.control import (MAX_LINEAR_SPEED, MISSING, POLICY, STALE, WARMUP, ControlLoop, SpeedLimits)
from groot_policy.model import GrootPolicyNet, config_named
from groot_policy.policy import Observation, Policy, points_by_object

CONFIG = config_named("cpu", group_size=16, gmm_hidden=(64, 64), history=4)


def make_loop(**kwargs):
    torch.manual_seed(0)
    return ControlLoop(Policy(GrootPolicyNet(CONFIG), load_workspace(), sample=False), **kwargs)


def observation(seed=0):
    rng = np.random.default_rng(seed)
    return Observation(rng.normal([0.5, 0.0, 0.85], 0.02, (2, 64, 3)).astype(np.float32),
                       rng.normal(0, 0.5, 7), np.array([0.04]), ee_position=rng.normal([0.5, 0, 1.0], 0.05))


def test_disabled_loop_publishes_nothing_and_enabling_starts_fresh():
    loop = make_loop(enabled=False)
    assert loop.tick(observation(), 1, 0.0) is None and len(loop.policy.history) == 0
    loop.set_enabled(True)
    assert loop.tick(observation(), 1, 0.0).kind == POLICY
    loop.set_enabled(False)
    assert len(loop.policy.history) == 0 and loop.tick(observation(), 2, 0.0) is None


def test_missing_and_stale_input_give_zero_twist_then_the_policy_resumes():
    loop = make_loop(enabled=True, stale_after_s=0.15)
    missing = loop.tick(None, 0, float("inf"))
    assert missing.kind == MISSING and not missing.linear.any() and not missing.angular.any()
    assert missing.gripper == -1.0 and loop.stalled
    fresh = loop.tick(observation(), 1, 0.01)
    assert fresh.kind == POLICY and not loop.stalled
    stale = loop.tick(observation(1), 2, 0.151)
    assert stale.kind == STALE and not stale.linear.any() and stale.gripper == fresh.gripper  # gripper held
    resumed = loop.tick(observation(2), 3, 0.02)
    assert resumed.kind == POLICY
    assert loop.counts == {POLICY: 2, WARMUP: 0, STALE: 1, MISSING: 1}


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
