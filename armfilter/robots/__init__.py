"""Robots: the model (joints, collision bodies, batched FK, identity), the URDF parser that builds
it, and the built-in Panda, KUKA iiwa and xArm7 (registered when this package is imported)."""
from armfilter.robots import builtin  # noqa: F401  (registers the built-in robots with Robot.load)
from armfilter.robots.model import Body, InvalidStateError, Robot, UnknownRobotError
from armfilter.robots.spec import RobotSpec
from armfilter.robots.urdf import from_urdf

__all__ = ["Body", "InvalidStateError", "Robot", "RobotSpec", "UnknownRobotError", "from_urdf"]
