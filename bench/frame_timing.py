"""Shared by the reader benchmarks: best-of-N timing of a full pass over a frame source."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable


def time_frames(open_frames: Callable[[], Iterable], repeat: int) -> tuple[float, int, int]:
    """(best seconds, frames, points) over `repeat` full passes of `open_frames()` (LidarFrames)."""
    best, frames, points = float("inf"), 0, 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        frames = points = 0
        for f in open_frames():
            frames += 1
            points += f.range_mm.size
        best = min(best, time.perf_counter() - t0)
    return best, frames, points
