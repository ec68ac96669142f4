"""The policy's control loop without ROS: gating, warm-up, stale-input watchdog, speed limits, tick statistics.

``policy_node`` is a thin adapter around :class:`ControlLoop`: it feeds observations in and publishes the
:class:`Command` that comes out. Every decision a robot needs to be safe lives here, so it is tested without a
ROS graph:

- disabled (the ``~/enable`` gate): no command at all, and the history is dropped, so enabling starts fresh;
- the safety rule (:mod:`groot_common.safety`, docs/safety.md) over every input stream the policy uses: nothing
  valid received yet, a stream whose newest valid message is older than ``stale_after_s`` by receive time, or a
  stream whose newest message was refused → a zero twist with the gripper held, counted by kind and reported; the
  loop resumes by itself when every stream is valid and fresh again;
- the first ``warmup_observations`` observations fill the history and answer with a zero twist;
- otherwise the policy's action, checked finite (a non-finite action is a fault, :class:`NonFiniteCommand`, and
  never becomes a command) and clipped per axis to the configured speed limits.

For a realtime command stream, :class:`BackgroundActing` runs the network on a worker thread and
:class:`PhaseLock` keeps the publishing tick a margin after commands are ready without a period off by more
than its slew.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Deque, Dict, Iterator, Optional, Tuple

import numpy as np

from groot_common.osc import CONTROL_HZ, OSC_OUTPUT_MAX, action_to_twist
from groot_common.safety import INVALID, MISSING, STALE, NonFiniteCommand, StreamGuard, Violation, check_command
from groot_policy.policy import Observation, Policy

#: The fastest twist the stand-in's controller can execute: the OSC output limits per control period.
MAX_LINEAR_SPEED = float(OSC_OUTPUT_MAX[0] * CONTROL_HZ)    # m/s
MAX_ANGULAR_SPEED = float(OSC_OUTPUT_MAX[3] * CONTROL_HZ)   # rad/s

#: Why a command is what it is (also the diagnostics' vocabulary): the policy's, warm-up, or a stop of the safety
#: rule (MISSING, STALE, INVALID from groot_common.safety).
POLICY, WARMUP = "policy", "warmup"
STOPS = (MISSING, STALE, INVALID)
__all__ = ["POLICY", "WARMUP", "MISSING", "STALE", "INVALID", "STOPS", "NonFiniteCommand", "Command", "SpeedLimits",
           "ControlLoop", "BackgroundActing", "PhaseLock"]

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Command:
    linear: np.ndarray     # (3,) m/s, base frame
    angular: np.ndarray    # (3,) rad/s, base frame
    gripper: float         # -1 open .. +1 close
    kind: str              # POLICY, WARMUP, or a stop: MISSING, STALE, INVALID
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
    def __init__(self, policy: Policy, *, streams=("points", "joint_states"), warmup_observations: int = 0,
                 stale_after_s: float = 0.085, future_tolerance_s: float = 0.1, limits: SpeedLimits = SpeedLimits(),
                 enabled: bool = False, mode: bool = True, prepare_ahead: bool = True) -> None:
        """``streams``: the input streams the policy acts on, each kept by the safety rule's :attr:`guard` (the
        caller reports their messages: ``guard.accept`` / ``guard.reject``)."""
        if warmup_observations < 0 or stale_after_s <= 0:
            raise ValueError(f"warm-up {warmup_observations} observations, stale limit {stale_after_s} s: "
                             f"expected ≥ 0 and > 0")
        self.policy = policy
        self.guard = StreamGuard(streams, stale_after_s, future_tolerance_s)
        self.observation_stream = self.guard.streams[0]   # the frames (points or images) the policy acts on
        self.warmup_observations = int(warmup_observations)
        self.limits = limits
        self.mode = bool(mode)          # True: the GMM's most likely mode; False: sample
        self.prepare_ahead = bool(prepare_ahead)   # False: prepare() does nothing and act does all the work
        self.enabled = bool(enabled)
        self.gripper = -1.0             # held through stale periods; open until the policy says otherwise
        self.seen = 0                   # observations given to the policy since the last reset
        self.last_stamp_ns: Optional[int] = None
        self.counts: Dict[str, int] = {POLICY: 0, WARMUP: 0, MISSING: 0, STALE: 0, INVALID: 0}
        self.violation: Optional[Violation] = None   # why the arm stands still now (None while it may move)
        self.tick_ms: Deque[float] = deque(maxlen=2000)      # Policy.act: observation → action
        # ... the CPU time the acting thread spent in it: tick − tick_cpu is time spent waiting for a CPU (or the GIL)
        self.tick_cpu_ms: Deque[float] = deque(maxlen=2000)
        self.prepare_ms: Deque[float] = deque(maxlen=2000)   # Policy.prepare: the work done between frames
        self.stalled = False            # in a stale period now (the node logs the transitions)

    # --- state --------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """A new episode: clear the history and the warm-up count; the gripper opens. (The input streams' state
        stays: their freshness is by receive time, and a refused stream stays refused until valid input.)"""
        self.policy.reset()
        self.seen = 0
        self.last_stamp_ns = None
        self.gripper = -1.0

    def set_enabled(self, enabled: bool) -> None:
        if bool(enabled) != self.enabled:
            self.reset()
        self.enabled = bool(enabled)

    # --- one control tick ---------------------------------------------------------------------------------
    def tick(self, observation: Optional[Observation], stamp_ns: int, now_s: float, *, fresh: bool = True
             ) -> Optional[Command]:
        """The command for this tick. ``observation`` is the newest one (None when none arrived yet), taken at
        ``stamp_ns``; ``now_s`` is the caller's monotonic clock (the one its ``guard`` receive times are on). An
        observation seen before is not given to the policy again (the history holds one entry per camera frame):
        its command is held while it is fresh. None when disabled. ``fresh=False``: no freshness check (lockstep)."""
        if not self.enabled:
            return None
        held = self.watchdog(observation, stamp_ns, now_s, fresh=fresh)
        return held if held is not None else self.act(observation, stamp_ns)

    def watchdog(self, observation: Optional[Observation], stamp_ns: int, now_s: float, *, fresh: bool = True
                 ) -> Optional[Command]:
        """A zero twist (gripper held) when the safety rule says the arm must stand still (:attr:`violation`
        says why); else None, and a stop ends."""
        violation = self.guard.violation(now_s, fresh=fresh)
        if violation is None and observation is None:
            violation = Violation("observation", MISSING, "no observation yet")
        self.violation = violation
        if violation is not None:
            return self._hold(violation.kind, stamp_ns if violation.kind != MISSING else 0)
        self.stalled = False
        return None

    def act(self, observation: Observation, stamp_ns: int) -> Optional[Command]:
        """The policy's answer to a fresh observation (a zero twist during warm-up); None for one already
        answered (the consumer holds the last command: zero-order hold)."""
        if stamp_ns == self.last_stamp_ns:
            return None
        start, cpu_start = time.perf_counter(), time.thread_time()
        action = self.policy.act(observation, mode=self.mode)
        self.tick_ms.append((time.perf_counter() - start) * 1e3)
        self.tick_cpu_ms.append((time.thread_time() - cpu_start) * 1e3)
        self.last_stamp_ns = stamp_ns
        self.seen += 1
        if self.seen <= self.warmup_observations:
            return self._hold(WARMUP, stamp_ns)
        linear, angular, gripper = check_command(*action_to_twist(action), max_linear=self.limits.linear,
                                                 max_angular=self.limits.angular)   # NonFiniteCommand: a fault
        self.gripper = gripper
        self.counts[POLICY] += 1
        return Command(linear, angular, gripper, POLICY, stamp_ns)

    def prepare(self) -> None:
        """Between frames, once the command is out: the next act's work that does not need its frame
        (Policy.prepare). Nothing while disabled (the history is dropped then)."""
        if not (self.enabled and self.prepare_ahead) or self.policy.prefix is not None:
            return
        start = time.perf_counter()
        self.policy.prepare()
        self.prepare_ms.append((time.perf_counter() - start) * 1e3)

    def _hold(self, kind: str, stamp_ns: int) -> Command:
        self.counts[kind] += 1
        if kind in STOPS:
            self.stalled = True
        return Command(np.zeros(3), np.zeros(3), self.gripper, kind, stamp_ns)

    # --- reporting ----------------------------------------------------------------------------------------
    def statistics(self) -> Dict[str, float]:
        stats = {"enabled": float(self.enabled), "observations": float(self.seen),
                 **{f"{k}_commands": float(v) for k, v in self.counts.items()},
                 **{f"{k}_rejected": float(v) for k, v in self.guard.rejections.items()}}
        for name, times in (("tick", self.tick_ms), ("tick_cpu", self.tick_cpu_ms), ("prepare", self.prepare_ms)):
            ms = np.asarray(list(times), np.float64)   # list(): one atomic copy (a worker may append)
            stats.update({f"{name}_ms_median": float(np.median(ms)) if ms.size else float("nan"),
                          f"{name}_ms_p99": float(np.percentile(ms, 99)) if ms.size else float("nan"),
                          f"{name}_ms_max": float(ms.max()) if ms.size else float("nan")})
        return stats


class BackgroundActing:
    """:meth:`ControlLoop.act` on a worker thread, so that a fixed-rate command publisher never waits for the
    network: the publisher's tick only runs the watchdog and sends the newest finished command, and its period
    stays as steady as its timer whatever one inference takes.

    :meth:`submit` hands over the newest observation (an older one still waiting is dropped: acting on a frame
    that a newer one has replaced would only add latency); :meth:`take` returns the newest command finished
    since the last call with the monotonic time it was ready. :meth:`exclusive` runs a change of the loop's state
    (reset, enable) between two inferences and discards what was queued or computed before it, so a reset can
    never be followed by a command that the old history produced.
    """

    def __init__(self, loop: ControlLoop,
                 refresh: Optional[Callable[[Observation], Observation]] = None) -> None:
        """``refresh`` (optional) updates an observation in the worker just before the network acts on it, e.g.
        with the robot's newest state (the frame is older by then)."""
        self.loop = loop
        self.refresh = refresh
        self._condition = threading.Condition()
        self._act_lock = threading.Lock()     # held for one inference; the queue lock never is
        self._pending: Optional[Tuple[int, int, Observation]] = None   # (generation, stamp, observation)
        self._ready: Optional[Tuple[Command, float]] = None
        self._generation = 0
        self._closed = False
        self.dropped = 0                      # observations replaced before the worker took them
        self.fault: Optional[NonFiniteCommand] = None   # the policy produced a non-finite command: stop for good
        self._thread = threading.Thread(target=self._run, name="policy-act", daemon=True)
        self._thread.start()

    @property
    def native_id(self) -> int:
        """The worker thread's kernel id (for its scheduling policy)."""
        return self._thread.native_id

    def submit(self, observation: Observation, stamp_ns: int) -> None:
        with self._condition:
            if self._pending is not None:
                self.dropped += 1
            self._pending = (self._generation, stamp_ns, observation)
            self._condition.notify()

    def take(self) -> Optional[Tuple[Command, float]]:
        with self._condition:
            ready, self._ready = self._ready, None
        return ready

    @contextmanager
    def exclusive(self) -> Iterator[ControlLoop]:
        with self._condition:   # first, so the worker cannot start on a frame queued before this change
            self._generation += 1
            self._pending, self._ready = None, None
        with self._act_lock:    # then wait for the inference in flight (its command is dropped: old generation)
            yield self.loop

    def close(self, timeout_s: float = 5.0) -> None:
        with self._condition:
            self._closed = True
            self._condition.notify()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._condition:
                while self._pending is None and not self._closed:
                    self._condition.wait()
                if self._closed:
                    return
                (generation, stamp_ns, observation), self._pending = self._pending, None
            with self._act_lock:
                if generation != self._generation or not self.loop.enabled:
                    continue   # queued before a reset, or the gate closed meanwhile
                try:
                    if self.refresh is not None:
                        observation = self.refresh(observation)
                    command = self.loop.act(observation, stamp_ns)
                except NonFiniteCommand as error:
                    self.fault = error   # the publisher stops the arm and the node
                    return
                except Exception as error:  # noqa: BLE001 - one bad observation must not end the worker
                    # ... but the arm must not go on with the previous command: the frames are invalid until the
                    # next one the policy can act on
                    self.loop.guard.reject(self.loop.observation_stream, f"the policy could not act on the frame "
                                           f"({type(error).__name__}: {error})")
                    continue
                if command is not None:
                    with self._condition:
                        if generation == self._generation:
                            self._ready = (command, time.monotonic())
                try:   # the command is out: the next frame's work that does not need the frame, until it comes
                    self.loop.prepare()
                except Exception as error:  # noqa: BLE001 - act does it itself then
                    LOG.error("policy: preparing the next step: %s: %s", type(error).__name__, error)


