"""The robot model: a serial arm's joints, collision bodies, allowed collisions, batched FK and
identity (built by armfilter.robots.urdf).

A robot has `dof` revolute arm joints and `dof + 1` collision bodies at most: the child link of
each arm joint, then the wrist tool (every link below the last arm link that has collision
geometry, merged into one body). Joints that are not arm joints (fingers, gripper linkages) are
held at fixed values. Each body has a reference point, the centre of the axis-aligned bounding
box of its collision geometry in the body's frame link; `fk` returns the world pose of that
point with the frame link's orientation.
"""
from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numba
import numpy as np
import torch

from armfilter.errors import ArmfilterError
from armfilter.robots.transforms import matrix_to_quaternion

LIMIT_TOLERANCE = 1e-9
"""Radians by which a joint value may pass its limit and still count as within it."""



@numba.njit(cache=True)
def _all_within(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
    """Whether every value of the (N, dof) array lies in [lower, upper] of its joint (NaN never
    does): Robot.validate's test for a well-formed batch, in well under a microsecond."""
    for n in range(q.shape[0]):
        for j in range(q.shape[1]):
            if not lower[j] <= q[n, j] <= upper[j]:
                return False
    return True


BUILTIN_ROBOTS: dict[str, Callable[[], "Robot"]] = {}
"""Built-in robot name -> a function that builds it; filled by armfilter.robots.builtin, which
the package imports (this module never imports its parsers)."""


class UnknownRobotError(ArmfilterError):
    """A robot name that is not built in."""


class InvalidStateError(ArmfilterError):
    """Joint states with the wrong shape, non-finite values or values outside the limits."""


@dataclass(frozen=True)
class Body:
    """One collision body: its URDF links (the first is its frame) and its reference point."""

    name: str
    links: tuple[str, ...]
    reference_offset: np.ndarray = field(repr=False)
    extent: np.ndarray = field(repr=False)
    """Size (x, y, z) of the body's bounding box in its frame, metres."""
    hulls: tuple[np.ndarray, ...] = field(repr=False, compare=False, default=())
    """Per link (as `links`): the vertices (V, 3) of its collision geometry's convex hull in the
    body's frame (empty for a link without geometry); see armfilter.robots.urdf.convex_hull_vertices."""


@dataclass(frozen=True)
class JointStep:
    """How the frame of arm joint i's child follows from the frame of the previous one."""

    offset: np.ndarray  # (3,) translation to the joint origin, in the previous frame
    rot_terms: np.ndarray  # (3, 3, 3): origin rotation times (I, K, a a^T) of the joint axis
    axis: np.ndarray  # (3,) unit joint axis a, in the child frame (which rotates about it)


GENERIC_TIMING_LIMITS = {"velocity": 1.0, "acceleration": 2.0, "jerk": 20.0}
"""rad/s, rad/s^2, rad/s^3: the limits a trajectory keeps on a joint whose robot gives none (a URDF
without <limit velocity>; any URDF, for acceleration and jerk). Slow on purpose: an arm of
unknown limits should move gently until its user says how fast it may
(armfilter.trajectory.TrajectoryConfig)."""


class Robot:
    """A fixed-base serial arm. Build with `Robot.load(name)` or `armfilter.robots.from_urdf(path, ...)`."""

    def __init__(
        self,
        name: str,
        urdf_path: Path,
        joint_names: tuple[str, ...],
        lower: np.ndarray,
        upper: np.ndarray,
        base_links: tuple[str, ...],
        bodies: tuple[Body, ...],
        allowed_pairs: frozenset[frozenset[str]],
        fixed_joint_values: dict[str, float],
        steps: tuple[JointStep, ...],
        tool_transform: np.ndarray | None,
        base_box: np.ndarray | None,
        base_hulls: tuple[np.ndarray, ...] = (),
        identity: dict[str, str] | None = None,
        velocity_limits: np.ndarray | None = None,
    ):
        self.name = name
        self.urdf_path = Path(urdf_path)
        self.joint_names = joint_names
        self.lower = lower
        self.upper = upper
        self.base_links = base_links
        self.bodies = bodies
        self.allowed_pairs = allowed_pairs
        self.fixed_joint_values = fixed_joint_values
        self._steps = steps
        self._tool_transform = tool_transform
        self.base_box = base_box
        """(2, 3) lower and upper corner of the base links' geometry in the base frame, or None."""
        self.base_hulls = base_hulls
        """Per base link (as `base_links`): its convex hull's vertices in the base frame."""
        self.identity = dict(identity or {})
        """What defines the robot for a model, part by part ("kinematics", "limits of <joint>",
        "collision geometry of <link>", ...) -> a digest of that part's content: never of where
        its files are installed. See `fingerprint` and `differences`."""
        self.velocity_limits = velocity_limits
        """(dof,) rad/s per joint from the URDF (<limit velocity>; NaN where it gives none), or None.
        Not part of `identity`: a model does not see how fast the arm moves."""
        self.acceleration_limits: np.ndarray | None = None
        """(dof,) rad/s^2 per joint: a URDF has none; the built-in robots set documented defaults."""
        self.jerk_limits: np.ndarray | None = None
        """(dof,) rad/s^3 per joint, as acceleration_limits."""
        self.limit_sources: dict[str, str] = {}
        """Where the built-in robots' timing limits come from, per kind ("velocity", ...)."""
        self._torch_cache: dict[torch.device, tuple] = {}
        self.source: dict | None = None
        """How the robot was built, as armfilter.robots.spec.RobotSpec.to_dict() says it (set by
        Robot.load and from_urdf): what a dataset or model records, so that another process can
        build the robot again; its fingerprint says whether it is the same robot."""

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, dof={self.dof}, bodies={[b.name for b in self.bodies]})"

    def timing_limits(self, kind: str) -> tuple[np.ndarray, str]:
        """The (dof,) limits of `kind` ("velocity", "acceleration" or "jerk") a trajectory keeps,
        and where they come from: the robot's own (the URDF's velocities, the built-in robots'
        documented defaults), GENERIC_TIMING_LIMITS for the joints that have none."""
        if kind not in GENERIC_TIMING_LIMITS:
            raise ValueError(f"kind must be one of {sorted(GENERIC_TIMING_LIMITS)}, got {kind!r}")
        own = {"velocity": self.velocity_limits, "acceleration": self.acceleration_limits,
               "jerk": self.jerk_limits}[kind]
        values = np.full(self.dof, np.nan) if own is None else np.array(own, dtype=np.float64)
        missing = ~(np.isfinite(values) & (values > 0))
        values[missing] = GENERIC_TIMING_LIMITS[kind]
        where = self.limit_sources.get(kind, "URDF" if kind == "velocity" else "")
        if missing.all():
            where = f"armfilter's generic default {GENERIC_TIMING_LIMITS[kind]:g} (give your arm's)"
        elif missing.any():
            where += (f"; armfilter's generic default {GENERIC_TIMING_LIMITS[kind]:g} for "
                      f"{[n for n, m in zip(self.joint_names, missing) if m]}")
        return values, where

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies)

    @staticmethod
    def builtin_names() -> tuple[str, ...]:
        return tuple(BUILTIN_ROBOTS)

    @classmethod
    def load(cls, name: str = "panda") -> Robot:
        """A built-in robot by name ('panda', 'kuka_iiwa', 'xarm7'; armfilter.robots.builtin registers them)."""
        if name not in BUILTIN_ROBOTS:
            raise UnknownRobotError(
                f"unknown robot {name!r}; built-in robots: {', '.join(sorted(BUILTIN_ROBOTS))}"
            )
        robot = BUILTIN_ROBOTS[name]()
        robot.source = {"builtin": name}
        return robot

    # ----------------------------------------------------------------- joint states
    def accepted_range(self, check_limits: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) per joint of the values `validate` accepts: the limits widened by
        LIMIT_TOLERANCE, or (with check_limits=False) every finite value."""
        return self._accepted[bool(check_limits)]

    @cached_property
    def _accepted(self) -> dict[bool, tuple[np.ndarray, np.ndarray]]:
        finite = np.full(self.dof, np.finfo(np.float64).max)
        return {True: (self.lower - LIMIT_TOLERANCE, self.upper + LIMIT_TOLERANCE), False: (-finite, finite)}

    def validate(self, q, check_limits: bool = True) -> np.ndarray:
        """q as an (N, dof) float64 array; a clear InvalidStateError if it is not usable.

        check_limits=False accepts finite values outside the joint limits (some benchmark
        problems state goals slightly past the URDF's limits).
        """
        if type(q) is np.ndarray and q.dtype == np.float64 and 1 <= q.ndim <= 2 and q.shape[-1] == self.dof:
            batch = q if q.ndim == 2 else q[None]  # the planners' batches and states: one compiled test
            if _all_within(batch, *self.accepted_range(check_limits)):  # (the checks below cost ~11 us)
                return batch
        try:
            arr = q.detach().cpu().numpy() if torch.is_tensor(q) else np.asarray(q)
        except (TypeError, ValueError):  # ragged nesting: states of different lengths
            raise InvalidStateError(f"joint states must have shape (N, {self.dof}) or ({self.dof},) for {self.name}, "
                                    f"got rows of different lengths") from None
        if not np.issubdtype(arr.dtype, np.number):
            raise InvalidStateError(f"joint states must be numeric, got dtype {arr.dtype}")
        arr = arr.astype(np.float64, copy=False)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != self.dof:
            raise InvalidStateError(
                f"joint states must have shape (N, {self.dof}) or ({self.dof},) for {self.name}, "
                f"got {tuple(np.shape(q))}"
            )
        bad = ~np.isfinite(arr)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise InvalidStateError(
                f"joint state {row} has a non-finite value for {self.joint_names[col]}: {arr[row, col]}"
            )
        if not check_limits:
            return arr
        outside = (arr < self.lower - LIMIT_TOLERANCE) | (arr > self.upper + LIMIT_TOLERANCE)
        if outside.any():
            row, col = np.argwhere(outside)[0]
            raise InvalidStateError(
                f"joint state {row}: {self.joint_names[col]} = {arr[row, col]:.6g} is outside its "
                f"limits [{self.lower[col]:.6g}, {self.upper[col]:.6g}]"
            )
        return arr

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """n joint states drawn uniformly within the joint limits, (n, dof) float64."""
        rng = np.random.default_rng(rng)
        return rng.uniform(self.lower, self.upper, size=(n, self.dof))

    # ----------------------------------------------------------------- kinematics
    def _torch_constants(self, device: torch.device):
        if device not in self._torch_cache:
            as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64, device=device)  # noqa: E731
            offsets = as_t([s.offset for s in self._steps])
            terms = as_t([s.rot_terms for s in self._steps])
            tool = None if self._tool_transform is None else as_t(self._tool_transform)
            refs = as_t([b.reference_offset for b in self.bodies])
            self._torch_cache[device] = (offsets, terms, tool, refs)
        return self._torch_cache[device]

    def kinematic_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """float64 numpy constants of `frames`, for compiled kernels: joint offsets (dof, 3),
        rotation terms (dof, 3, 3, 3), unit axes in the child frames (dof, 3) and the tool
        transform from the last arm frame (4, 4; identity when the robot has no tool)."""
        tool = np.eye(4) if self._tool_transform is None else np.asarray(self._tool_transform, dtype=np.float64)
        return (np.array([s.offset for s in self._steps]), np.array([s.rot_terms for s in self._steps]),
                np.array([s.axis for s in self._steps]), tool)

    def fk(self, q, reference: bool = True):
        """World poses of the bodies, (N, n_bodies, 7) as [x, y, z, qx, qy, qz, qw], qw >= 0.

        reference=True gives the poses of the bodies' reference points, False the URDF link
        frames of their frame links. numpy in, numpy out (float64); torch in, torch out (float64,
        same device). The input is not validated here (see `validate`).
        """
        is_tensor = torch.is_tensor(q)
        qt = q.to(torch.float64) if is_tensor else torch.as_tensor(np.asarray(q, dtype=np.float64))
        if qt.ndim != 2 or qt.shape[1] != self.dof:
            raise InvalidStateError(f"fk expects q of shape (N, {self.dof}), got {tuple(qt.shape)}")
        pos, rot = self.frames(qt)
        if reference:
            pos = pos + (rot @ self._torch_constants(qt.device)[3][..., None])[..., 0]
        out = torch.cat([pos, matrix_to_quaternion(rot)], dim=-1)
        return out if is_tensor else out.numpy()

    def frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Frame-link positions (N, n_bodies, 3) and rotations (N, n_bodies, 3, 3) for torch q."""
        qt = q
        offsets, terms, tool, _ = self._torch_constants(qt.device)
        n = qt.shape[0]
        cos, sin = torch.cos(qt), torch.sin(qt)
        rot = torch.eye(3, dtype=torch.float64, device=qt.device).expand(n, 3, 3)
        pos = torch.zeros(n, 3, dtype=torch.float64, device=qt.device)
        rots, poss = [], []
        for i in range(self.dof):
            pos = pos + rot @ offsets[i]
            c, s = cos[:, i, None, None], sin[:, i, None, None]
            local = c * terms[i, 0] + s * terms[i, 1] + (1 - c) * terms[i, 2]
            rot = rot @ local
            rots.append(rot)
            poss.append(pos)
        if tool is not None:
            poss.append(pos + rot @ tool[:3, 3])
            rots.append(rot @ tool[:3, :3])
        return torch.stack(poss, dim=1), torch.stack(rots, dim=1)

    @cached_property
    def fingerprint(self) -> str:
        """A hash of `identity`: the same robot gives the same fingerprint wherever its URDF and
        meshes are installed, and any change to its kinematics, limits, collision geometry,
        held joints, tool or allowed pairs gives another."""
        h = hashlib.sha256()
        for part in sorted(self.identity):
            h.update(f"{part}={self.identity[part]};".encode())
        return h.hexdigest()[:16]

    @property
    def record(self) -> dict:
        """{name, fingerprint, parts, source}: what datasets and models store of the robot they were
        made for (source: how to build it, when known)."""
        out = {"name": self.name, "fingerprint": self.fingerprint, "parts": dict(self.identity)}
        if self.source is not None:
            out["source"] = dict(self.source)
        return out

    def differences(self, record: dict) -> list[str]:
        """What differs between this robot and a stored `record` (empty when it is this robot)."""
        if record.get("fingerprint") == self.fingerprint:
            return []
        parts = record.get("parts")
        if not parts:
            return [f"fingerprint {record.get('fingerprint')} != {self.fingerprint} (the file records no "
                    f"parts: it was made by an armfilter older than content fingerprints)"]
        out = [f"{part} differs" for part in sorted(set(parts) & set(self.identity)) if parts[part] != self.identity[part]]
        out += [f"{part} only in this robot" for part in sorted(set(self.identity) - set(parts))]
        out += [f"{part} only in the robot it was made for" for part in sorted(set(parts) - set(self.identity))]
        return out
