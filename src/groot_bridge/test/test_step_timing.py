"""The realtime stand-in's rate statistics (groot_bridge.step_timing): periods, late steps, resets, commands."""

import math

import pytest

from groot_bridge.step_timing import StepTiming


def run(timing: StepTiming, periods_ms, start_s: float = 0.0) -> float:
    """Records one step at ``start_s`` and then one after each period; returns the last start."""
    timing.record(start_s, 0.01)
    for period in periods_ms:
        start_s += period * 1e-3
        timing.record(start_s, 0.01)
    return start_s


def test_periods_rate_and_late_steps():
    timing = StepTiming(0.05, late_after_s=0.1)
    run(timing, [50.0] * 98 + [120.0, 50.0])
    stats = timing.statistics()
    assert stats["window_periods"] == 100
    assert stats["period_ms_median"] == pytest.approx(50.0)
    assert stats["period_ms_max"] == pytest.approx(120.0)
    assert stats["late_steps"] == 1
    assert stats["rate_hz"] == pytest.approx(100 / (99 * 0.05 + 0.12))


def test_a_reset_is_neither_a_late_step_nor_a_period_and_the_window_goes_on_over_episodes():
    """Short episodes: the p99 is over the last steps of several of them, the reset pauses left out."""
    timing = StepTiming(0.05, late_after_s=0.1)
    end = run(timing, [50.0] * 30)
    timing.reset_gap()
    run(timing, [50.0] * 29 + [70.0], start_s=end + 2.0)   # a 2 s reset, then a slow step
    stats = timing.statistics()
    assert stats["window_periods"] == 60
    assert stats["late_steps"] == 0
    assert stats["period_ms_max"] == pytest.approx(70.0)
    assert stats["rate_hz"] == pytest.approx(60 / (59 * 0.05 + 0.07))


def test_the_window_keeps_the_newest_periods():
    timing = StepTiming(0.05, window=10)
    run(timing, [90.0] * 5 + [50.0] * 10)
    stats = timing.statistics()
    assert stats["window_periods"] == 10
    assert stats["period_ms_max"] == pytest.approx(50.0)
    assert stats["late_steps"] == 0   # 90 ms is under the default 100 ms


def test_commands_per_step_and_the_applied_observation_age():
    timing = StepTiming(0.05)
    for i, commands in enumerate([1, 1, 0, 3]):
        timing.record(i * 0.05, 0.01, commands, command_age_s=0.06 + 0.01 * i)
    stats = timing.statistics()
    assert stats["steps_one_command"] == pytest.approx(0.5)
    assert stats["steps_repeated"] == pytest.approx(0.25)
    assert stats["commands_lost_per_step"] == pytest.approx(0.5)
    assert stats["command_age_ms_median"] == pytest.approx(75.0)


def test_no_period_yet_is_nan_not_zero():
    timing = StepTiming(0.05)
    timing.record(0.0, 0.01)
    stats = timing.statistics()
    assert math.isnan(stats["period_ms_p99"]) and math.isnan(stats["rate_hz"])


def test_bad_configuration_is_refused_by_name():
    with pytest.raises(ValueError, match="expected positive times"):
        StepTiming(0.0)
