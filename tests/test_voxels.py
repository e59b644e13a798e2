import numpy as np
import pybullet as pb
import pytest
import torch
from conftest import mbm_dir

from armfilter.errors import ArmfilterError
from armfilter.exact.checker import FREE_DEPTH, PybulletWorld
from armfilter.network import FeatureBuilder, FeatureLayout, LayoutMismatchError
from armfilter.network.voxels import VoxelGrid, VoxelIndexError
from armfilter.scenes import Obstacle, Scene, read_scene

MBM = mbm_dir()


def scenes():
    axis = np.array([0.2, -0.3, 0.4, 0.843])  # a rotation about a skew axis (x, y, z, w)
    tilted = tuple(axis / np.linalg.norm(axis))
    kinds = Scene((Obstacle("box", (0.3, 0.1, 0.2), (0.5, 0.1, 0.4), tilted, name="box"),
                   Obstacle("sphere", (0.12,), (0.3, -0.4, 0.6), name="sphere"),
                   Obstacle("cylinder", (0.08, 0.4), (-0.4, 0.3, 0.5), tilted, name="cylinder")), name="kinds")
    out = [kinds, Scene.random(0), Scene.random(1)]
    if MBM is not None:
        out += [read_scene(MBM / fam / "scene0002.yaml") for fam in ("box", "bookshelf_tall", "table_pick")]
    return out


def direct_probe(robot, scene, centres, radius, clearance=-FREE_DEPTH):
    """Reference: a pybullet probe sphere at each centre, closest points to obstacles and base
    within `clearance`."""
    world = PybulletWorld(robot, scene)
    cid = world.client
    probe = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=cid),
                               physicsClientId=cid)
    targets = [(oid, -1) for oid in world.obstacle_ids] + [(world.robot_id, world.link_index[n]) for n in robot.base_links]
    out = np.full(len(centres), -clearance)
    for m, c in enumerate(np.asarray(centres).tolist()):
        pb.resetBasePositionAndOrientation(probe, c, [0, 0, 0, 1], physicsClientId=cid)
        for body, link in targets:
            for p in pb.getClosestPoints(probe, body, clearance, linkIndexB=link, physicsClientId=cid):
                out[m] = max(out[m], -p[8])
    world.close()
    return out


@pytest.mark.parametrize("scene, clearance", [(s, -FREE_DEPTH) for s in scenes()] + [(scenes()[-1], 0.05)],
                         ids=lambda v: v.name if isinstance(v, Scene) else f"clearance{v}")
def test_patch_values_equal_direct_probes(panda, scene, clearance):
    grid = VoxelGrid(panda, scene, clearance=clearance)
    builder = FeatureBuilder(panda, grid)
    q = panda.sample(60, 3)
    x = builder(q)
    rng = np.random.default_rng(0)
    picks, centres = [], []
    layout = builder.layout
    for k in range(len(q)):
        for b, (size, start) in enumerate(zip(layout.patch_sizes, layout.offsets)):
            origin = x[k, start + 7:start + 10]
            for flat in rng.choice(size**3, 4, replace=False):
                i, j, m = np.unravel_index(flat, (size,) * 3)  # x-major: x outermost, z innermost
                picks.append(x[k, start + 10 + flat])
                centres.append(origin + np.array([i, j, m]) * grid.resolution)
    # Make sure the comparison covers colliding and near-miss voxels, not only free space.
    corner_values = grid.array[~np.isnan(grid.array)]
    assert (corner_values > 0).any()
    reference = direct_probe(panda, scene, np.array(centres), grid.probe_radius, clearance)
    assert np.abs(np.array(picks) - reference).max() < 1e-3
    if clearance > -FREE_DEPTH:  # the band the clearance adds is sampled too
        assert ((reference < FREE_DEPTH - 0.005) & (reference > -clearance + 0.005)).sum() > 20


def test_a_clearance_keeps_the_distances_the_default_floors(panda):
    """Where the default grid reads more than -0.01 both grids agree; below it the wider one
    keeps the probe's distance down to its own floor."""
    scene = Scene.random(1)
    index = np.random.default_rng(2).integers(-25, 26, size=(20000, 3))
    narrow = VoxelGrid(panda, scene).values(index)
    wide_grid = VoxelGrid(panda, scene, clearance=0.05)
    wide = wide_grid.values(index)
    above = narrow > FREE_DEPTH
    assert above.sum() > 100 and np.array_equal(wide[above], narrow[above])
    assert wide.min() == wide_grid.free_value == np.float32(-0.05)
    assert np.all(wide[~above] <= np.float32(FREE_DEPTH)) and ((wide > -0.05) & ~above).sum() > 100
    with pytest.raises(ArmfilterError, match="clearance must be in"):
        VoxelGrid(panda, scene, clearance=0.0)


