"""A serial arm read from URDF: joints, collision bodies, allowed collisions, batched FK.

A robot has `dof` revolute arm joints and `dof + 1` collision bodies at most: the child link of
each arm joint, then the wrist tool (every link below the last arm link that has collision
geometry, merged into one body). Joints that are not arm joints (fingers, gripper linkages) are
held at fixed values. Each body has a reference point, the centre of the axis-aligned bounding
box of its collision geometry in the body's frame link; `fk` returns the world pose of that
point with the frame link's orientation.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
import yourdfpy

from .errors import ArmfilterError
from .transforms import axis_rotation_terms, matrix_to_quaternion

ARM_JOINT_TYPES = ("revolute", "continuous")
LIMIT_TOLERANCE = 1e-9
"""Radians by which a joint value may pass its limit and still count as within it."""
FINGERPRINT_DECIMALS = 9
"""Derived numbers (metres, radians, rotation entries) are rounded to 1e-9 before they are
hashed, so that last-bit differences of other CPUs' sin/cos and matrix kernels do not change a
robot's identity; any change a model could notice is far larger."""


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
    body's frame (empty for a link without geometry); see `convex_hull_vertices`."""


@dataclass(frozen=True)
class _Step:
    """How the frame of arm joint i's child follows from the frame of the previous one."""

    offset: np.ndarray  # (3,) translation to the joint origin, in the previous frame
    rot_terms: np.ndarray  # (3, 3, 3): origin rotation times (I, K, a a^T) of the joint axis
    axis: np.ndarray  # (3,) unit joint axis a, in the child frame (which rotates about it)


