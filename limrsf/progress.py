"""Progress lines on stderr for long work: redrawn in place on a terminal, a few plain lines otherwise."""

from __future__ import annotations

import sys
import time


class Progress:
    """`with Progress("lidar", total) as p: p.update()` prints `lidar  120/900  13% ...`."""

    def __init__(self, label: str, total: int, enabled: bool = True, stream=None) -> None:
        self.label, self.total, self.enabled = label, max(int(total), 0), enabled
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.monotonic()
        self._last = 0.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        interval = 0.2 if self._tty else 10.0
        if self.enabled and (now - self._last >= interval):
            self._last = now
            self._print(end="\r" if self._tty else "\n")

    def _print(self, end: str) -> None:
        pct = 100.0 * self.done / self.total if self.total else 100.0
        elapsed = time.monotonic() - self.t0
        self.stream.write(f"  {self.label:<22} {self.done:>6}/{self.total:<6} {pct:5.1f}%  {elapsed:6.1f} s{end}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._print(end="\n")
            self.enabled = False
