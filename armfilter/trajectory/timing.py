"""A certified path made a timed trajectory, on the path itself: each straight motion is a
rest-to-rest motion under the joints' velocity, acceleration and jerk limits, every joint on the
same time scaling so that the arm stays on the straight line the checker certified (Ruckig,
Berscheid and Kroeger, RSS 2021: time-optimal jerk-limited profiles, here of the motion's one
parameter; a well-kept library, not an integrator of ours).

Stopping at each waypoint is the price of keeping the certified geometry: blending a corner leaves
the path (MoveIt's time-optimal parameterization cuts corners within a tolerance), and a shortened
path has few corners (a median of 2 on MotionBenchMaker problems).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.util.numbers import is_real


class TrajectoryError(ArmfilterError):
    """Limits that cannot time a path, or a path that cannot be timed."""


MIN_SCALE = 0.01
"""The smallest velocity or acceleration scale: 1% of a joint's limits (a 1 rad motion of the Panda
in ~1 minute). 1e-9 made a trajectory of 767 GiB of samples."""

MIN_DT, MAX_DT = 1e-4, 10.0
"""Seconds: the range of a trajectory's sample interval (10 kHz, a controller's fastest, to 0.1 Hz)."""

MAX_SAMPLES = 2_000_000
"""The most samples a trajectory may hold (7 joints x 3 values x 8 bytes: ~340 MB): a longer one is
refused before it is sampled, naming the duration and dt (`--dt 1e-7` grew to 19.7 GB)."""


@dataclass(frozen=True)
class TrajectoryConfig:
    """The limits a trajectory keeps, per joint (rad/s, rad/s^2, rad/s^3): None takes the robot's
    (Robot.velocity_limits from the URDF, Robot.acceleration_limits and jerk_limits: documented
    defaults per built-in robot, GENERIC_* otherwise). A scale in (0, 1] slows every joint alike."""

    velocity: tuple | None = None
    acceleration: tuple | None = None
    jerk: tuple | None = None
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0

    def __post_init__(self):
        for name in ("velocity", "acceleration", "jerk"):
            value = getattr(self, name)
            if value is None:
                continue
            try:
                limits = tuple(float(v) for v in np.atleast_1d(value))
            except (TypeError, ValueError):
                raise TrajectoryError(f"trajectory {name} limits must be numbers, got {value!r}") from None
            bad = [v for v in limits if not (math.isfinite(v) and v > 0)]
            if bad or not limits:
                raise TrajectoryError(f"trajectory {name} limits must be positive and finite, got {value!r}")
            object.__setattr__(self, name, limits)
        for name in ("velocity_scale", "acceleration_scale"):
            value = getattr(self, name)
            if not is_real(value) or not MIN_SCALE <= value <= 1:
                raise TrajectoryError(f"trajectory {name} must be in [{MIN_SCALE:g}, 1], got {value!r}")
            object.__setattr__(self, name, float(value))

    def to_dict(self) -> dict:
        return asdict(self)

    def limits(self, robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """(velocity, acceleration, jerk) per joint of `robot`, and where they came from."""
        source = []
        out = []
        for name, scale in (("velocity", self.velocity_scale), ("acceleration", self.acceleration_scale),
                            ("jerk", self.acceleration_scale)):
            given = getattr(self, name)
            if given is not None:
                values, where = np.asarray(given, dtype=np.float64), "given"
            else:
                values, where = robot.timing_limits(name)
            if values.shape == (1,):
                values = np.full(robot.dof, values[0])
            if values.shape != (robot.dof,):
                raise TrajectoryError(f"trajectory {name} limits: {robot.dof} values for {robot.name}'s joints "
                                      f"{list(robot.joint_names)}, got {len(values)}")
            out.append(values * scale)
            source.append(f"{name}: {where}")
        return out[0], out[1], out[2], "; ".join(source)


@dataclass(frozen=True)
class Trajectory:
    """A timed path: times (N,) from 0, positions, velocities, accelerations (N, dof) sampled
    every `dt` seconds and at every waypoint (each motion starts and ends at rest), the waypoints'
    times (K,), the limits kept and where they came from."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    waypoint_times: np.ndarray
    velocity_limits: np.ndarray
    acceleration_limits: np.ndarray
    jerk_limits: np.ndarray
    limits_source: str
    joint_names: tuple

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def to_dict(self) -> dict:
        return {"joint_names": list(self.joint_names), "duration_s": self.duration,
                "limits": {"velocity": self.velocity_limits.tolist(), "acceleration": self.acceleration_limits.tolist(),
                           "jerk": self.jerk_limits.tolist(), "source": self.limits_source},
                "waypoint_times": self.waypoint_times.tolist(), "times": self.times.tolist(),
                "positions": self.positions.tolist(), "velocities": self.velocities.tolist(),
                "accelerations": self.accelerations.tolist()}

    def csv(self) -> str:
        """One row per sample: time, then each joint's position, velocity and acceleration."""
        names = list(self.joint_names)
        header = ["time"] + [f"{n}_position" for n in names] + [f"{n}_velocity" for n in names] + \
                 [f"{n}_acceleration" for n in names]
        rows = np.column_stack([self.times, self.positions, self.velocities, self.accelerations])
        return ",".join(header) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row) for row in rows) + "\n"


