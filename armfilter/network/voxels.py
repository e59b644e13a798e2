"""A lazily filled, cached lattice of probe penetration depths against the static world.

The lattice is aligned to the robot base frame: voxel (i, j, k) is centred at
(i, j, k) * resolution, for indices in [-max_index, max_index] on each axis (the paper's
-75..75, i.e. +-3 m at 4 cm). Its value is the penetration depth of a probe sphere at the
voxel centre against the obstacles and the robot's base, floored at the grid's clearance c:
max(-c, -signed_distance(probe, world)), so -c is free by c or more. The default c = 0.01 m is
the exact checker's convention (FREE_DEPTH); a larger c keeps the distances of probes up to c
from an obstacle (a truncated signed distance field) at the price of fewer free voxels.

Values are computed the first time they are asked for, in batches, and cached in a dense array
(NaN marks a voxel not yet computed). Obstacles are primitives, so their part is the exact
analytic signed distance (probe radius minus the distance from the centre to the primitive);
the base is a mesh, measured with pybullet for the voxels near it. method="pybullet" measures
everything with pybullet probes instead (slow; the reference the analytic path is tested
against).
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from armfilter.errors import ArmfilterError
from armfilter.exact.bullet import pb
from armfilter.exact.checker import PybulletWorld
from armfilter.exact.depth import DEFAULT_CLEARANCE, checked_clearance
from armfilter.robots.model import Robot
from armfilter.scenes.scene import Scene

METHODS = ("analytic", "pybullet")
PRIMITIVES = ("box", "sphere", "cylinder")
"""Obstacle kinds in the order _deepest_probes numbers them."""


@numba.njit(cache=True, error_model="numpy")
def _deepest_probes(centres, radius, floor, kinds, sizes, positions, rotations, out):
    """out[m] = max(floor, max over obstacles of radius - signed_distance(centres[m], obstacle)),
    the exact signed distance (negative inside) of each primitive, in one compiled pass (tested
    against pybullet's probes): kinds index PRIMITIVES, sizes (n, 3) as Scene's KINDS (unused
    entries 0), rotations (n, 3, 3) each obstacle's rotation matrix."""
    for m in range(centres.shape[0]):
        deepest = floor
        for o in range(kinds.shape[0]):
            d0 = centres[m, 0] - positions[o, 0]
            d1 = centres[m, 1] - positions[o, 1]
            d2 = centres[m, 2] - positions[o, 2]
            r = rotations[o]
            x = d0 * r[0, 0] + d1 * r[1, 0] + d2 * r[2, 0]  # the point in the obstacle's frame
            y = d0 * r[0, 1] + d1 * r[1, 1] + d2 * r[2, 1]
            z = d0 * r[0, 2] + d1 * r[1, 2] + d2 * r[2, 2]
            if kinds[o] == 1:  # sphere
                sd = math.sqrt(x * x + y * y + z * z) - sizes[o, 0]
            else:
                if kinds[o] == 0:  # box
                    e0, e1, e2 = abs(x) - sizes[o, 0] / 2, abs(y) - sizes[o, 1] / 2, abs(z) - sizes[o, 2] / 2
                else:  # cylinder: radial and axial excess
                    e0, e1, e2 = math.sqrt(x * x + y * y) - sizes[o, 0], abs(z) - sizes[o, 1] / 2, -math.inf
                p0, p1, p2 = max(e0, 0.0), max(e1, 0.0), max(e2, 0.0)
                sd = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2) + min(max(e0, e1, e2), 0.0)
            deepest = max(deepest, radius - sd)
        out[m] = deepest


def probe_radius_for(resolution: float, probe_radius: float | None = None) -> float:
    """The probe sphere's radius: as given, or half a voxel."""
    return float(resolution / 2 if probe_radius is None else probe_radius)


