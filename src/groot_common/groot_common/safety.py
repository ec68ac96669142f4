"""The one safety rule of every command path (docs/safety.md), without ROS.

A consumer that turns input streams into arm motion (``policy_node``, ``arm_adapter_node``, the stand-in) keeps a
:class:`StreamGuard` over the streams it acts on. The arm may move only while every one of them is

- **present**: a valid message has arrived since the last reset;
- **fresh by receive time**: the newest valid message arrived at most ``stale_after_s`` ago on the consumer's own
  monotonic clock. Header stamps do not decide freshness: a sender whose clock runs ahead (or an hour-ahead burst)
  cannot keep the arm moving after its messages stop;
- **valid**: the newest message passed its checks (finite, in the workspace, the expected joints, a header stamp
  not more than ``future_tolerance_s`` ahead of the receiver's clock). A rejected message invalidates its stream
  until the next valid one, so the arm stops at once, not when the last good message goes stale.

Anything else gives a zero twist at once, with a reason naming the stream and what was wrong (the consumer logs it,
throttled); the arm moves again by itself when every stream is valid and fresh. The outputs are checked too
(:func:`check_command`): a non-finite command is a fault that never reaches the arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

#: A header stamp further ahead of the receiver's clock than this is refused (camera and robot PCs are expected to
#: be synchronized to a few ms by PTP/chrony; 100 ms leaves room for a loaded machine).
FUTURE_TOLERANCE_S = 0.1


#: What a violation is: nothing valid received yet, the newest message too old, or the newest message refused.
MISSING, STALE, INVALID = "missing", "stale", "invalid"


@dataclass(frozen=True)
class Violation:
    stream: str
    kind: str        # MISSING, STALE or INVALID
    reason: str      # names the input and what was wrong

    def __str__(self) -> str:
        return self.reason


class StreamGuard:
    """Presence, freshness (by receive time) and validity of named input streams."""

    def __init__(self, streams: Sequence[str], stale_after_s: Union[float, Mapping[str, float]],
                 future_tolerance_s: float = FUTURE_TOLERANCE_S) -> None:
        """``stale_after_s``: one limit for every stream, or one per stream."""
        limits = (dict(stale_after_s) if isinstance(stale_after_s, Mapping)
                  else {s: stale_after_s for s in streams})
        if not streams or set(limits) != set(streams) or min(limits.values()) <= 0 or future_tolerance_s < 0:
            raise ValueError(f"stream guard over {list(streams)}: expected streams, stale limits > 0 for each (got "
                             f"{stale_after_s}) and future_tolerance_s ≥ 0 (got {future_tolerance_s})")
        self.streams: Tuple[str, ...] = tuple(streams)
        self.limits: Dict[str, float] = {s: float(v) for s, v in limits.items()}
        self.future_tolerance_s = float(future_tolerance_s)
        self._received: Dict[str, float] = {}       # stream → receive time of its newest valid message
        self._rejected: Dict[str, str] = {}         # stream → why its newest message was refused
        self.rejections: Dict[str, int] = {s: 0 for s in self.streams}

    def forget(self, stream: str) -> None:
        """As if nothing of ``stream`` had arrived (an enable gate opening must not act on a command from before)."""
        self._check_name(stream)
        self._received.pop(stream, None)
        self._rejected.pop(stream, None)

    def stamp_problem(self, stamp_ns: int, clock_ns: int) -> Optional[str]:
        """Why a header stamp cannot be taken (too far in the future of the receiver's clock), else None."""
        ahead_s = (int(stamp_ns) - int(clock_ns)) * 1e-9
        if ahead_s > self.future_tolerance_s:
            return (f"header stamp {ahead_s * 1e3:.0f} ms ahead of this clock (tolerance "
                    f"{self.future_tolerance_s * 1e3:.0f} ms): the sender's clock is not synchronized")
        return None

    def accept(self, stream: str, received_s: float) -> None:
        """A valid message of ``stream`` arrived at ``received_s`` (the consumer's monotonic clock)."""
        self._check_name(stream)
        self._received[stream] = float(received_s)
        self._rejected.pop(stream, None)

    def reject(self, stream: str, reason: str) -> None:
        """The newest message of ``stream`` was refused (``reason`` names the input and what was wrong): the stream
        is invalid until its next valid message."""
        self._check_name(stream)
        self._rejected[stream] = reason
        self.rejections[stream] += 1

    def violation(self, now_s: float, *, fresh: bool = True) -> Optional[Violation]:
        """The first reason the arm must stand still now, or None when it may move. ``fresh=False`` leaves out the
        freshness check (a lockstep simulation, whose time stands still between steps)."""
        for stream in self.streams:
            if stream in self._rejected:
                return Violation(stream, INVALID, self._rejected[stream])
            received = self._received.get(stream)
            if received is None:
                return Violation(stream, MISSING, f"{stream}: nothing received yet")
            age, limit = now_s - received, self.limits[stream]
            if fresh and age > limit:
                return Violation(stream, STALE, f"{stream}: newest message {age * 1e3:.0f} ms old by receive time "
                                                f"(limit {limit * 1e3:.0f} ms)")
        return None

    def age_s(self, stream: str, now_s: float) -> float:
        """Seconds since the newest valid message of ``stream`` (inf when none)."""
        received = self._received.get(stream)
        return math.inf if received is None else now_s - received

    def _check_name(self, stream: str) -> None:
        if stream not in self.rejections:
            raise KeyError(f"stream {stream!r}: expected one of {', '.join(self.streams)}")


def finite_problem(values, what: str) -> Optional[str]:
    """Why ``values`` cannot be used (NaN or inf in them), else None."""
    array = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        bad = int(np.count_nonzero(~np.isfinite(array)))
        return f"{what}: {bad} non-finite value{'s' if bad != 1 else ''} of {array.size}"
    return None


def bounds_problem(points, minimum: Sequence[float], maximum: Sequence[float], margin_m: float,
                   what: str) -> Optional[str]:
    """Why (N, 3) ``points`` cannot be used (outside the box widened by ``margin_m``), else None."""
    xyz = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    low, high = np.asarray(minimum, float) - margin_m, np.asarray(maximum, float) + margin_m
    outside = np.any((xyz < low) | (xyz > high), axis=1)
    if np.any(outside):
        worst = xyz[outside][np.argmax(np.max(np.maximum(low - xyz[outside], xyz[outside] - high), axis=1))]
        return (f"{what}: {int(outside.sum())} of {len(xyz)} points outside the workspace "
                f"{np.round(low, 3).tolist()} .. {np.round(high, 3).tolist()} m (e.g. {np.round(worst, 3).tolist()})")
    return None


class NonFiniteCommand(RuntimeError):
    """The policy produced a NaN or inf command: a fault (a corrupt checkpoint, a broken network), never sent."""


def check_command(linear, angular, gripper: float, *, max_linear: float, max_angular: float
                  ) -> Tuple[np.ndarray, np.ndarray, float]:
    """The command as it may go out: every component finite (else :class:`NonFiniteCommand`), velocities clipped
    per axis to the limits and the gripper to −1 … 1."""
    problem = finite_problem(np.concatenate([np.ravel(linear), np.ravel(angular), [gripper]]), "command")
    if problem:
        raise NonFiniteCommand(f"{problem} (linear {np.ravel(linear).tolist()}, angular "
                               f"{np.ravel(angular).tolist()}, gripper {gripper})")
    return (np.clip(np.asarray(linear, float), -max_linear, max_linear),
            np.clip(np.asarray(angular, float), -max_angular, max_angular), float(np.clip(gripper, -1.0, 1.0)))
