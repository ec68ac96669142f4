"""The policy's control loop without ROS: gating, warm-up, stale-input watchdog, speed limits, tick statistics.

``policy_node`` is a thin adapter around :class:`ControlLoop`: it feeds observations in and publishes the
:class:`Command` that comes out. Every decision a robot needs to be safe lives here, so it is tested without a
ROS graph:

- disabled (the ``~/enable`` gate): no command at all, and the history is dropped, so enabling starts fresh;
- no observation yet, or the newest one older than ``stale_after_s``: a zero twist with the gripper held, counted
  and reported; the loop resumes by itself when fresh input arrives;
- the first ``warmup_observations`` observations fill the history and answer with a zero twist;
- otherwise the policy's action, clipped per axis to the configured speed limits.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Deque, Dict, Optional

import numpy as np

from groot_perception.osc import CONTROL_HZ, OSC_OUTPUT_MAX, action_to_twist
from groot_policy.policy import Observation, Policy

#: The fastest twist the stand-in's controller can execute: the OSC output limits per control period.
MAX_LINEAR_SPEED = float(OSC_OUTPUT_MAX[0] * CONTROL_HZ)    # m/s
MAX_ANGULAR_SPEED = float(OSC_OUTPUT_MAX[3] * CONTROL_HZ)   # rad/s

#: Why a command is what it is (also the diagnostics' vocabulary).
POLICY, WARMUP, STALE, MISSING = "policy", "warmup", "stale", "missing"


@dataclass(frozen=True)
class Command:
    linear: np.ndarray     # (3,) m/s, base frame
    angular: np.ndarray    # (3,) rad/s, base frame
    gripper: float         # -1 open .. +1 close
    kind: str              # POLICY, WARMUP, STALE or MISSING
    stamp_ns: int          # the observation it answers (0 when there was none)


@dataclass(frozen=True)
class SpeedLimits:
    linear: float = MAX_LINEAR_SPEED
    angular: float = MAX_ANGULAR_SPEED

    def __post_init__(self) -> None:
        if not (0.0 < self.linear <= MAX_LINEAR_SPEED and 0.0 < self.angular <= MAX_ANGULAR_SPEED):
            raise ValueError(f"speed limits {self.linear} m/s, {self.angular} rad/s: expected (0, "
                             f"{MAX_LINEAR_SPEED}] m/s and (0, {MAX_ANGULAR_SPEED}] rad/s")


class ControlLoop:
    def __init__(self, policy: Policy, *, warmup_observations: int = 0, stale_after_s: float = 0.15,
                 limits: SpeedLimits = SpeedLimits(), enabled: bool = False, mode: bool = True) -> None:
        if warmup_observations < 0 or stale_after_s <= 0:
            raise ValueError(f"warm-up {warmup_observations} observations, stale limit {stale_after_s} s: "
                             f"expected ≥ 0 and > 0")
        self.policy = policy
        self.warmup_observations = int(warmup_observations)
        self.stale_after_s = float(stale_after_s)
        self.limits = limits
        self.mode = bool(mode)          # True: the GMM's most likely mode; False: sample
        self.enabled = bool(enabled)
        self.gripper = -1.0             # held through stale periods; open until the policy says otherwise
        self.seen = 0                   # observations given to the policy since the last reset
        self.last_stamp_ns: Optional[int] = None
        self.counts: Dict[str, int] = {POLICY: 0, WARMUP: 0, STALE: 0, MISSING: 0}
        self.tick_ms: Deque[float] = deque(maxlen=2000)
        self.stalled = False            # in a stale period now (the node logs the transitions)

    # --- state --------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """A new episode: clear the history and the warm-up count; the gripper opens."""
        self.policy.reset()
        self.seen = 0
        self.last_stamp_ns = None
        self.gripper = -1.0

    def set_enabled(self, enabled: bool) -> None:
        if bool(enabled) != self.enabled:
            self.reset()
        self.enabled = bool(enabled)

    # --- one control tick ---------------------------------------------------------------------------------
    def tick(self, observation: Optional[Observation], stamp_ns: int, age_s: float) -> Optional[Command]:
        """The command for this tick. ``observation`` is the newest one (None when none arrived yet), taken at
        ``stamp_ns`` and ``age_s`` old now. An observation seen before is not given to the policy again (the
        history holds one entry per camera frame): its command is held while it is fresh. None when disabled."""
        if not self.enabled:
            return None
        if observation is None:
            return self._hold(MISSING, 0)
        if age_s > self.stale_after_s:
            return self._hold(STALE, stamp_ns)
        self.stalled = False
        if stamp_ns == self.last_stamp_ns:
            return None  # already answered; the consumer holds the last command (zero-order hold)
        start = time.perf_counter()
        action = self.policy.act(observation, mode=self.mode)
        self.tick_ms.append((time.perf_counter() - start) * 1e3)
        self.last_stamp_ns = stamp_ns
        self.seen += 1
        if self.seen <= self.warmup_observations:
            return self._hold(WARMUP, stamp_ns)
        linear, angular, gripper = action_to_twist(action)
        self.gripper = float(np.clip(gripper, -1.0, 1.0))
        self.counts[POLICY] += 1
        return Command(np.clip(linear, -self.limits.linear, self.limits.linear),
                       np.clip(angular, -self.limits.angular, self.limits.angular), self.gripper, POLICY, stamp_ns)

    def _hold(self, kind: str, stamp_ns: int) -> Command:
        self.counts[kind] += 1
        if kind in (STALE, MISSING):
            self.stalled = True
        return Command(np.zeros(3), np.zeros(3), self.gripper, kind, stamp_ns)

    # --- reporting ----------------------------------------------------------------------------------------
    def statistics(self) -> Dict[str, float]:
        ticks = np.asarray(self.tick_ms, np.float64)
        return {"enabled": float(self.enabled), "observations": float(self.seen),
                **{f"{k}_commands": float(v) for k, v in self.counts.items()},
                "tick_ms_median": float(np.median(ticks)) if ticks.size else float("nan"),
                "tick_ms_p99": float(np.percentile(ticks, 99)) if ticks.size else float("nan"),
                "tick_ms_max": float(ticks.max()) if ticks.size else float("nan")}
