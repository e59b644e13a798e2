"""Scenes of primitive obstacles in the robot base frame: the paper's generator, JSON, MoveIt YAML."""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.scenes.cloud import NO_RETURN_FREE, POINT_RADIUS, POINTS_ONLY, CloudError, PointCloud
from armfilter.scenes.geometry import boxes_overlap
from armfilter.util.io import write_json
from armfilter.util.numbers import is_real

KINDS = {"box": 3, "sphere": 1, "cylinder": 2}
"""Obstacle kinds and the length of their `size`: box full extents (x, y, z), sphere (radius,),
cylinder (radius, height) with its axis along the obstacle's z."""

PAPER_WORKSPACE = ((-1.3, -1.3, 0.0), (1.3, 1.3, 1.5))
"""Where `Scene.random` places obstacle centres (metres, base frame): a box around the arm's
reach (the Panda reaches about 0.86 m from its shoulder at z = 0.33)."""

BASE_KEEP_OUT = ((-0.15, -0.15, 0.0), (0.15, 0.15, 0.4))
"""A box around the base column that random obstacles may not intersect, so that no scene
buries the first joints (a scene in which every state collides teaches nothing)."""

MAX_OBSTACLE_SIZE = 100.0
"""Metres: the largest side, radius or height an obstacle may have. Beyond a sane range the
checker's arithmetic overflows (a box with sides 1e100 was silently ignored: 14% of states
reported colliding where all were); 100 m covers a floor or a wall of any robot cell."""
MAX_OBSTACLE_DISTANCE = 100.0
"""Metres: the farthest any coordinate of an obstacle's centre may lie from the robot's base."""


class SceneFormatError(ArmfilterError):
    """A scene or request file, or scene dictionary, that cannot be read; names file and field."""


def _numbers(raw) -> tuple[float, ...] | None:
    """raw as a tuple of floats, or None when it is not a sequence of real numbers (a string, a
    boolean or a nested list is not)."""
    if isinstance(raw, (str, bytes, dict)) or not hasattr(raw, "__iter__"):
        return None
    items = list(raw)
    if not all(is_real(v) for v in items):
        return None
    return tuple(float(v) for v in items)


@dataclass(frozen=True)
class Obstacle:
    """A static primitive: `kind` in KINDS, `size` as KINDS documents, pose in the base frame."""

    kind: str
    size: tuple[float, ...]
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w
    name: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise SceneFormatError(f"obstacle name must be a string, got {self.name!r}")
        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise SceneFormatError(f"obstacle {self.name!r}: kind {self.kind!r} is not one of {sorted(KINDS)}")
        for attr, length in (("size", KINDS[self.kind]), ("position", 3), ("orientation", 4)):
            raw = getattr(self, attr)
            value = _numbers(raw)
            if value is None or len(value) != length or not all(math.isfinite(v) for v in value):
                raise SceneFormatError(f"obstacle {self.name!r}: {attr} must be {length} finite numbers, got {raw!r}")
            object.__setattr__(self, attr, value)
        if min(self.size) <= 0 or max(self.size) > MAX_OBSTACLE_SIZE:
            raise SceneFormatError(f"obstacle {self.name!r}: size must be positive and at most {MAX_OBSTACLE_SIZE:g} m, "
                                   f"got {self.size}")
        if max(abs(v) for v in self.position) > MAX_OBSTACLE_DISTANCE:
            raise SceneFormatError(f"obstacle {self.name!r}: position must lie within {MAX_OBSTACLE_DISTANCE:g} m of the "
                                   f"base in x, y and z, got {self.position}")
        norm = math.sqrt(sum(v * v for v in self.orientation))
        if abs(norm - 1.0) > 1e-6:
            raise SceneFormatError(f"obstacle {self.name!r}: orientation is not a unit quaternion (norm {norm:.6g})")

    def rotation(self) -> np.ndarray:
        """The 3x3 rotation matrix of `orientation`."""
        return quaternion_to_matrix(self.orientation)

    def half_extents(self) -> np.ndarray:
        """Half sizes of the obstacle's bounding box in its own frame."""
        if self.kind == "box":
            return np.asarray(self.size) / 2
        if self.kind == "sphere":
            return np.full(3, self.size[0])
        return np.array([self.size[0], self.size[0], self.size[1] / 2])


