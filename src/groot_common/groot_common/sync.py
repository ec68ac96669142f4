"""Approximate-time stamp matching of several message streams (replaces ``message_filters``, docs/architecture.md).

The synchronizer knows nothing of ROS: it is fed ``(stream, stamp_ns, message)`` from live callbacks or from
a bag reader and calls ``on_match`` with one message per stream. A set is emitted as soon as every stream
holds a message within ``slop`` of the newest arrival (the closest one per stream is taken) and the whole set
spans at most ``slop``; it never pairs across the slop. Each stream keeps at most ``queue_size`` messages,
and a message older than the last one matched on its stream (out of order or stale) is dropped and counted.

Given the receiver's ``clock``, a message stamped more than ``future_tolerance_s`` ahead of it is dropped before it
enters (counted): one frame from a clock far ahead must not make every later, correctly stamped frame look out of
order. A stamp more than ``jump_back_s`` older than the newest of its stream is a restarted source (a camera driver
restarted, a clock stepped back): the synchronizer starts over from it (counted) instead of dropping the stream
for as long as the jump. Every drop and restart is reported to ``on_drop(kind, stream, stamp_ns)`` (nodes log it,
throttled); :class:`SyncStats` counts them for ``/diagnostics``.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Deque, List, Optional, Sequence, Tuple, Union

from groot_common.messages import stamp_to_ns


@dataclass
class SyncStats:
    matched: int = 0
    dropped_overflow: int = 0       # pushed out of a full queue
    dropped_out_of_order: int = 0   # stamp not newer than the newest queued or matched on its stream
    dropped_unmatched: int = 0      # passed over when a newer set was matched
    dropped_future: int = 0         # stamped further ahead of the receiver's clock than the tolerance
    restarts: int = 0               # a stream's stamps jumped back: started over

    def as_dict(self):
        return dict(self.__dict__)


OUT_OF_ORDER, FUTURE, RESTART = "out of order", "future", "restart"


class StampSynchronizer:
    def __init__(self, streams: Union[int, Sequence[str]], slop: float, queue_size: int = 4,
                 on_match: Optional[Callable[..., None]] = None, *, clock: Optional[Callable[[], int]] = None,
                 future_tolerance_s: float = 0.1, jump_back_s: float = 1.0,
                 on_drop: Optional[Callable[[str, str, int], None]] = None) -> None:
        self.names: List[str] = ([str(i) for i in range(streams)] if isinstance(streams, int)
                                 else [str(s) for s in streams])
        if len(self.names) < 2:
            raise ValueError(f"synchronizer: expected at least 2 streams, got {len(self.names)}")
        if not slop >= 0:
            raise ValueError(f"synchronizer slop: expected a non-negative number of seconds, got {slop}")
        if int(queue_size) < 1:
            raise ValueError(f"synchronizer queue_size: expected >= 1, got {queue_size}")
        self.slop_ns = int(round(slop * 1e9))
        self.queue_size = int(queue_size)
        self.on_match = on_match
        self.clock = clock
        self.future_tolerance_ns = int(round(future_tolerance_s * 1e9))
        self.jump_back_ns = int(round(jump_back_s * 1e9))
        self.on_drop = on_drop
        self.stats = SyncStats()
        self._queues: List[Deque[Tuple[int, Any]]] = [deque() for _ in self.names]
        self._last_matched = [-1] * len(self.names)
        self._lock = threading.Lock()

    def _index(self, stream: Union[int, str]) -> int:
        if isinstance(stream, int):
            if not 0 <= stream < len(self.names):
                raise ValueError(f"synchronizer: stream {stream} out of range 0..{len(self.names) - 1}")
            return stream
        try:
            return self.names.index(stream)
        except ValueError:
            raise ValueError(f"synchronizer: unknown stream {stream!r}, expected one of {self.names}") from None

    def queued(self, stream: Union[int, str]) -> int:
        return len(self._queues[self._index(stream)])

    def add(self, stream: Union[int, str], stamp_ns: int, message: Any) -> Optional[Tuple[Any, ...]]:
        """Feed one message; returns the matched set (also passed to ``on_match``) or ``None``."""
        i = self._index(stream)
        stamp_ns = int(stamp_ns)
        dropped, matched = None, None
        with self._lock:
            queue = self._queues[i]
            newest = queue[-1][0] if queue else self._last_matched[i]
            if self.clock is not None and stamp_ns - self.clock() > self.future_tolerance_ns:
                self.stats.dropped_future += 1
                dropped = FUTURE
            elif 0 <= stamp_ns < newest - self.jump_back_ns:
                self._clear()   # reported, and the message is kept: the stream starts over from it
                self.stats.restarts += 1
                dropped = RESTART
            elif stamp_ns <= newest:
                self.stats.dropped_out_of_order += 1
                dropped = OUT_OF_ORDER
            if dropped in (None, RESTART):
                queue.append((stamp_ns, message))
                if len(queue) > self.queue_size:
                    queue.popleft()
                    self.stats.dropped_overflow += 1
                matched = self._match(i, stamp_ns)
        if dropped is not None and self.on_drop is not None:
            self.on_drop(dropped, self.names[i], stamp_ns)
        if matched is not None and self.on_match is not None:
            self.on_match(*matched)
        return matched

    def _match(self, pivot: int, pivot_stamp: int) -> Optional[Tuple[Any, ...]]:
        chosen: List[Tuple[int, Any]] = []
        for j, queue in enumerate(self._queues):
            if j == pivot:
                chosen.append(queue[-1])
                continue
            if not queue:
                return None
            chosen.append(min(queue, key=lambda item: abs(item[0] - pivot_stamp)))
        stamps = [stamp for stamp, _ in chosen]
        if max(stamps) - min(stamps) > self.slop_ns:
            return None
        for j, queue in enumerate(self._queues):
            while queue and queue[0][0] <= stamps[j]:
                stamp, _ = queue.popleft()
                if stamp != stamps[j]:
                    self.stats.dropped_unmatched += 1
            self._last_matched[j] = stamps[j]
        self.stats.matched += 1
        return tuple(message for _, message in chosen)

    def reset(self) -> None:
        with self._lock:
            self._clear()

    def _clear(self) -> None:
        for queue in self._queues:
            queue.clear()
        self._last_matched = [-1] * len(self.names)

    def header_callback(self, stream: Union[int, str]) -> Callable[[Any], None]:
        """A subscription callback that feeds messages with a ``header.stamp`` into ``stream``."""
        index = self._index(stream)
        return lambda msg: self.add(index, stamp_to_ns(msg.header.stamp), msg)
