"""A one-line progress bar on stderr: done/total, rate, ETA."""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, unit: str = "states", label: str = "", stream=None):
        """stream: default the process's stderr at the time of the call (not of the import:
        a replaced sys.stderr, as a test's capture, is followed)."""
        self.total, self.unit, self.label = total, unit, label
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.start = time.perf_counter()
        self._last = 0.0

    def update(self, amount: int, force: bool = False) -> None:
        self.done += amount
        now = time.perf_counter()
        if not force and now - self._last < 0.5 and self.done < self.total:
            return
        self._last = now
        elapsed = max(now - self.start, 1e-9)
        rate = self.done / elapsed
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * 30)
        self.stream.write(f"\r{self.label}[{bar:<30}] {self.done}/{self.total} {self.unit} "
                          f"{rate:,.0f} {self.unit}/s ETA {_clock(eta)}   ")
        self.stream.flush()

    def close(self) -> float:
        """Finish the line; the elapsed seconds."""
        self.update(0, force=True)
        self.stream.write("\n")
        return time.perf_counter() - self.start


def _clock(seconds: float) -> str:
    if seconds == float("inf"):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}"