@dataclass(frozen=True)
class Scene:
    """Obstacles, the workspace box, and link pairs the scene allows to touch (a MoveIt ACM)."""

    obstacles: tuple[Obstacle, ...]
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] = PAPER_WORKSPACE
    allowed_pairs: frozenset[frozenset[str]] = field(default_factory=frozenset)
    name: str = ""
    clouds: tuple[PointCloud, ...] = ()
    """Point clouds (armfilter.scenes.cloud.PointCloud): each point a ball of its cloud's radius."""

    def __post_init__(self):
        if not isinstance(self.obstacles, (tuple, list)) or not all(isinstance(o, Obstacle) for o in self.obstacles):
            raise SceneFormatError(f"scene {self.name!r}: obstacles must be a sequence of Obstacle, got "
                                   f"{self.obstacles!r:.80}")
        if isinstance(self.clouds, PointCloud):
            object.__setattr__(self, "clouds", (self.clouds,))
        if not isinstance(self.clouds, (tuple, list)) or not all(isinstance(c, PointCloud) for c in self.clouds):
            raise SceneFormatError(f"scene {self.name!r}: clouds must be a sequence of PointCloud, got "
                                   f"{self.clouds!r:.80}")
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        object.__setattr__(self, "clouds", tuple(self.clouds))
        from armfilter.scenes.cloud import MAX_CLOUD_POINTS  # read when the scene is made

        for c in self.clouds:
            if len(c) > MAX_CLOUD_POINTS:
                raise CloudError(f"scene {self.name!r}: cloud {c.name!r} has {len(c):,} points, more than "
                                 f"MAX_CLOUD_POINTS ({MAX_CLOUD_POINTS:,}); downsample it first "
                                 f"(PointCloud.voxel_downsample, armfilter plan --voxel)")

    # ------------------------------------------------------------------ clouds
    @classmethod
    def from_points(cls, points, radius: float = POINT_RADIUS, name: str = "cloud", obstacles=(), **kwargs) -> Scene:
        """A scene of one point cloud (points (N, 3) in the base frame, each a ball of `radius`
        metres), with `obstacles` beside it if given; validated as PointCloud is."""
        return cls(tuple(obstacles), clouds=(PointCloud(points, radius, name),), name=name, **kwargs)

    def with_cloud(self, cloud: PointCloud) -> Scene:
        """This scene with `cloud` added to its clouds."""
        if not isinstance(cloud, PointCloud):
            raise SceneFormatError(f"with_cloud: expected a PointCloud, got {type(cloud).__name__}")
        return replace(self, clouds=self.clouds + (cloud,))

    def describe(self) -> dict:
        """What a certificate in this scene is made against: the primitives by kind, meshes (none
        yet), each cloud of measured points and each of unknown space (points, radius, the filters'
        notes), and warnings where what was given may be less than the cell (a depth image's
        points without the unknown space behind them)."""
        kinds = {}
        for ob in self.obstacles:
            kinds[ob.kind] = kinds.get(ob.kind, 0) + 1
        warnings = [f"cloud {c.name!r}: the space behind a depth image's points is not in the scene"
                    for c in self.clouds if POINTS_ONLY in c.notes]
        warnings += [f"cloud {c.name!r}: its {NO_RETURN_FREE}" for c in self.clouds if NO_RETURN_FREE in c.notes]
        return {"scene": self.name, "primitives": kinds, "meshes": 0,
                "clouds": [c.describe() for c in self.clouds if c.kind == "points"],
                "unknown_space": [c.describe() for c in self.clouds if c.kind == "unknown"],
                "warnings": warnings}

    @property
    def n_points(self) -> int:
        """The points of all the scene's clouds."""
        return sum(len(c) for c in self.clouds)

    # ------------------------------------------------------------------ generation
    @classmethod
    def random(cls, seed: int, workspace=PAPER_WORKSPACE, keep_out=BASE_KEEP_OUT) -> Scene:
        """The paper's generator: 8 boxes, 6 spheres and 3 walls, deterministic in `seed`.

        Boxes: sides uniform in [0.01, 0.5] m, uniformly random orientation. Spheres: radius
        uniform in [0.01, 0.3] m. Walls: 1.6 x 1.6 m, thickness uniform in [0.01, 0.12] m,
        random yaw, standing on the floor z = 0. Centres uniform in `workspace`; an obstacle
        that intersects the `keep_out` box (None: no keep-out) is drawn again.
        """
        rng = np.random.default_rng(seed)
        lo, hi = np.asarray(workspace[0], float), np.asarray(workspace[1], float)

        def draw(make):
            for _ in range(10_000):
                ob = make()
                if keep_out is None or not obstacle_overlaps_box(ob, *keep_out):
                    return ob
            raise ArmfilterError(f"could not place an obstacle outside the keep-out box {keep_out}")

        def box():
            return Obstacle("box", tuple(rng.uniform(0.01, 0.5, 3)), tuple(rng.uniform(lo, hi)),
                            tuple(random_quaternion(rng)))

        def sphere():
            return Obstacle("sphere", (rng.uniform(0.01, 0.3),), tuple(rng.uniform(lo, hi)))

        def wall():
            thickness, yaw = rng.uniform(0.01, 0.12), rng.uniform(0.0, math.pi)
            xy = rng.uniform(lo[:2], hi[:2])
            return Obstacle("box", (thickness, 1.6, 1.6), (xy[0], xy[1], 0.8),
                            (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))

        obstacles = [draw(box) for _ in range(8)] + [draw(sphere) for _ in range(6)] + [draw(wall) for _ in range(3)]
        names = [f"box{i}" for i in range(8)] + [f"sphere{i}" for i in range(6)] + [f"wall{i}" for i in range(3)]
        obstacles = tuple(Obstacle(o.kind, o.size, o.position, o.orientation, n) for o, n in zip(obstacles, names))
        return cls(obstacles, (tuple(lo.tolist()), tuple(hi.tolist())), name=f"random-{seed}")

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        out = {
            "name": self.name,
            "workspace": [list(self.workspace[0]), list(self.workspace[1])],
            "allowed_pairs": sorted(sorted(p) for p in self.allowed_pairs),
            "obstacles": [{k: list(v) if isinstance(v, tuple) else v for k, v in asdict(o).items()}
                          for o in self.obstacles],
        }
        if self.clouds:
            out["clouds"] = [{"name": c.name, "radius": c.radius, "points": np.asarray(c.points).tolist(),
                              **({"kind": c.kind} if c.kind != "points" else {})} for c in self.clouds]
        return out

    @classmethod
    def from_dict(cls, data: dict, source: str = "scene") -> Scene:
        """A scene from its JSON form (to_dict); SceneFormatError names the field at fault."""
        if not isinstance(data, dict):
            raise SceneFormatError(f"{source}: a scene must be a JSON object with 'obstacles', got {type(data).__name__}")
        unknown = sorted(set(data) - SCENE_FIELDS)
        if unknown:
            raise SceneFormatError(f"{source}: unknown field(s) {unknown}; a scene has {sorted(SCENE_FIELDS)}")
        if "obstacles" not in data:
            raise SceneFormatError(f"{source}: missing field 'obstacles'")
        if not isinstance(data["obstacles"], list):
            raise SceneFormatError(f"{source}: 'obstacles' must be a list of obstacles, got {data.get('obstacles')!r}")
        obstacles = tuple(_obstacle_from_dict(o, f"{source}: obstacles[{i}]") for i, o in enumerate(data["obstacles"]))
        ws = data.get("workspace", PAPER_WORKSPACE)
        corners = [_numbers(c) for c in ws] if isinstance(ws, (list, tuple)) and len(ws) == 2 else None
        if corners is None or any(c is None or len(c) != 3 for c in corners):
            raise SceneFormatError(f"{source}: workspace must be two corners of 3 numbers each, got {ws!r}")
        pairs = data.get("allowed_pairs", [])
        if not isinstance(pairs, list) or not all(
                isinstance(p, list) and len(p) == 2 and all(isinstance(n, str) for n in p) and p[0] != p[1]
                for p in pairs):
            raise SceneFormatError(f"{source}: allowed_pairs must be a list of pairs of two different link names")
        if not isinstance(data.get("name", ""), str):
            raise SceneFormatError(f"{source}: name must be a string, got {data['name']!r}")
        clouds = data.get("clouds", [])
        if not isinstance(clouds, list):
            raise SceneFormatError(f"{source}: clouds must be a list of clouds, got {type(clouds).__name__}")
        made = []
        for i, c in enumerate(clouds):
            if not isinstance(c, dict) or "points" not in c or set(c) - {"name", "radius", "points", "kind"}:
                raise SceneFormatError(f"{source}: clouds[{i}] must be an object with points (and radius, name, kind)")
            try:
                made.append(PointCloud(c["points"], c.get("radius", POINT_RADIUS), c.get("name", ""),
                                       kind=c.get("kind", "points")))
            except CloudError as e:
                raise SceneFormatError(f"{source}: clouds[{i}]: {e}") from None
        return cls(obstacles, (corners[0], corners[1]), frozenset(frozenset(p) for p in pairs), data.get("name", ""),
                   tuple(made))

    def save(self, path: str | os.PathLike) -> None:
        """Write as JSON (to a temporary name, then renamed)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> Scene:
        try:
            data = json.loads(Path(path).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SceneFormatError(f"{path}: not valid JSON: {e}") from None
        return cls.from_dict(data, str(path))

    # ------------------------------------------------------------------ MoveIt


SCENE_FIELDS = {"name", "workspace", "allowed_pairs", "obstacles", "clouds"}
OBSTACLE_FIELDS = {"kind": True, "size": True, "position": True, "orientation": False, "name": False}
"""An obstacle's JSON fields, and whether each is required."""


