"""The exact checker: pybullet world, box and hull distance bounds, continuous motion
certification, and the path checks that every returned path passes."""
from armfilter.exact.bullet import PybulletWorld
from armfilter.exact.checker import ExactChecker, MotionCertificate
from armfilter.exact.paths import GUARANTEES, PathCheck, check_path, densify

__all__ = ["ExactChecker", "GUARANTEES", "MotionCertificate", "PathCheck", "PybulletWorld", "check_path", "densify"]
