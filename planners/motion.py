"""Motion validators: exact at a per-joint step, exact and certified (continuous), or predicted by the network."""
from __future__ import annotations

import numpy as np

from armfilter.exact import ExactChecker
from armfilter.exact.paths import interpolated_states, segment_states
from armfilter.network import Prefilter

from .clock import SearchClock, timed
from .ompl_compat import MotionValidator, read_state, set_last_valid
from .sampler import Switch


class StepMotionValidator(MotionValidator):
    """A motion is valid when every state put on it passes the exact check, all of them in one
    call (ExactChecker.motion_collides or first_collision: box and hull bounds clear most states
    at once; the end first, then coarse to fine). The states: with max_step, those
    armfilter.exact.paths.segment_states puts on it (no joint moving more than max_step between
    neighbours, the end included; with armfilter.exact.paths.DENSE_STEP a path made of such motions
    passes check_path state for state); without, the very states OMPL's DiscreteMotionValidator
    checks (the end and i / n of the way for the space's validSegmentCount n), so the answers,
    and the search, are OMPL's own. The start is taken as valid, as OMPL does.
    """

    def __init__(self, si, checker: ExactChecker, max_step: float | None = None, clock: SearchClock | None = None):
        super().__init__(si)
        self.checker, self.max_step, self._dof = checker, max_step, checker.robot.dof
        self.clock = clock or SearchClock()
        self._space = si.getStateSpace()
        self.motions = 0

    def _ends(self, s1, s2) -> tuple[np.ndarray, np.ndarray]:
        self.motions += 1
        return np.array(read_state(s1, self._dof)), np.array(read_state(s2, self._dof))

    def _segments(self, s1, s2) -> int:
        """How many segments OMPL's DiscreteMotionValidator splits the motion into."""
        return max(int(self._space.validSegmentCount(s1, s2)), 1)

    def _states(self, s1, s2) -> np.ndarray:
        a, b = self._ends(s1, s2)
        if self.max_step is not None:
            return segment_states(a, b, self.max_step)
        return interpolated_states(a, b, self._segments(s1, s2))

    @timed("motions")
    def checkMotion(self, s1, s2, last_valid=None) -> bool:
        return self.answer(s1, s2, last_valid)

    def answer(self, s1, s2, last_valid=None) -> bool:
        """checkMotion's answer, not timed (for a validator that delegates to this one)."""
        if last_valid is None and self.max_step is None:  # OMPL's states, made and checked in one call
            return not self.checker.motion_collides(*self._ends(s1, s2), self._segments(s1, s2))
        states = self._states(s1, s2)
        if last_valid is None:
            return self.checker.first_collision(states, check_limits=False) < 0
        # The (state, fraction) form: the last valid state before the first invalid one.
        valid = self.checker.is_valid(states, check_limits=False)
        if valid.all():
            return True
        k = int(np.argmin(valid))
        set_last_valid(last_valid, states[k - 1].tolist() if k else read_state(s1, self._dof), k / len(states))
        return False


class CertifiedMotionValidator(MotionValidator):
    """A motion is valid when ExactChecker.certify_motion certifies that no state on it, not
    only sampled ones, penetrates anything. The (state, fraction) form reports the end of the
    longest certified stretch from the start."""

    def __init__(self, si, checker: ExactChecker, clock: SearchClock | None = None):
        super().__init__(si)
        self.checker, self._dof = checker, checker.robot.dof
        self.clock = clock or SearchClock()
        self.motions = 0

    @timed("motions")
    def checkMotion(self, s1, s2, last_valid=None) -> bool:
        self.motions += 1
        a, b = read_state(s1, self._dof), read_state(s2, self._dof)
        if last_valid is None:
            return self.checker.certify_motion(a, b).valid
        fraction = self.checker.certified_fraction(a, b)
        if fraction >= 1.0:
            return True
        a = np.asarray(a)
        set_last_valid(last_valid, (a + fraction * (np.asarray(b) - a)).tolist(), fraction)
        return False


class NetworkMotionValidator(MotionValidator):
    """The lazy search's motion check: the states segment_states puts on the motion (no joint
    moving more than max_step between neighbours) are predicted in one batch; those with a
    predicted depth above `threshold` are checked exactly, most deeply predicted first, and
    the motion is invalid only if one of them is confirmed in collision. A false alarm costs
    one exact check, never a blocked motion; a missed collision is left to `plan`'s exact gate
    (not exact: `plan` verifies and repairs what it returns). While `switch` is off, motions are
    checked exactly instead, by `exact` (a StepMotionValidator at OMPL's states): the network
    modes' first phase, with no change of OMPL's validator (which would make OMPL set the space
    up again and draw its sanity checks' samples from the setup's seeded sampler)."""

    def __init__(self, si, prefilter: Prefilter, checker: ExactChecker, max_step: float, threshold: float,
                 clock: SearchClock | None = None, switch: Switch | None = None):
        super().__init__(si)
        self.prefilter, self.checker, self.max_step, self.threshold = prefilter, checker, max_step, threshold
        self.clock = clock or SearchClock()
        self.switch = switch or Switch()
        self.exact = StepMotionValidator(si, checker, clock=self.clock)
        self._dof = prefilter.robot.dof
        self.motions = 0
        self.confirmations = 0
        """Exact checks of states the network flagged."""
        self.false_alarms = 0
        """Flagged states the exact check found free."""

    @timed("motions")
    def checkMotion(self, s1, s2, last_valid=None) -> bool:
        if not self.switch.on:
            return self.exact.answer(s1, s2, last_valid)
        self.motions += 1
        a = read_state(s1, self._dof)
        states = segment_states(a, read_state(s2, self._dof), self.max_step)
        depth = self.prefilter.predict(states).max(axis=1)
        flagged = np.flatnonzero(depth > self.threshold)
        if last_valid is None:  # any order finds the answer: deepest first finds a collision soonest
            flagged = flagged[np.argsort(-depth[flagged], kind="stable")]
        for k in flagged.tolist():
            self.confirmations += 1
            if not self.checker.state_is_valid(states[k].tolist()):
                if last_valid is not None:
                    set_last_valid(last_valid, states[k - 1].tolist() if k else a, k / len(states))
                return False
            self.false_alarms += 1
        return True