def _obstacle_from_dict(entry, where: str) -> Obstacle:
    if not isinstance(entry, dict):
        raise SceneFormatError(f"{where}: an obstacle must be an object with kind, size and position, got {entry!r}")
    missing = [k for k, required in OBSTACLE_FIELDS.items() if required and k not in entry]
    unknown = sorted(set(entry) - set(OBSTACLE_FIELDS))
    if missing or unknown:
        problem = f"missing field(s) {missing}" if missing else f"unknown field(s) {unknown}"
        raise SceneFormatError(f"{where}: {problem}; an obstacle has {list(OBSTACLE_FIELDS)}")
    try:
        return Obstacle(**entry)
    except SceneFormatError as e:
        raise SceneFormatError(f"{where}: {e}") from None


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed unit quaternion (x, y, z, w) with w >= 0 (Shoemake)."""
    u1, u2, u3 = rng.uniform(0.0, 1.0, 3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    q = np.array([a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2),
                  b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)])
    return -q if q[3] < 0 else q


def quaternion_to_matrix(q) -> np.ndarray:
    """The rotation matrix of quaternion q (x, y, z, w; normalised here), in Python floats: numpy
    scalars made it ~7 us a call, a third of switching a checker to a MotionBenchMaker scene."""
    x, y, z, w = (float(v) for v in q)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def obstacle_overlaps_box(ob: Obstacle, lo, hi) -> bool:
    """Whether an obstacle intersects the axis-aligned box [lo, hi] (cylinders by their bounding box)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = np.asarray(ob.position)
    if ob.kind == "sphere":
        nearest = np.clip(centre, lo, hi)
        return float(np.linalg.norm(centre - nearest)) < ob.size[0]
    box_centre, box_half = (lo + hi) / 2, (hi - lo) / 2
    return bool(boxes_overlap(centre, ob.rotation(), ob.half_extents(), box_centre, np.eye(3), box_half))
