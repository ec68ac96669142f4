"""``oracle``: the simulator's own masks, for ablations and for measuring the other backends. Never a default."""

from __future__ import annotations

from collections import OrderedDict
from typing import Optional

import numpy as np

from groot_perception.vos.protocol import VosNotPrimedError, check_reset_inputs

#: Truth masks kept waiting for their frame (bounded: old ones are dropped).
MAX_PENDING = 16


class OracleVos:
    name = "oracle"

    def __init__(self) -> None:
        self._pending: "OrderedDict[int, np.ndarray]" = OrderedDict()
        self._primed = False

    def feed(self, stamp_ns: int, mask: np.ndarray) -> None:
        """The simulator's mask for the frame stamped ``stamp_ns`` (from ``/sim/masks``)."""
        self._pending[int(stamp_ns)] = mask
        while len(self._pending) > MAX_PENDING:
            self._pending.popitem(last=False)

    def has_mask(self, stamp_ns: int) -> bool:
        return int(stamp_ns) in self._pending

    def reset(self, frame, depth_m, mask, *, intrinsics=None) -> None:
        # Pending masks are kept: they are keyed by frame stamp, and the new episode's first mask may already
        # have arrived when its frame triggers this reset.
        check_reset_inputs(frame, depth_m, mask)
        self._primed = True

    def step(self, frame, depth_m, *, stamp_ns: Optional[int] = None) -> np.ndarray:
        if not self._primed:
            raise VosNotPrimedError("oracle VOS: reset() with the annotation first")
        if stamp_ns is None or stamp_ns not in self._pending:
            raise LookupError(f"oracle VOS: no simulator mask for stamp {stamp_ns}")
        return self._pending.pop(stamp_ns)
