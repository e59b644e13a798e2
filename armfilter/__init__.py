"""armfilter: a learned per-link collision-depth pre-filter for OMPL motion planning.

The package's parts follow the data flow: robots -> scenes -> exact -> network -> data ->
training (util: helpers; cli and figures on top). The names below are what a user needs; each
loads its subpackage on first access (`import armfilter.scenes` needs numpy only).
"""
from importlib import import_module as _import_module

__version__ = "0.1.0"
_LAZY = {"ArmfilterError": "errors", "GeometryWarning": "errors", "DepthView": "scenes", "depth_clouds": "scenes", "Body": "robots", "InvalidStateError": "robots", "Robot": "robots",
         "UnknownRobotError": "robots", "from_urdf": "robots", "Obstacle": "scenes", "Scene": "scenes",
         "SceneFormatError": "scenes", "PointCloud": "scenes", "CloudError": "scenes", "read_scene": "scenes",
         "read_request": "scenes", "ExactChecker": "exact", "Prefilter": "network",
         "CheckpointError": "network", "LayoutMismatchError": "network", "Trajectory": "trajectory",
         "TrajectoryConfig": "trajectory", "TrajectoryError": "trajectory", "time_path": "trajectory"}
__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(_import_module(f"armfilter.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    """What `dir(armfilter)` lists: the names handed out (loaded on first use) beside the module's own."""
    return sorted(set(globals()) | set(_LAZY))