@pytest.mark.parametrize("scene", scenes(), ids=lambda s: s.name)
def test_analytic_grid_agrees_with_pybullet_probes(panda, scene):
    rng = np.random.default_rng(1)
    # Probe centres on and around obstacle surfaces and the base, where the two could disagree.
    centres = np.concatenate([rng.normal(o.position, 0.1 + max(o.size) / 2, size=(500, 3)) for o in scene.obstacles]
                             + [rng.normal([0, 0, 0.1], 0.15, size=(150, 3))])
    fast = VoxelGrid(panda, scene).probe_depths(centres)
    slow = VoxelGrid(panda, scene, method="pybullet").probe_depths(centres)
    assert ((slow > FREE_DEPTH) & (slow <= 0)).sum() > 20 and (slow > 0).sum() > 20
    assert np.abs(fast - slow).max() < 1e-3
    index = np.array([[0, 0, 1], [5, -3, 4], [-2, 7, 0]])  # and on the lattice, through the cache
    assert np.abs(VoxelGrid(panda, scene).values(index) - VoxelGrid(panda, scene, method="pybullet").values(index)).max() < 1e-3


def test_layout_per_body_and_the_papers_1854_for_arms_with_a_tool(any_robot):
    """Per body its pose (7), its patch's origin (3) and the patch's values; the paper's 1854
    inputs for the 8-body arms (7 links and a tool), 1501 for the 7-body KUKA iiwa."""
    grid = VoxelGrid(any_robot, Scene(()))
    layout = FeatureBuilder(any_robot, grid).layout
    assert len(layout.patch_sizes) == len(any_robot.bodies)
    assert layout.dim == sum(10 + s ** 3 for s in layout.patch_sizes)
    assert layout.dim == {"panda": 1854, "xarm7": 1854, "kuka_iiwa": 1501}[any_robot.name]
    if len(any_robot.bodies) == 8:
        assert sorted(layout.patch_sizes) == [3, 5, 5, 5, 7, 7, 7, 7]
    assert layout.offsets[0] == 0
    assert all(b - a == d for a, b, d in zip(layout.offsets, layout.offsets[1:], layout.body_dims))
    assert layout.offsets[-1] + layout.body_dims[-1] == layout.dim


def test_features_pose_origin_and_x_major_patch(panda):
    scene = Scene.random(4)
    grid = VoxelGrid(panda, scene)
    builder = FeatureBuilder(panda, grid)
    q = panda.sample(20, 5)
    x = builder(q)
    poses = panda.fk(q)
    for b, (size, start) in enumerate(zip(builder.layout.patch_sizes, builder.layout.offsets)):
        assert np.allclose(x[:, start:start + 7], poses[:, b], atol=1e-6)
        origin = x[:, start + 7:start + 10]
        centre_voxel = origin + (size - 1) // 2 * grid.resolution
        assert np.abs(poses[:, b, :3] - centre_voxel).max() <= grid.resolution / 2 + 1e-6
        corner = np.rint(origin / grid.resolution).astype(int)
        r = np.arange(size)
        cells = corner[:, None, :] + np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(1, -1, 3)
        assert np.array_equal(x[:, start + 10:start + 10 + size**3], grid.values(cells))


def test_cache_counts_probes_and_scene_change_clears_it(panda):
    grid = VoxelGrid(panda, Scene.random(0))
    builder = FeatureBuilder(panda, grid)
    q = panda.sample(256, 6)
    first = builder(q)
    probes = grid.probes
    assert 0 < probes == grid.computed()
    assert probes < 256 * (1854 - 80)  # shared voxels are probed once
    again = builder(q)
    assert grid.probes == probes and np.array_equal(first, again)
    grid.scene = Scene.random(1)
    assert grid.computed() == 0
    changed = builder(q)
    assert grid.probes > probes and not np.array_equal(first, changed)


def test_out_of_range_indices_raise(panda):
    grid = VoxelGrid(panda, Scene(()), max_index=10)
    with pytest.raises(VoxelIndexError, match=r"outside the grid's range \[-10, 10\]"):
        grid.values([[11, 0, 0]])
    with pytest.raises(VoxelIndexError):
        grid.blocks([[8, 0, 0]], 5)  # its last voxel, 12, is outside
    assert grid.blocks([[6, 0, 0]], 5).shape == (1, 5, 5, 5)


def test_features_are_deterministic_and_torch_matches_numpy(panda):
    scene = Scene((Obstacle("box", (0.3, 0.3, 0.3), (0.5, 0.0, 0.3)),))
    q = panda.sample(128, 7)
    a = FeatureBuilder(panda, VoxelGrid(panda, scene))(q)
    b = FeatureBuilder(panda, VoxelGrid(panda, scene))(q)
    t = FeatureBuilder(panda, VoxelGrid(panda, scene))(torch.as_tensor(q))
    assert a.dtype == np.float32 and a.shape == (128, 1854)
    assert np.array_equal(a, b) and torch.is_tensor(t) and np.array_equal(t.numpy(), a)
    assert (a > 0).any()


def test_layout_mismatch_is_named(panda):
    layout = FeatureBuilder(panda, VoxelGrid(panda, Scene(()))).layout
    other = FeatureLayout.from_dict({**layout.to_dict(), "resolution": 0.05})
    with pytest.raises(LayoutMismatchError, match="resolution: 0.05 != expected 0.04"):
        layout.require(other)
    assert FeatureLayout.from_dict(layout.to_dict()) == layout
    stored_before_clearance = {k: v for k, v in layout.to_dict().items() if k != "clearance"}
    assert FeatureLayout.from_dict(stored_before_clearance) == layout  # what it was made with
    wide = FeatureLayout.for_robot(panda, clearance=0.05)
    with pytest.raises(LayoutMismatchError, match="clearance: 0.05 != expected 0.01"):
        layout.require(wide)
    assert wide.grid(panda).clearance == 0.05
