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
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.util.numbers import is_real

POINT_RADIUS = 0.0025
"""Metres: the default radius of the ball each point stands for (VAMP's POINT_RADIUS; a depth
camera's points are surface samples, so a larger radius keeps the arm farther from what it saw)."""

MAX_CLOUD_POINTS = 1_000_000
"""The most points a scene's cloud may hold (checked where the cloud enters a Scene). The checker's
set-up is about linear in the points (~2 us a point, 2-core EPYC); past a million it takes
seconds, a sign that the cloud was meant to be downsampled first (`voxel_downsample`)."""

MAX_READ_POINTS = 50_000_000
"""The most points a PointCloud may hold before it enters a scene (a file read, a depth image):
room to read a large scan and downsample it (`voxel_downsample`, `--voxel`) below
MAX_CLOUD_POINTS; 50 M points are 1.2 GB of float64."""

MIN_VOXEL = 1e-4
"""Metres: the smallest voxel_downsample cube. Below it a cloud's own resolution (sensors resolve
millimetres) gains nothing, and a tiny size overflows the cell indices: `voxel_downsample(1e-300)`
once made 24,000 points one, and a plan through the shelf they stood for was certified."""

MAX_CLOUD_DISTANCE = 100.0
"""Metres: the farthest a point may lie from the base in x, y or z (as MAX_OBSTACLE_DISTANCE)."""

MAX_POINT_RADIUS = 0.5
"""Metres: the largest radius a point may stand for (a larger ball is a primitive obstacle)."""

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")
CLOUD_KINDS = ("points", "unknown")

POINTS_ONLY = "the space behind these points is not in this cloud (armfilter.scenes.depth.depth_clouds adds it)"
"""The note of a depth image's points made without its unknown space (PointCloud.from_depth_image):
Scene.describe warns of every cloud that carries it."""

NO_RETURN_FREE = ("pixels without a return were taken as outside the view, so the space along them as free "
                  "(outside_view='unknown' blocks it)")
"""The note of a depth image's points whose view had pixels without a return while space outside
the views is free (armfilter.scenes.depth.depth_clouds' default): Scene.describe warns of it."""


class CloudError(ArmfilterError):
    """A point cloud, depth image or cloud file that cannot be used; names what is wrong."""


def _radius(radius, where: str) -> float:
    if not is_real(radius):
        raise CloudError(f"{where}: radius must be a number (metres), got {radius!r}")
    r = float(radius)
    if not (0.0 < r <= MAX_POINT_RADIUS):
        raise CloudError(f"{where}: radius must be positive and at most {MAX_POINT_RADIUS} m, got {radius!r}")
    return r


def real_array(values, where: str, what: str) -> np.ndarray:
    """`values` as a float64 array, refusing what is not real numbers by name: a bool array would read
    as 0/1 coordinates, a complex one would lose its imaginary part, strings or objects are no
    coordinates at all."""
    if isinstance(values, (str, bytes)) or values is None:
        raise CloudError(f"{where}: {what} must be an array of numbers, got {type(values).__name__}")
    a = np.asarray(values)
    if a.dtype.kind not in "iuf":
        kinds = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "Python objects",
                 "V": "structured records", "M": "dates", "m": "time spans"}
        raise CloudError(f"{where}: {what} must be real numbers, got {kinds.get(a.dtype.kind, a.dtype)} "
                         f"(dtype {a.dtype})")
    return a.astype(np.float64)


