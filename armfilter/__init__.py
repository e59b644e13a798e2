"""armfilter: a learned per-link collision-depth pre-filter for OMPL motion planning.

Submodules are imported when first used (`import armfilter.scene` needs numpy only), so the
names below load armfilter.robot (and torch) on first access.
"""
from importlib import import_module

__version__ = "0.1.0"
__all__ = ["ArmfilterError", "Body", "InvalidStateError", "Robot", "UnknownRobotError", "__version__"]
_LAZY = {"Body": "robot", "InvalidStateError": "robot", "Robot": "robot", "UnknownRobotError": "robot",
         "ArmfilterError": "errors"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
