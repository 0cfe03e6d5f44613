"""A small progress bar on stderr for long headless work (``--quiet`` silences it)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, label: str, quiet: bool = False, stream=None):
        self.total = max(int(total), 1)
        self.label = label
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self._last = 0.0
        self._t0 = time.monotonic()

    def update(self, done: int) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        bar = "#" * int(frac * 30)
        self.stream.write(f"\r{self.label} [{bar:<30}] {done}/{self.total}")
        self.stream.flush()

    def close(self) -> None:
        if not self.quiet:
            self.update(self.total)
            self.stream.write(f"  ({time.monotonic() - self._t0:.1f} s)\n")
            self.stream.flush()
