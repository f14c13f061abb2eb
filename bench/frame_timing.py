"""Shared by the reader benchmarks: synthetic OS0-32 frames, and best-of-N timing of a full pass over a source."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from limrsf.drivers import ouster_geometry
from limrsf.frames import LidarFrame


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


def simulated_frames(meta, n: int, seed: int = 0, invalid_columns: int = 0) -> Iterator[LidarFrame]:
    """n staggered frames: random ranges (10 % no return), reflectivity, signal, near-IR, and a few invalid columns."""
    rng = np.random.default_rng(seed)
    h, w = meta.shape
    dt = 1e9 / meta.rate_hz / w
    for i in range(n):
        r = rng.integers(300, 120_000, (h, w), dtype=np.uint32)
        r[rng.random((h, w)) < 0.1] = 0
        valid = np.ones(w, bool)
        valid[rng.choice(w, invalid_columns, replace=False)] = False
        r[:, ~valid] = 0
        ts = (10**12 + (i * w + np.arange(w)) * dt).astype(np.int64)
        u16 = lambda hi: rng.integers(0, hi, (h, w)).astype(np.uint16)  # noqa: E731
        yield LidarFrame(i, ts, r, u16(256), u16(4000), u16(4000), valid, ouster_geometry.xyz(meta, r), {})