DEFAULT_DT = 0.01
"""Seconds between a trajectory's samples (100 Hz); the waypoints are samples too."""


def time_path(path, robot, config: TrajectoryConfig | None = None, dt: float = DEFAULT_DT) -> Trajectory:
    """The trajectory of a waypoint path (K, dof) under `config`'s limits (TrajectoryConfig),
    rest to rest on each straight motion: Ruckig times the motion's own parameter s in [0, 1]
    (q = a + s (b - a)) under the tightest of the joints' limits divided by how far each joint
    moves, so every joint keeps its limits and every sample lies on the segment (Ruckig's own
    phase synchronization of 7 joints fell back to time synchronization on some motions and left
    the line by up to 0.06 rad: tested)."""
    from ruckig import InputParameter, Result, Ruckig
    from ruckig import Trajectory as RuckigTrajectory

    config = config or TrajectoryConfig()
    if not isinstance(config, TrajectoryConfig):
        raise TrajectoryError(f"config must be an armfilter.trajectory.TrajectoryConfig, got {config!r}")
    if not is_real(dt) or not MIN_DT <= dt <= MAX_DT:
        raise TrajectoryError(f"dt must be a number of seconds in [{MIN_DT:g}, {MAX_DT:g}], got {dt!r}")
    dt = float(dt)
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != robot.dof or len(path) < 1 or not np.isfinite(path).all():
        raise TrajectoryError(f"path must be finite waypoints of shape (K, {robot.dof}), got shape {path.shape}")
    try:
        robot.validate(path)
    except ArmfilterError as e:
        raise TrajectoryError(f"path: {e}") from None
    velocity, acceleration, jerk, source = config.limits(robot)
    dof = robot.dof
    otg, inp = Ruckig(1), InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [1.0]
    inp.current_velocity = inp.current_acceleration = inp.target_velocity = inp.target_acceleration = [0.0]
    motions = []  # (a, d, Ruckig's trajectory) per moving segment, or None for a repeated waypoint
    for a, b in zip(path[:-1], path[1:]):
        d = b - a
        moving = d != 0.0
        if not moving.any():
            motions.append(None)
            continue
        # the motion's own parameter s in [0, 1], q = a + s d: joint j's limit L_j bounds s's by L_j / |d_j|
        span = np.abs(d[moving])
        inp.max_velocity = [float(np.min(velocity[moving] / span))]
        inp.max_acceleration = [float(np.min(acceleration[moving] / span))]
        inp.max_jerk = [float(np.min(jerk[moving] / span))]
        motion = RuckigTrajectory(1)
        result = otg.calculate(inp, motion)
        if result not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"Ruckig could not time the motion {a.tolist()} -> {b.tolist()}: {result}")
        motions.append((a, b, d, motion))
    total = sum(m[3].duration for m in motions if m is not None)
    samples = len(path) + sum(math.ceil(m[3].duration / dt) for m in motions if m is not None)
    if samples > MAX_SAMPLES:
        raise TrajectoryError(f"a trajectory of {total:.6g} s sampled every {dt:g} s would hold {samples:,} samples, "
                              f"more than MAX_SAMPLES ({MAX_SAMPLES:,}): use a larger dt or scale")
    times, positions, velocities, accelerations = [np.zeros(1)], [path[:1]], [np.zeros((1, dof))], [np.zeros((1, dof))]
    waypoint_times = [0.0]
    clock = 0.0
    for m in motions:
        if m is None:
            waypoint_times.append(clock)
            continue
        a, b, d, motion = m
        duration = motion.duration
        local = np.append(np.arange(dt, duration, dt), duration)
        s, sd, sdd = (np.array(v)[:, 0] for v in zip(*(motion.at_time(float(t)) for t in local)))
        times.append(clock + local)
        positions.append(a + s[:, None] * d)
        velocities.append(sd[:, None] * d)
        accelerations.append(sdd[:, None] * d)
        positions[-1][-1] = b  # the waypoint itself, not its float image
        velocities[-1][-1] = 0.0
        accelerations[-1][-1] = 0.0
        clock += duration
        waypoint_times.append(clock)
    return Trajectory(np.concatenate(times), np.concatenate(positions), np.concatenate(velocities),
                      np.concatenate(accelerations), np.array(waypoint_times), velocity, acceleration, jerk, source,
                      tuple(robot.joint_names))
