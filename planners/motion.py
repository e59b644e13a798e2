"""Motion validators with a per-joint step bound: exact, optionally ordered by the network."""
from __future__ import annotations

import numpy as np

from armfilter.exact import ExactChecker
from armfilter.paths import DENSE_STEP, segment_states
from armfilter.prefilter import Prefilter

from .ompl_compat import MotionValidator, read_state, set_last_valid


class StepMotionValidator(MotionValidator):
    """A motion is valid when every state armfilter.paths.segment_states puts on it (no joint
    moving more than max_step between neighbours, the end included) passes the exact check;
    the start is taken as valid, as OMPL's own validator does. A path made of such motions
    passes armfilter.paths.check_path with the same step, state for state.
    """

    def __init__(self, si, checker: ExactChecker, max_step: float = DENSE_STEP):
        super().__init__(si)
        self.checker, self.max_step, self._dof = checker, max_step, checker.robot.dof
        self.motions = 0

    def _states(self, s1, s2) -> np.ndarray:
        self.motions += 1
        return segment_states(read_state(s1, self._dof), read_state(s2, self._dof), self.max_step)

    def check_states(self, states: np.ndarray) -> bool:
        return all(self.checker.state_is_valid(s) for s in states.tolist())

    def checkMotion(self, s1, s2, last_valid=None) -> bool:
        states = self._states(s1, s2)
        if last_valid is None:
            return self.check_states(states)
        # The (state, fraction) form: scan in order and report the last valid state.
        previous = read_state(s1, self._dof)
        for k, s in enumerate(states.tolist()):
            if not self.checker.state_is_valid(s):
                set_last_valid(last_valid, previous, k / len(states))
                return False
            previous = s
        return True


class PrefilterMotionValidator(StepMotionValidator):
    """The same states and the same answer as StepMotionValidator, checked in order of
    decreasing predicted depth, so a colliding motion usually fails on its first exact check.
    Motions with fewer than `min_states` states are checked in order (the batch would cost more).
    """

    def __init__(self, si, checker: ExactChecker, prefilter: Prefilter, max_step: float = DENSE_STEP,
                 min_states: int = 8):
        super().__init__(si, checker, max_step)
        self.prefilter, self.min_states = prefilter, min_states

    def check_states(self, states: np.ndarray) -> bool:
        if len(states) >= self.min_states:
            states = states[np.argsort(-self.prefilter.predict(states).max(axis=1), kind="stable")]
        return super().check_states(states)