def _points(points, where: str) -> np.ndarray:
    try:
        p = real_array(points, where, "points")
    except CloudError:
        raise
    except (TypeError, ValueError):
        raise CloudError(f"{where}: points must be an (N, 3) array of numbers, got {type(points).__name__}") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise CloudError(f"{where}: points must have shape (N, 3), got {p.shape}")
    if len(p) == 0:
        raise CloudError(f"{where}: the cloud has no points")
    if len(p) > MAX_READ_POINTS:
        raise CloudError(f"{where}: {len(p):,} points is more than MAX_READ_POINTS ({MAX_READ_POINTS:,}); "
                         f"split or downsample it before reading")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CloudError(f"{where}: {int(bad.sum())} point(s) are not finite (NaN or inf), the first is point {i}: "
                         f"{p[i].tolist()}; drop them first (PointCloud.load(..., drop_nonfinite=True), "
                         f"armfilter plan --drop-nan: an organized cloud's placeholders)")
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
    gap: float = 0.0
    """Metres: the widest gap the filters may have opened between balls where the cloud as made had
    none (voxel_downsample's: twice the farthest a removed point lies from a kept one, less a ball's
    diameter; 0 where nothing was thinned). armfilter.exact.cloud.gap_warnings compares it with the
    robot's thinnest body."""
    kind: str = "points"
    """"points": what a sensor measured; "unknown": space no sensor saw free (armfilter.scenes.depth),
    each point a ball holding one cube of it."""

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise CloudError(f"cloud name must be a string, got {self.name!r}")
        where = f"cloud {self.name!r}" if self.name else "cloud"
        object.__setattr__(self, "radius", _radius(self.radius, where))
        object.__setattr__(self, "points", _points(self.points, where))
        object.__setattr__(self, "notes", tuple(str(n) for n in self.notes))
        if self.kind not in CLOUD_KINDS:
            raise CloudError(f"{where}: kind must be one of {CLOUD_KINDS}, got {self.kind!r}")
        if not (isinstance(self.gap, (int, float)) and math.isfinite(self.gap) and self.gap >= 0):
            raise CloudError(f"{where}: gap must be a length >= 0, got {self.gap!r}")

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        name = f", {self.name!r}" if self.name else ""
        kind = "" if self.kind == "points" else f", {self.kind}"
        return f"PointCloud({len(self):,} points, radius {self.radius:g} m{name}{kind})"

    def _with(self, keep: np.ndarray, note: str, gap: float | None = None) -> PointCloud:
        if not keep.any():
            raise CloudError(f"{note}: no point of cloud {self.name!r} is left")
        return PointCloud(self.points[keep], self.radius, self.name, self.notes + (note,),
                          self.gap if gap is None else max(self.gap, gap), self.kind)

    def describe(self) -> dict:
        """What a certificate against this cloud was made against: name, points, radius, the filters'
        notes and the gap they may have opened."""
        return {"name": self.name, "kind": self.kind, "points": len(self), "radius": self.radius,
                "notes": list(self.notes), "gap": self.gap}

    # ------------------------------------------------------------------ filters
    def voxel_downsample(self, size: float) -> PointCloud:
        """One point per occupied cube of side `size` metres (the first of the cube's points in the
        cloud's order: a point of the cloud, not an average, so no point moves)."""
        if not is_real(size) or not (math.isfinite(size) and MIN_VOXEL <= size <= MAX_CLOUD_DISTANCE):
            raise CloudError(f"voxel_downsample: size must be a length in [{MIN_VOXEL:g}, {MAX_CLOUD_DISTANCE:g}] m "
                             f"(MIN_VOXEL: finer gains nothing and overflows the cells), got {size!r}")
        from scipy.spatial import cKDTree

        size = float(size)
        cells = np.floor(self.points / size).astype(np.int64)
        _, first = np.unique(cells, axis=0, return_index=True)
        keep = np.zeros(len(self), dtype=bool)
        keep[first] = True
        removed = len(self) - int(keep.sum())
        far = 0.0  # the farthest a removed point lies from a kept one: what the kept balls no longer cover
        if removed:
            far = float(cKDTree(self.points[keep]).query(self.points[~keep])[0].max())
        gap = max(0.0, 2.0 * (far - self.radius))
        return self._with(keep, f"voxel_downsample({size:g} m): removed {removed:,} of {len(self):,}; every removed "
                                f"point within {far * 1000:.1f} mm of a kept one (gaps up to {gap * 1000:.1f} mm)",
                          gap)

    def crop(self, centre=(0.0, 0.0, 0.0), radius: float = 1.19) -> PointCloud:
        """The points within `radius` metres of `centre` (default: VAMP's 1.19 m around the base,
        the Panda's reach with margin; `crop_to_reach` takes a robot's own)."""
        try:
            c = real_array(centre, "crop", "centre")
        except CloudError:
            c = np.full(0, np.nan)
        if c.shape != (3,) or not np.isfinite(c).all() or not is_real(radius) or not 0 < radius < math.inf:
            raise CloudError(f"crop: centre must be 3 finite numbers and radius a positive number (metres), got "
                             f"{centre!r}, {radius!r}")
        keep = np.linalg.norm(self.points - c, axis=1) <= radius
        return self._with(keep, f"crop({radius:g} m around {c.tolist()}): removed {len(self) - int(keep.sum()):,} of "
                                f"{len(self):,}")

    def crop_box(self, lower, upper) -> PointCloud:
        """The points inside the axis-aligned box [lower, upper] (base frame)."""
        try:
            lo, hi = real_array(lower, "crop_box", "lower"), real_array(upper, "crop_box", "upper")
        except CloudError:
            lo = hi = np.zeros(0)
        if lo.shape != (3,) or hi.shape != (3,) or not np.isfinite(lo).all() or not np.isfinite(hi).all() or not (
                lo < hi).all():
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
    def load(cls, path: str | os.PathLike, radius: float = POINT_RADIUS, name: str | None = None,
             drop_nonfinite: bool = False) -> PointCloud:
        """A cloud from a `.npy` (an (N, 3) array of real numbers, metres), `.ply` or `.pcd` file
        (their vertices' x, y, z), in the robot's base frame. A file is read whole or refused: a PLY
        or PCD whose rows are fewer or more than its header says, a PLY with faces (a mesh: its
        corners alone are no obstacle), a bool or complex array. drop_nonfinite: drop the points
        that are NaN or inf (an organized cloud's placeholders for pixels without depth, as ROS
        and PCL write them), noting how many; by default they are refused."""
        if not isinstance(path, (str, os.PathLike)):
            raise CloudError(f"PointCloud.load: path must be a file name, got {type(path).__name__} {path!r}")
        if not isinstance(drop_nonfinite, bool):
            raise CloudError(f"PointCloud.load: drop_nonfinite must be True or False, got {drop_nonfinite!r}")
        path = Path(path)
        if path.suffix.lower() not in CLOUD_SUFFIXES:
            raise CloudError(f"{path}: a cloud file must end in one of {CLOUD_SUFFIXES}, got {path.suffix!r}")
        if path.is_dir():
            raise CloudError(f"{path}: is a folder, not a cloud file")
        if not path.is_file():
            raise CloudError(f"{path}: no such file")
        suffix = path.suffix.lower()
        try:
            if suffix == ".npy":
                points = real_array(np.load(path, allow_pickle=False), str(path), "the array")
            elif suffix == ".ply":
                points = _read_ply(path)
            else:
                points = _read_pcd(path)
        except CloudError:
            raise
        except Exception as e:  # a reader's own complaint about a damaged file
            raise CloudError(f"{path}: not a readable {suffix} point cloud: {e}") from None
        notes = [f"read {path.name}"]
        if drop_nonfinite and np.ndim(points) == 2:
            bad = ~np.isfinite(points).all(axis=1)
            if bad.all():
                raise CloudError(f"{path}: every one of its {len(points):,} points is NaN or inf")
            points = points[~bad]
            notes.append(f"dropped {int(bad.sum()):,} points that are NaN or inf (drop_nonfinite)")
        try:
            return cls(points, radius, path.stem if name is None else name, tuple(notes))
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
        robot's base frame (None: the identity).

        The points only: the space behind them is unknown, not free, and is not in this cloud
        (its notes say so); armfilter.scenes.depth.depth_clouds gives the points and the unknown
        space, as `armfilter plan --depth` plans by default."""
        cloud = DepthView.from_image(depth, fx, fy, cx, cy, camera_pose, depth_scale, max_depth, name).cloud(radius)
        return replace(cloud, notes=cloud.notes + (POINTS_ONLY,))


def _positive(label: str, v) -> float:
    if not is_real(v) or not (math.isfinite(v) and v > 0):
        raise CloudError(f"depth image: {label} must be a positive number, got {float(v) if is_real(v) else v!r}")
    return float(v)


@dataclass(frozen=True, eq=False)
class DepthView:
    """One depth image in metres along the optical axis (H, W; 0 or NaN: no return), pinhole
    intrinsics in pixels, the camera's pose (OpenCV frame: x right, y down, z forward) in the
    robot's base frame, the range beyond which nothing is measured, and the pixels to see through."""

    depth: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    pose: np.ndarray
    max_depth: float = 10.0
    name: str = "depth"
    see_through: np.ndarray | None = None
    """(H, W) bool: pixels whose surface and shadow are not obstacles (what a self filter removed)."""
    notes: tuple[str, ...] = field(default=())

    @classmethod
    def from_image(cls, depth, fx: float, fy: float, cx: float, cy: float, camera_pose=None,
                   depth_scale: float = 1.0, max_depth: float = 10.0, name: str = "depth") -> DepthView:
        """A view from an image in units of depth_scale metres (a 16-bit PNG in millimetres: 0.001)
        or a `.npy` / 16-bit `.png` file; every input checked, nothing read in part: a negative
        depth is refused (no camera measures one; a signed image is a wrong format or scale)."""
        if isinstance(depth, (str, os.PathLike)):
            depth = read_depth_image(depth)
        d = real_array(depth, "depth image", "depths")
        if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1:
            raise CloudError(f"depth image: must be a 2-D array of numbers (H, W), got shape {d.shape}")
        fx, fy, scale, max_depth = (_positive(k, v) for k, v in (("fx", fx), ("fy", fy), ("depth_scale", depth_scale),
                                                                  ("max_depth", max_depth)))
        for label, v in (("cx", cx), ("cy", cy)):
            if not is_real(v) or not math.isfinite(v):
                raise CloudError(f"depth image: {label} must be a finite number, got {float(v) if is_real(v) else v!r}")
        try:
            pose = np.eye(4) if camera_pose is None else real_array(camera_pose, "depth image", "camera_pose")
        except CloudError:
            raise CloudError(f"depth image: camera_pose must be a 4x4 matrix of numbers, got "
                             f"{type(camera_pose).__name__}") from None
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise CloudError(f"depth image: camera_pose must be a finite 4x4 matrix, got shape {pose.shape}")
        r = pose[:3, :3]
        rigid = np.allclose(r @ r.T, np.eye(3), atol=1e-6) and np.linalg.det(r) > 0
        if not rigid or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise CloudError("depth image: camera_pose must be a rigid transform (a rotation and a translation)")
        if np.abs(pose[:3, 3]).max() > MAX_CLOUD_DISTANCE:
            raise CloudError(f"depth image: the camera lies farther than {MAX_CLOUD_DISTANCE:g} m from the base")
        negative = d < 0
        if negative.any():
            v, u = np.argwhere(negative)[0]
            raise CloudError(f"depth image: {int(negative.sum()):,} of {d.size:,} pixels have a negative depth (the "
                             f"first at row {v}, column {u}: {d[v, u]:g}); a depth camera measures none: is the "
                             f"image signed, or in another format?")
        z = d * scale
        return cls(z, fx, fy, float(cx), float(cy), pose, max_depth, name)

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    def measured(self) -> np.ndarray:
        """(H, W) bool: the pixels with a surface in (0, max_depth], not seen through."""
        z = self.depth
        with np.errstate(invalid="ignore"):
            seen = np.isfinite(z) & (z > 0) & (z <= self.max_depth)
        return seen if self.see_through is None else seen & ~self.see_through

    def pixel_points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) base-frame points of the pixels in `mask` (default: the measured ones), row by row."""
        v, u = np.nonzero(self.measured() if mask is None else mask)
        zs = self.depth[v, u]
        camera = np.stack([(u - self.cx) * zs / self.fx, (v - self.cy) * zs / self.fy, zs], axis=1)
        return camera @ self.pose[:3, :3].T + self.pose[:3, 3]

    def cloud(self, radius: float = POINT_RADIUS) -> PointCloud:
        """The measured points, each a ball of `radius`; the notes say how many pixels saw nothing."""
        seen = self.measured()
        if not seen.any():
            raise CloudError(f"depth image {self.name!r}: no pixel of {self.shape[0]}x{self.shape[1]} has a depth "
                             f"in (0, {self.max_depth:g}] m")
        with np.errstate(invalid="ignore"):
            beyond = int((np.isfinite(self.depth) & (self.depth > self.max_depth)).sum())
        through = 0 if self.see_through is None else int(self.see_through.sum())
        none = int((~seen).sum()) - beyond - through
        note = (f"from a {self.shape[1]}x{self.shape[0]} depth image: {int(seen.sum()):,} pixels measured, {none:,} "
                f"without a return, {beyond:,} beyond {self.max_depth:g} m" + (f", {through:,} seen through" if through
                                                                               else ""))
        return PointCloud(self.pixel_points(seen), radius, self.name, self.notes + (note,))

    def with_see_through(self, mask: np.ndarray, note: str) -> DepthView:
        """This view with the pixels in `mask` (H, W) seen through as well (their shadow freed)."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.shape:
            raise CloudError(f"with_see_through: expected a {self.shape} mask, got {mask.shape}")
        through = mask if self.see_through is None else mask | self.see_through
        return replace(self, see_through=through, notes=self.notes + (note,))

    def free_depths(self, no_return: float = 0.0) -> np.ndarray:
        """(H, W): how far along the optical axis each pixel saw free space: its depth; +inf where
        seen through or beyond max_depth (nothing within range); `no_return` where there was no
        return (0: nothing seen free; +inf: no constraint, the pixel outside the view)."""
        z = np.where(np.isfinite(self.depth), self.depth, 0.0)
        free = np.where(z > self.max_depth, np.inf, np.where(z > 0, z, no_return))
        if self.see_through is not None:
            free[self.see_through] = np.inf
        return free


