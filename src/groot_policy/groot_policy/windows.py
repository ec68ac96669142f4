"""Training windows over demos: non-overlapping, with a random offset each epoch (docs/training.md).

The windowed definition (the authors' SequenceDataset, seq_len H, loss on every step of the window) gives the
target at step ``s + j`` of a window starting at ``s`` the context ``s .. s + j``. Overlapping windows (stride 1)
encode every frame H times per epoch. Here each epoch cuts every demo into consecutive windows of H starting at
a random offset in ``[-(H-1), 0]`` (steps before the demo are padding, loss-masked), so every frame is encoded
once per epoch and each target gets one of the contexts the windowed definition gives it — over epochs, all of
them equally often.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence

import numpy as np


@dataclass(frozen=True)
class Window:
    demo: int
    start: int      # first step (may be negative: padding before the demo)
    length: int     # H

    def steps(self) -> np.ndarray:
        return np.arange(self.start, self.start + self.length)


def epoch_windows(demo_lengths: Sequence[int], history: int, rng: np.random.Generator) -> List[Window]:
    """Non-overlapping windows covering every step of every demo exactly once, shuffled."""
    windows = []
    for demo, length in enumerate(demo_lengths):
        start = -int(rng.integers(0, history))
        while start < length:
            windows.append(Window(demo, start, history))
            start += history
    order = rng.permutation(len(windows))
    return [windows[i] for i in order]


def overlapping_windows(demo_lengths: Sequence[int], history: int) -> List[Window]:
    """The straightforward windowed definition: a window starting at every step (stride 1) that overlaps the
    demo, padded before its start and after its end — each frame is encoded ``history`` times per epoch."""
    return [Window(d, s, history) for d, length in enumerate(demo_lengths) for s in range(-history + 1, length)]


def gather(array: np.ndarray, window: Window) -> np.ndarray:
    """``array[steps]`` for a window, padding (negative or past-the-end steps) filled with the nearest valid step."""
    steps = np.clip(window.steps(), 0, len(array) - 1)
    return array[steps]


def valid_mask(window: Window, length: int) -> np.ndarray:
    steps = window.steps()
    return ((steps >= 0) & (steps < length)).astype(np.float32)
