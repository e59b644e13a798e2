"""armfilter: a learned per-link collision-depth pre-filter for OMPL motion planning."""
from .robot import Body, InvalidStateError, Robot, UnknownRobotError

__version__ = "0.1.0"
__all__ = ["Body", "InvalidStateError", "Robot", "UnknownRobotError", "__version__"]