class Robot:
    """A fixed-base serial arm. Build with `Robot.load(name)` or `Robot.from_urdf(path, ...)`."""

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
        steps: tuple[_Step, ...],
        tool_transform: np.ndarray | None,
        base_box: np.ndarray | None,
        base_hulls: tuple[np.ndarray, ...] = (),
        identity: dict[str, str] | None = None,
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
        self._torch_cache: dict[torch.device, tuple] = {}

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, dof={self.dof}, bodies={[b.name for b in self.bodies]})"

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies)

    @staticmethod
    def builtin_names() -> tuple[str, ...]:
        from .builtin_robots import BUILTIN_ROBOTS

        return tuple(BUILTIN_ROBOTS)

    @classmethod
    def load(cls, name: str = "panda") -> Robot:
        """A built-in robot by name ('panda', 'xarm7')."""
        from .builtin_robots import BUILTIN_ROBOTS

        if name not in BUILTIN_ROBOTS:
            raise UnknownRobotError(
                f"unknown robot {name!r}; built-in robots: {', '.join(sorted(BUILTIN_ROBOTS))}"
            )
        return BUILTIN_ROBOTS[name]()

    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike,
        name: str | None = None,
        tip_link: str | None = None,
        joint_values: dict[str, float] | None = None,
        allowed_pairs: tuple[tuple[str, str], ...] = (),
        tool_name: str = "tool",
    ) -> Robot:
        """Any fixed-base serial arm.

        tip_link: the last arm link (default: the child of the deepest revolute joint).
        joint_values: values of the non-arm joints (default 0, or their mimic rule).
        allowed_pairs: link pairs that touch by design, on top of the automatic ones: links
        joined by a joint (also through links without geometry), and links rigidly attached to
        each other (no arm joint between them, so their distance never changes).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"URDF not found: {path}")
        urdf = yourdfpy.URDF.load(
            str(path), build_scene_graph=False, load_meshes=False, load_collision_meshes=False
        )
        return _RobotBuilder(urdf, path, joint_values or {}).build(
            name or urdf.robot.name, tip_link, allowed_pairs, tool_name
        )

    # ----------------------------------------------------------------- joint states
    def validate(self, q, check_limits: bool = True) -> np.ndarray:
        """q as an (N, dof) float64 array; a clear InvalidStateError if it is not usable.

        check_limits=False accepts finite values outside the joint limits (some benchmark
        problems state goals slightly past the URDF's limits).
        """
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
        """{name, fingerprint, parts}: what datasets and models store of the robot they were made for."""
        return {"name": self.name, "fingerprint": self.fingerprint, "parts": dict(self.identity)}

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


def _digest(*values) -> str:
    """A short content hash of numbers and strings; arrays are rounded (FINGERPRINT_DECIMALS)."""
    h = hashlib.sha256()
    for v in values:
        if isinstance(v, (bytes, bytearray)):
            h.update(b"b"); h.update(v)
        elif isinstance(v, (str, int)) or v is None:
            h.update(repr(v).encode())
        else:
            a = np.round(np.asarray(v, dtype=np.float64), FINGERPRINT_DECIMALS) + 0.0  # + 0.0: no -0.0
            h.update(f"{a.shape}".encode()); h.update(a.tobytes())
    return h.hexdigest()[:16]


class _RobotBuilder:
    """Reads the tree of a yourdfpy URDF into a Robot."""

    def __init__(self, urdf: yourdfpy.URDF, path: Path, joint_values: dict[str, float]):
        self.urdf = urdf
        self.path = path
        self.links = {link.name: link for link in urdf.robot.links}
        self.joints = {j.name: j for j in urdf.robot.joints}
        self.parent_joint = {j.child: j for j in urdf.robot.joints}
        self.child_joints: dict[str, list] = {name: [] for name in self.links}
        for j in urdf.robot.joints:
            self.child_joints[j.parent].append(j)
        unknown = set(joint_values) - set(self.joints)
        if unknown:
            raise ArmfilterError(f"{path}: joint_values names joints not in the URDF: {sorted(unknown)}")
        self.joint_values = joint_values

    def has_geometry(self, link: str) -> bool:
        return bool(self.links[link].collisions)

    def chain_to(self, link: str) -> list:
        """Joints from the root down to `link`."""
        chain = []
        while link in self.parent_joint:
            j = self.parent_joint[link]
            chain.append(j)
            link = j.parent
        return chain[::-1]

    def subtree(self, link: str) -> list[str]:
        """`link` and every link below it, breadth first."""
        out, queue = [], [link]
        while queue:
            current = queue.pop(0)
            out.append(current)
            queue.extend(j.child for j in self.child_joints[current])
        return out

    def held_value(self, joint) -> float:
        if joint.name in self.joint_values:
            return float(self.joint_values[joint.name])
        if joint.mimic is not None:
            source = self.joints[joint.mimic.joint]
            return self.held_value(source) * (joint.mimic.multiplier or 1.0) + (joint.mimic.offset or 0.0)
        return 0.0

    def joint_transform(self, joint) -> np.ndarray:
        """Parent-to-child transform of a non-arm joint at its held value."""
        t = np.array(joint.origin if joint.origin is not None else np.eye(4), dtype=np.float64)
        motion = np.eye(4)
        if joint.type == "fixed":
            return t
        value = self.held_value(joint)
        axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)
        if joint.type == "prismatic":
            motion[:3, 3] = axis / np.linalg.norm(axis) * value
        elif joint.type in ARM_JOINT_TYPES:
            eye, skew, outer = axis_rotation_terms(axis)
            motion[:3, :3] = np.cos(value) * eye + np.sin(value) * skew + (1 - np.cos(value)) * outer
        return t @ motion

    def transform_between(self, ancestor: str, link: str) -> np.ndarray:
        """Transform from `ancestor`'s frame to `link`'s frame through non-arm joints."""
        t = np.eye(4)
        for j in self.chain_to(link)[len(self.chain_to(ancestor)):]:
            t = t @ self.joint_transform(j)
        return t

    def geometry_points(self, link: str) -> np.ndarray:
        """Points whose bounding box is the link's collision geometry, in the link frame."""
        pts = []
        for col in self.links[link].collisions:
            origin = np.array(col.origin if col.origin is not None else np.eye(4), dtype=np.float64)
            g = col.geometry
            if g.box is not None:
                half = np.asarray(g.box.size) / 2
                local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
            elif g.sphere is not None:
                local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * g.sphere.radius
            elif g.cylinder is not None:
                r, h = g.cylinder.radius, g.cylinder.length / 2
                local = np.array([[sx * r, sy * r, sz * h] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            elif g.mesh is not None:
                local = self.mesh_vertices(g.mesh.filename) * (np.asarray(g.mesh.scale) if g.mesh.scale is not None else 1.0)
            else:
                continue
            pts.append(local @ origin[:3, :3].T + origin[:3, 3])
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    def mesh_vertices(self, filename: str) -> np.ndarray:
        import trimesh

        mesh_path = resolve_mesh_path(filename, self.path.parent)
        mesh = trimesh.load(str(mesh_path), force="mesh", process=False)
        return np.asarray(mesh.vertices, dtype=np.float64)

    def build(self, name: str, tip_link: str | None, extra_pairs, tool_name: str) -> Robot:
        if tip_link is None:
            arm_children = [j.child for j in self.joints.values() if j.type in ARM_JOINT_TYPES]
            if not arm_children:
                raise ArmfilterError(f"{self.path}: no revolute joints")
            tip_link = max(arm_children, key=lambda c: sum(j.type in ARM_JOINT_TYPES for j in self.chain_to(c)))
        if tip_link not in self.links:
            raise ArmfilterError(f"{self.path}: tip link {tip_link!r} is not in the URDF")
        chain = self.chain_to(tip_link)
        arm = [j for j in chain if j.type in ARM_JOINT_TYPES]
        missing_limits = [j.name for j in arm if j.limit is None or j.limit.lower is None or j.limit.upper is None]
        if missing_limits:
            raise ArmfilterError(f"{self.path}: arm joints without limits: {missing_limits}")

        # Steps: the fixed part from one arm joint's child frame to the next joint's axis.
        root = (self.chain_to(tip_link)[0].parent) if chain else tip_link
        steps, previous = [], root
        for j in arm:
            fixed = self.transform_between(previous, j.parent) @ np.array(j.origin if j.origin is not None else np.eye(4))
            axis = np.asarray(j.axis, dtype=np.float64)
            eye, skew, outer = axis_rotation_terms(axis)
            terms = np.stack([fixed[:3, :3] @ m for m in (eye, skew, outer)])
            steps.append(_Step(offset=fixed[:3, 3].copy(), rot_terms=terms, axis=axis / np.linalg.norm(axis)))
            previous = j.child

        arm_links = [j.child for j in arm]
        below_first = set(self.subtree(arm[0].child))
        base_links = tuple(n for n in self.links if n not in below_first)
        tool_links = [n for n in self.subtree(tip_link)[1:] if self.has_geometry(n)]
        bodies, tool_transform = [], None
        for link in arm_links:
            bodies.append(self.make_body(link, (link,)))
        if tool_links:
            tool_transform = self.transform_between(tip_link, tool_links[0])
            bodies.append(self.make_body(tool_name, tuple(tool_links)))

        allowed = {frozenset(p) for p in extra_pairs}
        for p in extra_pairs:
            for link in p:
                if link not in self.links:
                    raise ArmfilterError(f"{self.path}: allowed pair names unknown link {link!r}")
        for link in self.links:
            if not self.has_geometry(link):
                continue
            ancestor = self.geometric_parent(link)
            if ancestor is not None:
                allowed.add(frozenset((link, ancestor)))
        # Links with no arm joint between them keep a constant distance: never checked.
        groups: dict[str, list[str]] = {}
        for link in self.links:
            if self.has_geometry(link):
                groups.setdefault(self.rigid_root(link, arm_links), []).append(link)
        for members in groups.values():
            allowed.update(frozenset((a, c)) for a in members for c in members if a != c)

        fixed_values = {j.name: self.held_value(j) for j in self.joints.values()
                        if j.type not in ("fixed",) and j not in arm}
        base_pts = self.points_in_frame(root, base_links)
        base_box = np.stack([base_pts.min(axis=0), base_pts.max(axis=0)]) if len(base_pts) else None
        return Robot(
            name=name,
            urdf_path=self.path,
            joint_names=tuple(j.name for j in arm),
            lower=np.array([j.limit.lower for j in arm], dtype=np.float64),
            upper=np.array([j.limit.upper for j in arm], dtype=np.float64),
            base_links=base_links,
            bodies=tuple(bodies),
            allowed_pairs=frozenset(allowed),
            fixed_joint_values=fixed_values,
            steps=tuple(steps),
            tool_transform=tool_transform,
            base_box=base_box,
            base_hulls=tuple(convex_hull_vertices(self.points_in_frame(root, (n,))) for n in base_links),
            identity=self.identity(arm, steps, tool_transform, bodies, base_links, root, allowed, fixed_values),
        )

    def identity(self, arm, steps, tool_transform, bodies, base_links, root, allowed, fixed_values) -> dict[str, str]:
        """Robot.identity: per part, a digest of what a model of this robot sees."""
        parts = {
            "kinematics": _digest(*(j.name for j in arm), *(x for s in steps for x in (s.offset, s.rot_terms))),
            "tool": _digest(tool_transform if tool_transform is not None else "none",
                            *(f"{b.name}:{','.join(b.links)}" for b in bodies)),
            "base links": _digest(root, *base_links),
            "held joint values": _digest(*sorted(fixed_values), np.array([fixed_values[k] for k in sorted(fixed_values)])),
            "allowed pairs": _digest(*sorted("|".join(sorted(p)) for p in allowed)),
        }
        for j in arm:
            parts[f"limits of {j.name}"] = _digest(np.array([j.limit.lower, j.limit.upper]))
        frames = {link: b.links[0] for b in bodies for link in b.links}
        frames.update({link: root for link in base_links})
        for link, frame in frames.items():
            if self.has_geometry(link):
                parts[f"collision geometry of {link}"] = _digest(self.transform_between(frame, link),
                                                                *self.collision_content(link))
        return parts

    def collision_content(self, link: str) -> list:
        """A link's collision elements as hashable values: kind, size, origin, and for a mesh its
        file's bytes and scale (never its path)."""
        out = []
        for col in self.links[link].collisions:
            out.append(np.array(col.origin if col.origin is not None else np.eye(4), dtype=np.float64))
            g = col.geometry
            if g.box is not None:
                out += ["box", np.asarray(g.box.size)]
            elif g.sphere is not None:
                out += ["sphere", np.array([g.sphere.radius])]
            elif g.cylinder is not None:
                out += ["cylinder", np.array([g.cylinder.radius, g.cylinder.length])]
            elif g.mesh is not None:
                mesh = resolve_mesh_path(g.mesh.filename, self.path.parent).read_bytes()
                out += ["mesh", hashlib.sha256(mesh).digest(), np.asarray(g.mesh.scale if g.mesh.scale is not None else 1.0)]
        return out

    def rigid_root(self, link: str, arm_links: list[str]) -> str:
        """The arm link (or the root) that `link` is rigidly attached to."""
        while link not in arm_links and link in self.parent_joint:
            link = self.parent_joint[link].parent
        return link

    def geometric_parent(self, link: str) -> str | None:
        """The nearest ancestor of `link` that has collision geometry."""
        while link in self.parent_joint:
            link = self.parent_joint[link].parent
            if self.has_geometry(link):
                return link
        return None

    def points_in_frame(self, frame: str, links) -> np.ndarray:
        """The geometry points of `links` (all below `frame`) in `frame`'s coordinates."""
        chunks = [np.zeros((0, 3))]
        for n in links:
            t = self.transform_between(frame, n)
            chunks.append(self.geometry_points(n) @ t[:3, :3].T + t[:3, 3])
        return np.concatenate(chunks)

    def make_body(self, name: str, links: tuple[str, ...]) -> Body:
        pts = self.points_in_frame(links[0], links)
        if len(pts) == 0:
            raise ArmfilterError(f"{self.path}: body {name!r} has no collision geometry")
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        hulls = tuple(convex_hull_vertices(self.points_in_frame(links[0], (n,))) for n in links)
        return Body(name=name, links=links, reference_offset=(lo + hi) / 2, extent=hi - lo, hulls=hulls)


def convex_hull_vertices(points: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of `points` (N, 3): the geometry pybullet checks for a
    mesh (its convex hull), or a superset of it for a primitive (a cylinder or sphere is
    represented by its bounding box's corners). All points where qhull cannot build a hull."""
    from scipy.spatial import ConvexHull, QhullError

    points = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)
    if len(points) < 5:
        return points
    try:
        return np.ascontiguousarray(points[ConvexHull(points).vertices])
    except QhullError:  # flat or degenerate geometry: every point is kept
        return points


def resolve_mesh_path(filename: str, urdf_dir: Path) -> Path:
    """A mesh path from a URDF: absolute, relative to the URDF, or package:// relative to it."""
    for prefix in ("file://", "package://"):
        if filename.startswith(prefix):
            filename = filename[len(prefix):]
    candidate = Path(filename)
    if candidate.is_absolute() and candidate.is_file():
        return candidate
    for base in (urdf_dir, *urdf_dir.parents):
        if (base / filename).is_file():
            return base / filename
    raise FileNotFoundError(f"mesh {filename!r} not found relative to {urdf_dir}")
