"""Where a search's time goes: seconds and calls in armfilter's OMPL callbacks, by kind."""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

KINDS = ("motions", "states", "samples")
"""Motion checks (MotionValidator.checkMotion), state checks (StateValidityChecker.isValid) and
samples drawn (StateSampler.sample*)."""


@dataclass
class SearchClock:
    """Shared by a setup's validators and samplers (make_setup); what OMPL spends outside them
    is the planner's own work and the Python glue."""

    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(KINDS, 0.0))
    calls: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))

    def snapshot(self) -> tuple[dict[str, float], dict[str, int]]:
        return dict(self.seconds), dict(self.calls)


def timed(kind: str):
    """Method decorator: the call's wall time and count go to `self.clock` under `kind`."""
    def wrap(method):
        @functools.wraps(method)
        def run(self, *args):
            start = time.perf_counter()
            try:
                return method(self, *args)
            finally:
                self.clock.seconds[kind] += time.perf_counter() - start
                self.clock.calls[kind] += 1
        return run
    return wrap