class PhaseLock:
    """Keeps a fixed-rate tick ``margin_s`` after the moment the ``quantile`` share of commands is ready, by
    slewing the period by at most ``slew_s`` per tick: the phase follows the camera (latency) while no period ever
    differs from nominal by more than the slew (jitter). A one-shot re-phase would do the first and break the second.
    ``quantile`` 0.5 locks to the typical command (a slower one misses its tick and waits a whole period more);
    0.99 to nearly the slowest (every command a near-constant delay after its frame).

    Per tick, :meth:`observe` takes how long the command it publishes waited (tick time − ready time; wrapped to
    ±half a period, so a command that just missed a tick moves the tick later, not a period earlier), and
    :meth:`next_period` returns the period to the next tick. The window holds enough ticks to see the quantile
    (``2 / (1 − quantile)``, at least 10); the lock moves from 10 observations on.
    """

    MIN_OBSERVATIONS = 10

    def __init__(self, period_s: float, margin_s: float, slew_s: float = 0.001, quantile: float = 0.5,
                 window: Optional[int] = None, gain: float = 0.5) -> None:
        if window is None and 0 < quantile < 1:   # (a bad quantile is refused below, with the rest)
            window = max(self.MIN_OBSERVATIONS, int(np.ceil(2.0 / (1.0 - quantile))))
        valid = (period_s > 0 and 0 <= margin_s < period_s and 0 <= slew_s < period_s and 0 < quantile < 1
                 and window is not None and window > 0 and 0 < gain <= 1)
        if not valid:
            raise ValueError(f"phase lock: period {period_s} s, margin {margin_s} s, slew {slew_s} s, quantile "
                             f"{quantile}, window {window}, gain {gain}: expected period > 0, margin and slew in "
                             f"[0, period), quantile in (0, 1), window > 0, gain in (0, 1]")
        self.period_s, self.margin_s, self.slew_s, self.gain = period_s, margin_s, slew_s, gain
        self.quantile = quantile
        self.errors: Deque[float] = deque(maxlen=window)   # s the tick came after (ready + margin); kept current

    def observe(self, wait_s: float) -> None:
        error = wait_s - self.margin_s
        self.errors.append((error + self.period_s / 2) % self.period_s - self.period_s / 2)

    @property
    def error_s(self) -> float:
        """The phase error now: the ``1 − quantile`` quantile of the recent errors, so that ``quantile`` of the
        commands come out at least the margin before the tick (0 before any observation)."""
        return float(np.quantile(self.errors, 1.0 - self.quantile)) if self.errors else 0.0

    def next_period(self) -> float:
        if len(self.errors) < min(self.MIN_OBSERVATIONS, self.errors.maxlen):
            return self.period_s
        shift = float(np.clip(self.gain * self.error_s, -self.slew_s, self.slew_s))
        # The next tick comes ``shift`` earlier: the errors already seen shrink by as much, so the quantile stays
        # current instead of pushing the same error again (overshoot).
        for i in range(len(self.errors)):
            self.errors[i] -= shift
        return self.period_s - shift
