"""The exact pybullet checker as an OMPL state validity checker."""
from __future__ import annotations

import numpy as np

from armfilter.exact import ExactChecker

from .clock import SearchClock, timed
from .ompl_compat import StateValidityChecker, read_state


class ExactValidityChecker(StateValidityChecker):
    """isValid: no body penetrates anything (armfilter's exact checker); clearance: the smallest
    per-body distance it reports (saturated at 0.01 m, the depth convention's free value).

    Works with any OMPL geometric planner through SimpleSetup.setStateValidityChecker.
    """

    def __init__(self, si, checker: ExactChecker, clock: SearchClock | None = None):
        super().__init__(si)
        self.checker = checker
        self._dof = checker.robot.dof
        self.clock = clock or SearchClock()

    @timed("states")
    def isValid(self, state) -> bool:
        return self.checker.state_is_valid(read_state(state, self._dof))

    def clearance(self, state) -> float:
        depths = self.checker.depths(np.array([read_state(state, self._dof)]), check_limits=False)
        return float(-depths.max())