def read_depth_image(path: str | os.PathLike) -> np.ndarray:
    """A depth image from a `.npy` file (any numeric (H, W) array) or a 16-bit grayscale `.png`
    (read with Pillow, as it is stored: scale it with from_depth_image's depth_scale)."""
    path = Path(path)
    if not path.is_file():
        raise CloudError(f"{path}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            return real_array(np.load(path, allow_pickle=False), str(path), "depths")
        if suffix == ".png":
            from PIL import Image

            with Image.open(path) as im:
                if im.mode == "L" or im.mode == "1" or im.mode == "P":
                    raise CloudError(f"{path}: an {'8' if im.mode != '1' else '1'}-bit PNG (mode {im.mode!r}) holds no "
                                     f"metric depth; a depth PNG is 16-bit single-channel (millimetres, say)")
                if im.mode not in ("I;16", "I;16B", "I;16L", "I"):
                    raise CloudError(f"{path}: a depth PNG must be single-channel (16-bit), got mode {im.mode!r}")
                return np.array(im)
    except CloudError:
        raise
    except Exception as e:
        raise CloudError(f"{path}: not a readable depth image: {e}") from None
    raise CloudError(f"{path}: a depth image must be .npy or .png, got {suffix!r}")


def _ply_header(raw: bytes, path: Path) -> tuple[str, dict[str, int], int]:
    """(format, {element: count}, the offset of the data) of a PLY file's header."""
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise CloudError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    fmt, counts = "", {}
    for line in raw[:end].decode("ascii", errors="replace").splitlines():
        words = line.split()
        if len(words) >= 2 and words[0] == "format":
            fmt = words[1]
        elif len(words) == 3 and words[0] == "element":
            try:
                counts[words[1]] = int(words[2])
            except ValueError:
                raise CloudError(f"{path}: PLY element {words[1]!r} has no count ({words[2]!r})") from None
    newline = raw.find(b"\n", end)
    return fmt, counts, (len(raw) if newline < 0 else newline + 1)


def _read_ply(path: Path) -> np.ndarray:
    """The vertices of a PLY file, read by trimesh, checked against the header's counts: trimesh
    reads an ASCII file with fewer rows than its header says without a word."""
    import trimesh

    raw = path.read_bytes()
    fmt, counts, offset = _ply_header(raw, path)
    if "vertex" not in counts:
        raise CloudError(f"{path}: the PLY file has no vertex element")
    faces = counts.get("face", 0) + counts.get("tristrips", 0)
    if faces:
        raise CloudError(f"{path}: the PLY file holds {faces:,} faces on its {counts['vertex']:,} vertices: a mesh, "
                         f"not a point cloud (as a cloud only its vertices would be obstacles, not the surface "
                         f"between them); sample its surface densely into points, or give its shape as primitives")
    if fmt == "ascii":
        rows = sum(1 for line in raw[offset:].splitlines() if line.strip())
        if rows != sum(counts.values()):
            raise CloudError(f"{path}: the PLY header says {sum(counts.values()):,} rows "
                             f"({', '.join(f'{k} {v:,}' for k, v in counts.items())}), the file has {rows:,}: "
                             f"truncated or extended")
    loaded = trimesh.load(path, file_type="ply", process=False)
    vertices = getattr(loaded, "vertices", None)
    if vertices is None:
        raise CloudError(f"{path}: the PLY file holds no vertices")
    if len(vertices) != counts["vertex"]:
        raise CloudError(f"{path}: the PLY header says {counts['vertex']:,} vertices, {len(vertices):,} were read: "
                         f"truncated")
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
    if "WIDTH" in header and "HEIGHT" in header and "POINTS" in header:
        try:
            area = int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
        except ValueError:
            raise CloudError(f"{path}: PCD WIDTH / HEIGHT are not integers") from None
        if area != n:
            raise CloudError(f"{path}: PCD WIDTH x HEIGHT is {area:,}, POINTS says {n:,}")
    if mode == "ascii":
        lines = [line for line in raw[offset:].decode("ascii").splitlines() if line.strip()]
        if len(lines) != n:
            raise CloudError(f"{path}: PCD POINTS says {n:,}, the file has {len(lines):,} rows: "
                             f"{'truncated' if len(lines) < n else 'extended'}")
        table = np.loadtxt(lines, ndmin=2)
        columns, col = {}, 0
        for f, c in zip(fields, counts):
            columns[f] = col
            col += c
        if table.shape[1] != col:
            raise CloudError(f"{path}: PCD rows hold {table.shape[1]} values, the fields {fields} {col}")
        return np.stack([table[:, columns[a]] for a in "xyz"], axis=1)
    if mode != "binary":
        raise CloudError(f"{path}: PCD DATA {mode!r} is not read (save it as ascii or binary)")
    try:
        dtype = np.dtype([(f, _PCD_TYPES[(t.upper(), s)], (c,)) if c > 1 else (f, _PCD_TYPES[(t.upper(), s)])
                          for f, s, t, c in zip(fields, sizes, types, counts)])
    except KeyError:
        raise CloudError(f"{path}: PCD field types {types} / sizes {sizes} are not numeric") from None
    if len(raw) - offset != n * dtype.itemsize:
        raise CloudError(f"{path}: PCD file is {'truncated' if len(raw) - offset < n * dtype.itemsize else 'extended'} "
                         f"({len(raw) - offset} bytes of data for {n} points of {dtype.itemsize} bytes)")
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
