"""A one-line progress bar on stderr: done/total, rate, ETA. On a terminal it redraws one line
(carriage returns); written to a file or a pipe (a log, CI) it writes whole lines, at most one
every LOG_INTERVAL seconds, so a log holds no carriage returns."""
from __future__ import annotations

import sys
import time

LOG_INTERVAL = 10.0
"""Seconds between progress lines where the stream is not a terminal."""


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def progress(text: str, stream=None) -> None:
    """One progress message: redrawn in place on a terminal, a line of its own elsewhere."""
    stream = stream if stream is not None else sys.stderr
    stream.write(f"\r{text}" if _is_terminal(stream) else f"{text}\n")
    stream.flush()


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
        tty = _is_terminal(self.stream)
        if not force and now - self._last < (0.5 if tty else LOG_INTERVAL) and self.done < self.total:
            return
        self._last = now
        elapsed = max(now - self.start, 1e-9)
        rate = self.done / elapsed
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * 30)
        line = (f"{self.label}[{bar:<30}] {self.done}/{self.total} {self.unit} {rate:,.0f} {self.unit}/s "
                f"ETA {_clock(eta)}")
        self.stream.write(f"\r{line}   " if tty else f"{line}\n")
        self.stream.flush()

    def close(self) -> float:
        """Finish the line; the elapsed seconds."""
        self.update(0, force=True)
        if _is_terminal(self.stream):
            self.stream.write("\n")
        return time.perf_counter() - self.start


def _clock(seconds: float) -> str:
    if seconds == float("inf"):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}"
