"""How well a realtime loop holds its rate: achieved rate, step periods, late steps and the work per step (no ROS).

The realtime stand-in reports these on ``/diagnostics`` (docs/simulation.md): a step is *late* when it starts more
than ``late_after_s`` after the one before it (a robot does not wait, so a late step is time the policy's command
was applied for longer than it was meant to be).

A loop that applies the newest command (zero-order hold) also counts, per step, how many commands arrived since
the step before: one is the intended case; none means the previous command was applied again (a repeated step of
motion); more than one means all but the newest were never applied (lost).
"""

from __future__ import annotations

from collections import deque
from typing import Deque, Dict, Optional

import numpy as np


class StepTiming:
    def __init__(self, period_s: float, late_after_s: float = 0.1, window: int = 400) -> None:
        if period_s <= 0 or late_after_s <= 0 or window < 2:
            raise ValueError(f"step timing: period {period_s} s, late after {late_after_s} s, window {window}: "
                             "expected positive times and a window of at least 2 steps")
        self.period_s, self.late_after_s = float(period_s), float(late_after_s)
        self.last_start: Optional[float] = None               # monotonic start of the newest step
        self.periods_ms: Deque[float] = deque(maxlen=window)  # start to start, over episodes, resets left out
        self.work_ms: Deque[float] = deque(maxlen=window)    # time each step took (physics, render, publish)
        self.steps = 0
        self.late = 0
        self.commands: Deque[int] = deque(maxlen=window)   # commands that arrived before each step
        self.command_age_ms: Deque[float] = deque(maxlen=window)   # age of the applied command's observation

    def record(self, start_s: float, work_s: float, commands: Optional[int] = None,
               command_age_s: Optional[float] = None) -> Optional[float]:
        """One step: when it started, how long it took, how many commands arrived since the step before, and how
        old the observation was that the command it applied answered (its stamp against this step's start).
        Returns the period (s) when this step was late, else None."""
        late = None
        if self.last_start is not None:
            period_s = start_s - self.last_start
            if period_s > self.late_after_s:
                self.late, late = self.late + 1, period_s
            self.periods_ms.append(1e3 * period_s)
        self.last_start = float(start_s)
        self.work_ms.append(1e3 * float(work_s))
        if commands is not None:
            self.commands.append(int(commands))
        if command_age_s is not None:
            self.command_age_ms.append(1e3 * float(command_age_s))
        self.steps += 1
        return late

    def reset_gap(self) -> None:
        """Between episodes: the pause for a reset is not a late step, nor a period (the window of periods goes on
        over episodes, so its p99 is over the last ``window`` steps however short the episodes)."""
        self.last_start = None
        self.commands.clear()
        self.command_age_ms.clear()

    def statistics(self) -> Dict[str, float]:
        periods = np.asarray(self.periods_ms)
        work = np.asarray(self.work_ms)
        span = periods.sum() * 1e-3
        nan = float("nan")
        return {"steps": float(self.steps), "late_steps": float(self.late), "window_periods": float(periods.size),
                "rate_hz": periods.size / span if span > 0 else nan,
                "period_ms_median": float(np.median(periods)) if periods.size else nan,
                "period_ms_p99": float(np.percentile(periods, 99)) if periods.size else nan,
                "period_ms_max": float(periods.max()) if periods.size else nan,
                "work_ms_median": float(np.median(work)) if work.size else nan,
                "work_ms_p99": float(np.percentile(work, 99)) if work.size else nan,
                **self.command_statistics()}

    def command_statistics(self) -> Dict[str, float]:
        """Shares of the window's steps with exactly one new command, none (the previous one repeated), and the
        commands lost to a newer one before any step applied them, per step."""
        counts, ages = np.asarray(self.commands), np.asarray(self.command_age_ms)
        stats = {}
        if counts.size:
            stats.update(steps_one_command=float(np.mean(counts == 1)), steps_repeated=float(np.mean(counts == 0)),
                         commands_lost_per_step=float(np.mean(np.maximum(counts - 1, 0))))
        if ages.size:
            stats.update(command_age_ms_median=float(np.median(ages)), command_age_ms_p99=float(np.percentile(ages, 99)))
        return stats
