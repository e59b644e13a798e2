"""URDF -> Robot: the arm joints, collision bodies, allowed pairs and content fingerprint of a
fixed-base serial arm read with yourdfpy."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import yourdfpy

from armfilter.errors import ArmfilterError
from armfilter.robots.model import Body, JointStep, Robot
from armfilter.robots.transforms import axis_rotation_terms

ARM_JOINT_TYPES = ("revolute", "continuous")
FINGERPRINT_DECIMALS = 9
"""Derived numbers (metres, radians, rotation entries) are rounded to 1e-9 before they are
hashed, so that last-bit differences of other CPUs' sin/cos and matrix kernels do not change a
robot's identity; any change a model could notice is far larger."""


def from_urdf(path: str | os.PathLike, name: str | None = None, tip_link: str | None = None,
              joint_values: dict[str, float] | None = None, allowed_pairs: tuple[tuple[str, str], ...] = (),
              tool_name: str = "tool") -> Robot:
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
    urdf = _read_urdf(path)
    robot = _RobotBuilder(urdf, path, joint_values or {}).build(name or urdf.robot.name, tip_link, allowed_pairs,
                                                               tool_name)
    robot.source = {"urdf": str(path.resolve()), "tip_link": tip_link,
                    "joint_values": [[str(k), float(v)] for k, v in (joint_values or {}).items()],
                    "allowed_pairs": [list(p) for p in allowed_pairs]}
    return robot


def _read_urdf(path: Path) -> yourdfpy.URDF:
    """The URDF at path, read by yourdfpy after a check that it is well-formed XML with a <robot>
    root (ArmfilterError naming the file, and the line and column of a syntax error): yourdfpy
    answers an empty file, a file that is not XML or a truncated one with a parser exception or
    with a half-read robot and log noise."""
    import logging
    import xml.etree.ElementTree as ET

    if path.stat().st_size == 0:
        raise ArmfilterError(f"{path}: the URDF file is empty")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ArmfilterError(f"{path}: not a URDF: not well-formed XML ({e})") from None
    if root.tag != "robot":
        raise ArmfilterError(f"{path}: not a URDF: the root element is <{root.tag}>, not <robot>")
    log = logging.getLogger("yourdfpy")
    level = log.level
    log.setLevel(logging.CRITICAL)  # its warnings about missing meshes and the like: our errors say what matters
    try:
        return yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False, load_collision_meshes=False)
    except Exception as e:  # noqa: BLE001 - any parser failure is the file's fault: say which file
        raise ArmfilterError(f"{path}: yourdfpy could not read the URDF: {type(e).__name__}: {e}") from None
    finally:
        log.setLevel(level)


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
            steps.append(JointStep(offset=fixed[:3, 3].copy(), rot_terms=terms, axis=axis / np.linalg.norm(axis)))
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
            velocity_limits=np.array([j.limit.velocity if j.limit.velocity is not None else np.nan for j in arm],
                                     dtype=np.float64),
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
