"""The compiled prediction path against the reference (dense features + torch), for the shipped
MLP and a KAN head, serial and parallel, cold and warm grids; its pieces against oracles."""
import math

import numpy as np
import pytest
import torch
from conftest import mbm_dir

from armfilter.exact.checker import FREE_DEPTH
from armfilter.network import CollisionDepthNet, FeatureLayout, LayoutMismatchError, NetConfig, Prefilter, VoxelGrid
from armfilter.network.checkpoint import save_model
from armfilter.network.fastpath import PARALLEL_FROM, _matmul_serial, gelu_
from armfilter.scenes import Scene, read_scene


def scenes():
    out = [Scene.random(3), Scene.random(8)]
    root = mbm_dir()
    if root is not None:
        out.append(read_scene(root / "bookshelf_tall" / "scene0001.yaml"))
    return out


@pytest.mark.parametrize("threads", [1, 2])
def test_shipped_model_fast_path_equals_the_reference(any_robot, threads):
    prefilter = Prefilter.load(any_robot.name, robot=any_robot, precision="float32", threads=threads)
    for scene in scenes()[:2]:
        prefilter.set_scene(scene)
        q = any_robot.sample(700, 5)  # cold: voxels are computed on the way
        fast = prefilter.predict(q)
        reference = prefilter.predict_reference(q)
        assert np.abs(fast - reference).max() < 1e-5
        for n in (1, 3, 16, PARALLEL_FROM + 1):  # warm grid; a batch of n % 4 != 0 takes the matmul's tail
            assert np.abs(prefilter.predict(q[:n]) - reference[:n]).max() < 1e-5


def test_kan_head_fast_path_equals_the_reference(panda):
    torch.manual_seed(0)
    net = CollisionDepthNet(NetConfig(head="kan"))
    prefilter = Prefilter(net, panda)
    prefilter.set_scene(scenes()[-1])
    q = panda.sample(300, 1)
    reference = prefilter.predict_reference(q)
    assert np.abs(prefilter.predict(q) - reference).max() < 1e-5 * max(1.0, float(np.abs(reference).max()))


def test_a_model_with_a_wider_clearance_predicts_on_its_own_inputs(panda, tmp_path):
    """A checkpoint's layout decides the grid: saved with clearance 0.05, the loaded Prefilter
    reads a 0.05 grid, and its compiled path equals the reference on those inputs."""
    torch.manual_seed(2)
    net = CollisionDepthNet(NetConfig(head="mlp"))
    layout = FeatureLayout.for_robot(panda, clearance=0.05)
    save_model(tmp_path / "wide.pt", net, layout, panda)
    prefilter = Prefilter.load(tmp_path / "wide.pt")
    assert prefilter.grid.clearance == 0.05 and prefilter.features.layout == layout
    prefilter.set_scene(scenes()[-1])
    q = panda.sample(300, 4)
    reference = prefilter.predict_reference(q)
    assert np.abs(prefilter.predict(q) - reference).max() < 1e-5
    x = prefilter.features(q)
    assert ((x < FREE_DEPTH - 1e-4) & (x > -0.05 + 1e-4)).any()  # inputs in the band the clearance adds
    default = Prefilter(net, panda)
    default.set_scene(scenes()[-1])
    assert np.abs(default.predict(q) - reference).max() > 1e-4  # the grid matters: not the default's inputs
    small = FeatureLayout.for_robot(panda, patch_sizes=(3,) * 8)
    with pytest.raises(LayoutMismatchError, match="takes 1854 inputs, its layout has 296"):
        Prefilter(net, panda, layout=small)
    save_model(tmp_path / "small.pt", CollisionDepthNet(NetConfig(input_dim=small.dim, head="mlp")), small, panda)
    with pytest.raises(LayoutMismatchError, match=r"small.pt: the model was made for another input layout: patch_sizes"):
        Prefilter.load(tmp_path / "small.pt")  # the compiled path builds the default patches only


def test_gelu_and_matmul_against_torch():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 3, size=(7, 301)).astype(np.float32)
    x[0, :5] = [0.0, -8.0, 8.0, 1e-6, -1e-6]
    expected = torch.nn.functional.gelu(torch.from_numpy(x)).numpy()
    gelu_(x)
    assert np.abs(x - expected).max() < 2e-6
    grid = np.linspace(-6, 6, 1201, dtype=np.float32)[None].copy()
    gelu_(grid)
    exact = [0.5 * v * (1 + math.erf(v / math.sqrt(2))) for v in np.linspace(-6, 6, 1201, dtype=np.float32).tolist()]
    assert np.abs(grid[0] - np.array(exact)).max() < 2e-6  # the erf form, not the tanh approximation
    for n, k, m in [(1, 3, 5), (6, 256, 128), (9, 80, 256)]:  # blocks of 4 rows and 4 k, and their tails
        a = rng.normal(size=(n, k)).astype(np.float32)
        w = rng.normal(size=(k, m)).astype(np.float32)
        out = np.ones((n, m), dtype=np.float32)
        _matmul_serial(a, w, out)
        assert np.abs(out - (1 + a.astype(np.float64) @ w)).max() < 1e-3


@pytest.mark.parametrize("clearance", [-FREE_DEPTH, 0.05])
def test_not_free_bits_summarise_the_values(panda, clearance):
    """Bit i is clear exactly where value i is known free, after lazy fills and imports."""
    grid = VoxelGrid(panda, Scene.random(4), clearance=clearance)

    def check():
        values = grid.array.reshape(-1)
        bits = np.unpackbits(grid.not_free_bits.view(np.uint8), bitorder="little")[:values.size].astype(bool)
        assert np.array_equal(bits, ~(values == np.float32(-clearance)))

    check()
    rng = np.random.default_rng(0)
    grid.values(rng.integers(-30, 30, size=(4000, 3)))
    check()
    flat, values = grid.export_values()
    other = VoxelGrid(panda, Scene.random(4), clearance=clearance)
    other.import_values(flat, values)
    assert np.array_equal(other.not_free_bits, grid.not_free_bits)
    changed = values.copy()
    changed[: len(changed) // 2] = 0.05  # free voxels overwritten as colliding: their bits come back
    grid.import_values(flat, changed)
    check()
    grid.clear()
    check()


def test_warm_up_fills_what_planning_predictions_read(panda):
    """After warm_up, predictions of other uniform states compute no voxel (every patch lies in
    the box it filled), and they equal those of a cold grid that computes voxels as asked."""
    scene = scenes()[-1]
    warm, cold = (Prefilter.load("panda", robot=panda) for _ in range(2))
    for prefilter in (warm, cold):
        prefilter.set_scene(scene)
    assert warm.warm_up(states=4096, seed=0) > 0
    probes = warm.grid.probes
    q = panda.sample(2000, 11)
    predicted = warm.predict(q)
    assert warm.grid.probes == probes
    assert np.array_equal(predicted, cold.predict(q)) and cold.grid.probes > 0