def primitive_arrays(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The scene's obstacles as _deepest_probes takes them: kinds (index into PRIMITIVES), sizes
    (n, 3; unused entries 0), positions (n, 3) and rotation matrices (n, 3, 3)."""
    obstacles = scene.obstacles
    sizes = np.zeros((len(obstacles), 3))
    for o, ob in enumerate(obstacles):
        sizes[o, :len(ob.size)] = ob.size
    return (np.array([PRIMITIVES.index(ob.kind) for ob in obstacles], dtype=np.int64), sizes,
            np.array([ob.position for ob in obstacles], dtype=np.float64).reshape(-1, 3),
            np.array([ob.rotation() for ob in obstacles], dtype=np.float64).reshape(-1, 3, 3))


class VoxelIndexError(ArmfilterError, IndexError):
    """A voxel index outside the grid's range."""


class VoxelGrid:
    """Probe depths on a lattice of `resolution` metres, computed lazily and cached."""

    def __init__(self, robot: Robot, scene: Scene, resolution: float = 0.04, probe_radius: float | None = None,
                 max_index: int = 75, method: str = "analytic", clearance: float = DEFAULT_CLEARANCE):
        if method not in METHODS:
            raise ArmfilterError(f"method must be one of {METHODS}, got {method!r}")
        if not resolution > 0 or not max_index > 0:
            raise ArmfilterError(f"resolution and max_index must be positive, got {resolution}, {max_index}")
        self.robot = robot
        self.resolution = float(resolution)
        self.probe_radius = probe_radius_for(resolution, probe_radius)
        self.max_index = int(max_index)
        self.method = method
        self.clearance = checked_clearance(clearance)
        self.free_value = np.float32(-self.clearance)
        """The value of a voxel whose probe is free by `clearance` or more."""
        self.probes = 0
        """Number of voxel values computed so far (each one probe test)."""
        self._scene, self._primitives = scene, primitive_arrays(scene)
        self._trees = None
        self._world: PybulletWorld | None = None
        self._probe_id = None
        self.clear()

    @property
    def side(self) -> int:
        return 2 * self.max_index + 1

    @property
    def scene(self) -> Scene:
        return self._scene

    @scene.setter
    def scene(self, scene: Scene) -> None:
        """A new scene empties the cache."""
        if scene != self._scene:
            self._scene, self._primitives = scene, primitive_arrays(scene)
            self._trees = None
            if self.method == "pybullet":
                self._close_world()
            self.clear()

    def clear(self) -> None:
        """Forget every computed value."""
        self._values = np.full((self.side,) * 3, np.nan, dtype=np.float32)
        self._not_free = np.full((self._values.size + 63) // 64, np.uint64(2**64 - 1), dtype=np.uint64)
        self._complete: dict[int, np.ndarray] = {}  # block size -> blocks known to be fully computed

    def computed(self) -> int:
        """Number of voxels holding a value."""
        return int(np.count_nonzero(~np.isnan(self._values)))

    def export_values(self) -> tuple[np.ndarray, np.ndarray]:
        """The computed part of the cache: flat positions (int32, ascending) and their values."""
        flat = np.flatnonzero(~np.isnan(self._values)).astype(np.int32)
        return flat, self._values.reshape(-1)[flat].copy()

    def import_values(self, flat: np.ndarray, values: np.ndarray) -> None:
        """Put values computed earlier for this grid's scene (see `export_values`) into the cache."""
        flat = np.asarray(flat)
        if flat.shape != np.shape(values) or flat.ndim != 1 or (flat.size and (flat.min() < 0 or flat.max() >= self._values.size)):
            raise ArmfilterError(f"voxel values do not fit a grid of side {self.side}")
        self._store(flat, np.asarray(values, dtype=np.float32))

    # -------------------------------------------------------------- indices
    def index_of(self, points: np.ndarray) -> np.ndarray:
        """Lattice indices (..., 3) int64 of the voxels that contain `points` (..., 3)."""
        return np.rint(np.asarray(points, dtype=np.float64) / self.resolution).astype(np.int64)

    def centres(self, index: np.ndarray) -> np.ndarray:
        """Base-frame centres (..., 3) of lattice indices (..., 3)."""
        return np.asarray(index, dtype=np.float64) * self.resolution

    def _check_range(self, lo: np.ndarray, hi: np.ndarray) -> None:
        m = self.max_index
        if lo.size and (lo.min() < -m or hi.max() > m):
            bad = np.argwhere((lo < -m) | (hi > m))[0][:-1]
            raise VoxelIndexError(
                f"voxel index {lo[tuple(bad)].tolist()} (block up to {hi[tuple(bad)].tolist()}) is outside the grid's "
                f"range [-{m}, {m}] ({m * self.resolution:.2f} m from the base at {self.resolution} m)"
            )

    # -------------------------------------------------------------- values
    def values(self, index) -> np.ndarray:
        """Float32 values at lattice indices (..., 3), computing the missing ones."""
        index = np.asarray(index, dtype=np.int64)
        self._check_range(index, index)
        flat = self._flat(index + self.max_index).ravel()
        self._fill(flat)
        return self._values.reshape(-1)[flat].reshape(index.shape[:-1])

    def blocks(self, corners, size: int) -> np.ndarray:
        """(N, size, size, size) values of the cubes whose first voxels are at `corners` (N, 3).

        Axis order x, y, z, so a C-order flatten is x-major (z innermost).
        """
        a = self.prepare_blocks(corners, size)
        return sliding_window_view(self._values, (size, size, size))[a[:, 0], a[:, 1], a[:, 2]]

    def prepare_blocks(self, corners, size: int) -> np.ndarray:
        """Compute what is missing of the cubes at lattice `corners` (N, 3); return their
        corners as indices (N, 3) into `array`."""
        corners = np.asarray(corners, dtype=np.int64)
        self._check_range(corners, corners + size - 1)
        a = corners + self.max_index
        complete = self._complete.get(size)
        if complete is None:
            complete = self._complete[size] = np.zeros((self.side,) * 3, dtype=bool)
        todo = ~complete[a[:, 0], a[:, 1], a[:, 2]]
        if todo.any():
            starts = self._flat(a[todo])
            r = np.arange(size)
            offsets = self._flat(np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3))
            self._fill((starts[:, None] + offsets[None, :]).ravel())
            complete.reshape(-1)[starts] = True
        return a

    @property
    def array(self) -> np.ndarray:
        """The dense (side, side, side) value cache, read-only; NaN where not computed."""
        view = self._values.view()
        view.flags.writeable = False
        return view

    @property
    def not_free_bits(self) -> np.ndarray:
        """Bit i (word i // 64, bit i % 64) of this uint64 array is set unless the voxel at flat
        position i of `array` is known to be free (`free_value`): a 1/32 size summary of `array`
        that lets a reader skip free rows without touching the values. Read-only."""
        view = self._not_free.view()
        view.flags.writeable = False
        return view

    def _store(self, flat: np.ndarray, values: np.ndarray) -> None:
        """Write values at distinct flat positions and keep not_free_bits in step."""
        self._values.reshape(-1)[flat] = values
        free = values == self.free_value
        word, bit = flat >> 6, np.uint64(1) << (flat & 63).astype(np.uint64)
        np.bitwise_and.at(self._not_free, word[free], ~bit[free])
        np.bitwise_or.at(self._not_free, word[~free], bit[~free])

    def _flat(self, a: np.ndarray) -> np.ndarray:
        """Flat positions in the value array of array indices a (..., 3) (each in [0, side))."""
        return (a[..., 0] * self.side + a[..., 1]) * self.side + a[..., 2]

    def _fill(self, flat: np.ndarray) -> None:
        """Compute the voxels among flat positions `flat` (repeats allowed) that have no value yet."""
        store = self._values.reshape(-1)
        missing = flat[np.isnan(store[flat])]
        if missing.size == 0:
            return
        if missing.size > 16384:  # many: deduplicate with a mask, cheaper than sorting
            wanted = np.zeros(store.shape, dtype=bool)
            wanted[missing] = True
            missing = np.flatnonzero(wanted)
        else:
            missing = np.unique(missing)
        index = np.stack(np.unravel_index(missing, self._values.shape), axis=-1) - self.max_index
        self._store(missing, self.probe_depths(self.centres(index)).astype(np.float32))
        self.probes += int(missing.size)

    # -------------------------------------------------------------- probes
    def probe_depths(self, centres: np.ndarray) -> np.ndarray:
        """Depth of a probe sphere at each of `centres` (M, 3) against obstacles and the base."""
        r = self.probe_radius
        depth = np.full(len(centres), -self.clearance)
        near_base = np.ones(len(centres), dtype=bool)
        if self.method == "analytic":
            _deepest_probes(np.ascontiguousarray(centres, dtype=np.float64), r, -self.clearance, *self._primitives,
                            depth)
            box = self.robot.base_box
            reach = r + self.clearance + 0.02  # the clearance band, the probe and pybullet's margins
            near_base = (np.all(centres >= box[0] - reach, axis=-1) & np.all(centres <= box[1] + reach, axis=-1)
                         if box is not None else np.zeros(len(centres), dtype=bool))
        if self.scene.clouds:  # a ball of each cloud: the probe's depth into the nearest one
            depth = np.maximum(depth, self._cloud_depths(centres))
        if near_base.any():
            targets = self._base_targets()
            if self.method == "pybullet":
                targets += [(oid, -1) for oid in self._pybullet().obstacle_ids]
            depth[near_base] = np.maximum(depth[near_base], self._pybullet_probes(centres[near_base], targets))
        return depth

    def _cloud_depths(self, centres: np.ndarray) -> np.ndarray:
        """The probe's depth at `centres` into the balls of the scene's clouds: the probe's and a
        ball's radii less the distance to the nearest point (a k-d tree per cloud, scipy's, built on
        the first voxel asked for: a query of the voxels a plan needs, not a probe per voxel of the
        grid), floored at -clearance."""
        from scipy.spatial import cKDTree

        if self._trees is None:
            self._trees = [(cKDTree(np.asarray(c.points)), c.radius) for c in self.scene.clouds]
        out = np.full(len(centres), -self.clearance)
        reach = self.probe_radius + self.clearance
        for tree, radius in self._trees:
            d, _ = tree.query(centres, distance_upper_bound=reach + radius)
            out = np.maximum(out, np.where(np.isfinite(d), self.probe_radius + radius - d, -self.clearance))
        return out

    def _pybullet(self) -> PybulletWorld:
        """The probe's pybullet world: the robot alone (analytic), or with the obstacles."""
        if self._world is None:
            self._world = PybulletWorld(self.robot, self.scene if self.method == "pybullet" else Scene(()))
            shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=self.probe_radius, physicsClientId=self._world.client)
            self._probe_id = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape,
                                                basePosition=[0, 0, -100], physicsClientId=self._world.client)
        return self._world

    def _base_targets(self) -> list[tuple[int, int]]:
        world = self._pybullet()
        cid, rid = world.client, world.robot_id
        return [(rid, world.link_index[n]) for n in self.robot.base_links
                if pb.getCollisionShapeData(rid, world.link_index[n], physicsClientId=cid)]

    def _pybullet_probes(self, centres: np.ndarray, targets) -> np.ndarray:
        world = self._pybullet()
        cid, probe = world.client, self._probe_id
        out = np.full(len(centres), -self.clearance)
        for m, c in enumerate(centres.tolist()):
            pb.resetBasePositionAndOrientation(probe, c, [0, 0, 0, 1], physicsClientId=cid)
            for body, link in targets:
                for p in pb.getClosestPoints(probe, body, self.clearance, linkIndexB=link, physicsClientId=cid):
                    out[m] = max(out[m], -p[8])
        return out

    def _close_world(self) -> None:
        if self._world is not None:
            self._world.close()
        self._world, self._probe_id = None, None

    def close(self) -> None:
        self._close_world()
