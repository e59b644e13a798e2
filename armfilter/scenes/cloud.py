"""Point clouds as obstacles: what a depth camera or a merged scan sees, in the robot's base frame.

A cloud is a set of points, each standing for a ball of the cloud's `radius` (VAMP's convention:
2.5 mm). It is validated when it is made (finite points, at least one, a positive radius, at
most MAX_CLOUD_POINTS), read from the files users have (`.npy`, `.ply`, `.pcd`, through
trimesh and numpy), made from a depth image (pinhole intrinsics, the camera's pose in the base
frame), and filtered (voxel downsampling, cropping to the arm's reach, removing the points on
the robot itself: armfilter.exact.cloud.remove_robot). Every filter returns a new cloud whose
`notes` say what it removed.

How the exact checker certifies against a cloud: armfilter.exact.cloud.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from armfilter.errors import ArmfilterError

POINT_RADIUS = 0.0025
"""Metres: the default radius of the ball each point stands for (VAMP's POINT_RADIUS; a depth
camera's points are surface samples, so a larger radius keeps the arm farther from what it saw)."""

MAX_CLOUD_POINTS = 1_000_000
"""The most points a cloud may hold. The checker's set-up is about linear in the points (~2 us a
point, 2-core EPYC); past a million it takes seconds, a sign that the cloud was meant to be
downsampled first (`voxel_downsample`)."""

MAX_CLOUD_DISTANCE = 100.0
"""Metres: the farthest a point may lie from the base in x, y or z (as MAX_OBSTACLE_DISTANCE)."""

MAX_POINT_RADIUS = 0.5
"""Metres: the largest radius a point may stand for (a larger ball is a primitive obstacle)."""

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")


class CloudError(ArmfilterError):
    """A point cloud, depth image or cloud file that cannot be used; names what is wrong."""


def _radius(radius, where: str) -> float:
    if isinstance(radius, bool) or not isinstance(radius, (int, float, np.integer, np.floating)):
        raise CloudError(f"{where}: radius must be a number (metres), got {radius!r}")
    r = float(radius)
    if not (0.0 < r <= MAX_POINT_RADIUS):
        raise CloudError(f"{where}: radius must be positive and at most {MAX_POINT_RADIUS} m, got {radius!r}")
    return r


def _points(points, where: str) -> np.ndarray:
    try:
        p = np.array(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise CloudError(f"{where}: points must be an (N, 3) array of numbers, got {type(points).__name__}") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise CloudError(f"{where}: points must have shape (N, 3), got {p.shape}")
    if len(p) == 0:
        raise CloudError(f"{where}: the cloud has no points")
    if len(p) > MAX_CLOUD_POINTS:
        raise CloudError(f"{where}: {len(p):,} points is more than MAX_CLOUD_POINTS ({MAX_CLOUD_POINTS:,}); "
                         f"downsample it first (PointCloud.voxel_downsample)")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CloudError(f"{where}: {int(bad.sum())} point(s) are not finite (NaN or inf), the first is point {i}: "
                         f"{p[i].tolist()}; drop them first (a depth image's invalid pixels are dropped by "
                         f"PointCloud.from_depth_image)")
    far = np.abs(p).max(axis=1) > MAX_CLOUD_DISTANCE
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise CloudError(f"{where}: point {i} {p[i].tolist()} lies farther than {MAX_CLOUD_DISTANCE:g} m from the base")
    p.flags.writeable = False
    return p


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Points (N, 3) in the robot's base frame (metres), each a ball of `radius` metres."""

    points: np.ndarray
    radius: float = POINT_RADIUS
    name: str = ""
    notes: tuple[str, ...] = field(default=())
    """What made the cloud and what each filter removed, in order."""

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise CloudError(f"cloud name must be a string, got {self.name!r}")
        where = f"cloud {self.name!r}" if self.name else "cloud"
        object.__setattr__(self, "radius", _radius(self.radius, where))
        object.__setattr__(self, "points", _points(self.points, where))
        object.__setattr__(self, "notes", tuple(str(n) for n in self.notes))

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        name = f", {self.name!r}" if self.name else ""
        return f"PointCloud({len(self):,} points, radius {self.radius:g} m{name})"

    def _with(self, keep: np.ndarray, note: str) -> PointCloud:
        if not keep.any():
            raise CloudError(f"{note}: no point of cloud {self.name!r} is left")
        return PointCloud(self.points[keep], self.radius, self.name, self.notes + (note,))

    # ------------------------------------------------------------------ filters
    def voxel_downsample(self, size: float) -> PointCloud:
        """One point per occupied cube of side `size` metres (the first of the cube's points in the
        cloud's order: a point of the cloud, not an average, so no point moves)."""
        if isinstance(size, bool) or not isinstance(size, (int, float, np.integer, np.floating)) or not (
                math.isfinite(size) and size > 0):
            raise CloudError(f"voxel_downsample: size must be a positive number (metres), got {size!r}")
        size = float(size)
        cells = np.floor(self.points / size).astype(np.int64)
        _, first = np.unique(cells, axis=0, return_index=True)
        keep = np.zeros(len(self), dtype=bool)
        keep[first] = True
        removed = len(self) - int(keep.sum())
        return self._with(keep, f"voxel_downsample({size:g} m): removed {removed:,} of {len(self):,}")

    def crop(self, centre=(0.0, 0.0, 0.0), radius: float = 1.19) -> PointCloud:
        """The points within `radius` metres of `centre` (default: VAMP's 1.19 m around the base,
        the Panda's reach with margin; `crop_to_reach` takes a robot's own)."""
        c = np.asarray(centre, dtype=np.float64)
        if c.shape != (3,) or not np.isfinite(c).all() or not (radius > 0):
            raise CloudError(f"crop: centre must be 3 finite numbers and radius positive, got {centre!r}, {radius!r}")
        keep = np.linalg.norm(self.points - c, axis=1) <= radius
        return self._with(keep, f"crop({radius:g} m around {c.tolist()}): removed {len(self) - int(keep.sum()):,} of "
                                f"{len(self):,}")

    def crop_box(self, lower, upper) -> PointCloud:
        """The points inside the axis-aligned box [lower, upper] (base frame)."""
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not (lo < hi).all():
            raise CloudError(f"crop_box: lower and upper must be 3 numbers each with lower < upper, got {lower}, "
                             f"{upper}")
        keep = ((self.points >= lo) & (self.points <= hi)).all(axis=1)
        return self._with(keep, f"crop_box({lo.tolist()}, {hi.tolist()}): removed {len(self) - int(keep.sum()):,} of "
                                f"{len(self):,}")

    def crop_to_reach(self, robot, margin: float = 0.1) -> PointCloud:
        """The points any of the robot's collision bodies could reach: within the robot's reach
        (its farthest collision geometry from the first joint's axis origin, over all states, a
        bound from its kinematics) plus `margin` metres of the base."""
        return self.crop((0.0, 0.0, 0.0), robot_reach(robot) + margin)

    def without(self, remove, note: str) -> PointCloud:
        """The cloud less the points where `remove` (N,) bool is True, `note` saying why (the self
        filter, armfilter.exact.cloud.remove_robot, is made with it)."""
        remove = np.asarray(remove, dtype=bool)
        if remove.shape != (len(self),):
            raise CloudError(f"without: expected {len(self)} booleans, got shape {remove.shape}")
        return self._with(~remove, f"{note}: removed {int(remove.sum()):,} of {len(self):,}")

    # ------------------------------------------------------------------ files
    @classmethod
    def load(cls, path: str | os.PathLike, radius: float = POINT_RADIUS, name: str | None = None) -> PointCloud:
        """A cloud from a `.npy` (an (N, 3) array, metres), `.ply` or `.pcd` file (their vertices'
        x, y, z), in the robot's base frame."""
        path = Path(path)
        if path.suffix.lower() not in CLOUD_SUFFIXES:
            raise CloudError(f"{path}: a cloud file must end in one of {CLOUD_SUFFIXES}, got {path.suffix!r}")
        if not path.is_file():
            raise CloudError(f"{path}: no such file")
        suffix = path.suffix.lower()
        try:
            if suffix == ".npy":
                points = np.load(path, allow_pickle=False)
            elif suffix == ".ply":
                points = _read_ply(path)
            else:
                points = _read_pcd(path)
        except CloudError:
            raise
        except Exception as e:  # a reader's own complaint about a damaged file
            raise CloudError(f"{path}: not a readable {suffix} point cloud: {e}") from None
        try:
            return cls(points, radius, path.stem if name is None else name, (f"read {path.name}",))
        except CloudError as e:
            raise CloudError(f"{path}: {e}") from None

    def save(self, path: str | os.PathLike) -> None:
        """Write the points as `.npy` (float64) or `.ply` (binary, via trimesh), atomically."""
        import io

        from armfilter.util.io import write_atomic

        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".npy", ".ply"):
            raise CloudError(f"{path}: a cloud is written as .npy or .ply, got {suffix!r}")
        if suffix == ".npy":
            buffer = io.BytesIO()
            np.save(buffer, np.asarray(self.points))
            data = buffer.getvalue()
        else:
            import trimesh

            data = trimesh.PointCloud(np.asarray(self.points)).export(file_type="ply")
        write_atomic(path, data)

    # ------------------------------------------------------------------ depth images
    @classmethod
    def from_depth_image(cls, depth, fx: float, fy: float, cx: float, cy: float, camera_pose=None,
                         depth_scale: float = 1.0, max_depth: float = 10.0, radius: float = POINT_RADIUS,
                         name: str = "depth") -> PointCloud:
        """The points a pinhole depth camera saw. depth (H, W): each pixel's distance along the
        optical axis (z), in units of depth_scale metres (a 16-bit PNG in millimetres: 0.001), or a
        path to a `.npy` or 16-bit `.png` file. Pixels at 0, not finite or beyond max_depth metres
        see nothing and are dropped (the notes say how many). Intrinsics fx, fy, cx, cy in pixels;
        the camera frame is OpenCV's (x right, y down, z forward); camera_pose (4, 4) takes it to the
        robot's base frame (None: the identity)."""
        if isinstance(depth, (str, os.PathLike)):
            depth = read_depth_image(depth)
        d = np.asarray(depth)
        if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1 or not np.issubdtype(d.dtype, np.number):
            raise CloudError(f"depth image: must be a 2-D array of numbers (H, W), got shape {d.shape} of {d.dtype}")
        for label, v in (("fx", fx), ("fy", fy), ("depth_scale", depth_scale), ("max_depth", max_depth)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (
                    math.isfinite(v) and v > 0):
                raise CloudError(f"depth image: {label} must be a positive number, got {v!r}")
        for label, v in (("cx", cx), ("cy", cy)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise CloudError(f"depth image: {label} must be a finite number, got {v!r}")
        pose = np.eye(4) if camera_pose is None else np.asarray(camera_pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise CloudError(f"depth image: camera_pose must be a finite 4x4 matrix, got shape {pose.shape}")
        r = pose[:3, :3]
        rigid = np.allclose(r @ r.T, np.eye(3), atol=1e-6) and np.linalg.det(r) > 0
        if not rigid or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise CloudError("depth image: camera_pose must be a rigid transform (a rotation and a translation)")
        z = d.astype(np.float64) * float(depth_scale)
        seen = np.isfinite(z) & (z > 0) & (z <= max_depth)
        if not seen.any():
            raise CloudError(f"depth image: no pixel of {d.shape[0]}x{d.shape[1]} has a depth in (0, {max_depth:g}] m")
        v, u = np.nonzero(seen)
        zs = z[v, u]
        camera = np.stack([(u - cx) * zs / fx, (v - cy) * zs / fy, zs], axis=1)
        points = camera @ r.T + pose[:3, 3]
        note = f"from a {d.shape[1]}x{d.shape[0]} depth image: dropped {int((~seen).sum()):,} pixels without depth"
        return cls(points, radius, name, (note,))


def read_depth_image(path: str | os.PathLike) -> np.ndarray:
    """A depth image from a `.npy` file (any numeric (H, W) array) or a 16-bit grayscale `.png`
    (read with Pillow, as it is stored: scale it with from_depth_image's depth_scale)."""
    path = Path(path)
    if not path.is_file():
        raise CloudError(f"{path}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            return np.load(path, allow_pickle=False)
        if suffix == ".png":
            from PIL import Image

            with Image.open(path) as im:
                if im.mode not in ("I;16", "I;16B", "I;16L", "I", "L"):
                    raise CloudError(f"{path}: a depth PNG must be single-channel (16-bit), got mode {im.mode!r}")
                return np.array(im)
    except CloudError:
        raise
    except Exception as e:
        raise CloudError(f"{path}: not a readable depth image: {e}") from None
    raise CloudError(f"{path}: a depth image must be .npy or .png, got {suffix!r}")


def _read_ply(path: Path) -> np.ndarray:
    import trimesh

    loaded = trimesh.load(path, file_type="ply", process=False)
    vertices = getattr(loaded, "vertices", None)
    if vertices is None:
        raise CloudError(f"{path}: the PLY file holds no vertices")
    return np.asarray(vertices, dtype=np.float64)


_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
              ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}


def _read_pcd(path: Path) -> np.ndarray:
    """x, y, z of a PCD file (Point Cloud Library, v0.7: DATA ascii or binary; binary_compressed is
    refused by name). No well-kept PCD reader is pure Python on PyPI without heavy dependencies
    (open3d is ~500 MB); the header is a dozen lines, read here."""
    raw = path.read_bytes()
    header, offset = {}, 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise CloudError(f"{path}: PCD header ends before its DATA line")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, _, value = line.partition(" ")
        header[key.upper()] = value.split()
        if key.upper() == "DATA":
            break
    try:
        fields, sizes, types = header["FIELDS"], [int(s) for s in header["SIZE"]], header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
    except (KeyError, ValueError, IndexError):
        raise CloudError(f"{path}: PCD header lacks FIELDS, SIZE, TYPE or POINTS") from None
    if not {"x", "y", "z"} <= set(fields):
        raise CloudError(f"{path}: PCD fields {fields} have no x, y and z")
    mode = header["DATA"][0].lower()
    if mode == "ascii":
        table = np.loadtxt(raw[offset:].decode("ascii").splitlines(), ndmin=2)
        columns, col = {}, 0
        for f, c in zip(fields, counts):
            columns[f] = col
            col += c
        data = table[:n]
        return np.stack([data[:, columns[a]] for a in "xyz"], axis=1)
    if mode != "binary":
        raise CloudError(f"{path}: PCD DATA {mode!r} is not read (save it as ascii or binary)")
    try:
        dtype = np.dtype([(f, _PCD_TYPES[(t.upper(), s)], (c,)) if c > 1 else (f, _PCD_TYPES[(t.upper(), s)])
                          for f, s, t, c in zip(fields, sizes, types, counts)])
    except KeyError:
        raise CloudError(f"{path}: PCD field types {types} / sizes {sizes} are not numeric") from None
    if len(raw) - offset < n * dtype.itemsize:
        raise CloudError(f"{path}: PCD file is truncated ({len(raw) - offset} bytes of data for {n} points)")
    data = np.frombuffer(raw, dtype=dtype, count=n, offset=offset)
    return np.stack([data[a].astype(np.float64) for a in "xyz"], axis=1)


def write_pcd(path: str | os.PathLike, points: np.ndarray) -> None:
    """points (N, 3) as a binary PCD v0.7 file of float32 x, y, z (what PCL and ROS write)."""
    p = np.ascontiguousarray(points, dtype="<f4")
    head = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
            f"COUNT 1 1 1\nWIDTH {len(p)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(p)}\nDATA binary\n")
    Path(path).write_bytes(head.encode("ascii") + p.tobytes())


def robot_reach(robot) -> float:
    """Metres: a bound on how far from the base any collision geometry of the robot can be, at
    any state: the sum of the link offsets' lengths plus the farthest hull vertex of the last
    frames (from the kinematics, not a sampled maximum)."""
    offsets = robot.kinematic_arrays()[0]
    chain = float(np.linalg.norm(offsets, axis=1).sum())
    far = 0.0
    for body in robot.bodies:
        for hull in body.hulls:
            if len(hull):
                far = max(far, float(np.linalg.norm(hull, axis=1).max()))
    tool = robot.kinematic_arrays()[3]
    return chain + far + float(np.linalg.norm(tool[:3, 3]))
