"""LiDAR frames handed from their reader to the loop through a bounded queue: back-pressure by dropping, counted.

A replay releases each frame when the sensor would have sent its last column: at `(t_end - t_end_first) / speed`
after the first one, on the monotonic clock. When the loop falls behind and the queue is full, the frame is dropped
and counted, never queued without bound (a live sensor cannot wait either).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from limrsf.errors import LimrsfError
from limrsf.frames import LidarFrame
from limrsf.fusion.deskew import frame_span_ns


@dataclass(frozen=True)
class Arrival:
    """One frame as the loop receives it: `stamp_ns` its newest return (sensor clock), `arrived_s` when it was
    released (time.monotonic), `arrived_ns` the same as wall time (time.time_ns, what clients compare with)."""

    index: int
    frame: LidarFrame
    stamp_ns: int
    arrived_s: float
    arrived_ns: int


class FrameFeed:
    """Reads `frames()` in a thread and releases them into a queue of `maxsize`; `speed` None: as fast as they come
    (a live sensor paces itself), else the replay speed (1.0: real time)."""

    def __init__(self, frames: Callable[[], Iterable[LidarFrame]], maxsize: int, speed: float | None = 1.0) -> None:
        if speed is not None and speed <= 0:
            raise ValueError(f"replay speed must be positive, got {speed}")
        self._frames, self.speed = frames, speed
        self._queue: queue.Queue[Arrival | None] = queue.Queue(maxsize=max(int(maxsize), 1))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="limrsf-live-feed", daemon=True)
        self.frames_in = 0  # released by the sensor (or its replay)
        self.dropped = 0  # released while the queue was full
        self.error: LimrsfError | None = None  # why the input ended early (a truncated recording), if it did
        self.ended = threading.Event()

    def start(self) -> FrameFeed:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout_s: float = 10.0) -> None:
        self._thread.join(timeout_s)

    @property
    def pending(self) -> int:
        return self._queue.qsize()

    def get(self, timeout_s: float) -> Arrival | None:
        """The next frame, or None when none came within `timeout_s` (see `finished`)."""
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    @property
    def finished(self) -> bool:
        """The input ended and every released frame was taken."""
        return self.ended.is_set() and self._queue.empty()

    def _run(self) -> None:
        t0 = s0 = None
        try:
            for k, frame in enumerate(self._frames()):
                if self._stop.is_set():
                    break
                stamp = frame_span_ns(frame)[1]
                if self.speed is not None:
                    if t0 is None:
                        t0, s0 = time.monotonic(), stamp
                    # Wait for the frame's sensor time; interruptible so that a stop is not held up by a gap.
                    if self._stop.wait(max(t0 + (stamp - s0) / 1e9 / self.speed - time.monotonic(), 0.0)):
                        break
                self.frames_in += 1
                try:
                    self._queue.put_nowait(Arrival(k, frame, stamp, time.monotonic(), time.time_ns()))
                except queue.Full:
                    self.dropped += 1
        except LimrsfError as exc:  # the frames before the damage were released: the loop keeps what it has
            self.error = exc
        finally:
            self.ended.set()
