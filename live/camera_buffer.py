"""The newest frames of a live camera, kept by a thread of their own: what the map builder pairs LiDAR frames with.

A recording gives the builder every camera stamp up front and images by index; a live camera gives a stream. The
buffer reads the stream and keeps the last `keep` frames (a second or two at the camera's rate: a LiDAR frame is
paired with an image within `fusion.max_time_gap_ms` of it, so older ones are never asked for), so memory stays
bounded however long the loop runs. `snapshot()` is what the builder sees at one moment.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable, Iterator

import numpy as np

from limrsf.errors import LimrsfError
from limrsf.frames import CameraFrame


class CameraBuffer:
    """`frames()` read in a thread; the last `keep` frames' mid-exposure stamps (camera clock, ns) and images."""

    def __init__(self, frames: Callable[[], Iterator[CameraFrame]], keep: int) -> None:
        self._frames = frames
        self._kept: collections.deque[CameraFrame] = collections.deque(maxlen=max(int(keep), 1))
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="limrsf-live-camera", daemon=True)
        self.frames_in = 0
        self.error: LimrsfError | None = None  # why the stream ended (the camera went silent), if it did

    def start(self) -> CameraBuffer:
        self._thread.start()
        return self

    def join(self, timeout_s: float = 10.0) -> None:
        self._thread.join(timeout_s)

    def snapshot(self) -> tuple[np.ndarray, Callable[[int], np.ndarray], Callable[[int], str]]:
        """(mid-exposure stamps (K,) int64, image of k, name of k) of the frames kept now, oldest first."""
        with self._lock:
            kept = list(self._kept)
        mids = np.array([f.mid_exposure_ns for f in kept], np.int64)
        return mids, (lambda k: kept[k].image), (lambda k: f"live camera frame {kept[k].index}")

    def _run(self) -> None:
        try:
            for f in self._frames():
                with self._lock:
                    self._kept.append(f)
                self.frames_in += 1
        except LimrsfError as exc:
            self.error = exc
