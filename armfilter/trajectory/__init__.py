"""Timed trajectories on certified paths (joint velocity, acceleration and jerk limits; Ruckig)."""
from armfilter.trajectory.timing import DEFAULT_DT, Trajectory, TrajectoryConfig, TrajectoryError, time_path

__all__ = ["DEFAULT_DT", "Trajectory", "TrajectoryConfig", "TrajectoryError", "time_path"]
