import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from armfilter.data import Dataset, export_raw, read_raw
from armfilter.data.generation import MANIFEST, DatasetError, GenerationConfig, generate, shard_name
from armfilter.data.shards import ShardError, read_shard, sha256
from armfilter.errors import ArmfilterError
from armfilter.network import FeatureBuilder, LayoutMismatchError, VoxelGrid

CONFIG = GenerationConfig("panda", envs=6, states=48, seed=3)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    generate(CONFIG, out, workers=1, progress=False)
    return out


def checksums(folder):
    return {p.name: sha256(p) for p in sorted(folder.glob("shard-*.npz"))}


def test_shards_are_identical_for_any_worker_count(reference, tmp_path):
    generate(CONFIG, tmp_path, workers=2, progress=False)
    assert checksums(tmp_path) == checksums(reference)
    assert len(checksums(reference)) == CONFIG.envs


def test_rerun_repairs_only_what_is_broken(reference, tmp_path):
    for p in reference.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    (tmp_path / shard_name(1)).unlink()                                          # missing
    (tmp_path / shard_name(2)).write_bytes((tmp_path / shard_name(2)).read_bytes()[:500])  # truncated
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    del manifest["shards"]["4"]                                                  # renamed, not yet recorded
    (tmp_path / MANIFEST).write_text(json.dumps(manifest))
    (tmp_path / f".{shard_name(5)}.tmp123").write_bytes(b"partial")              # a half-written file
    result = generate(CONFIG, tmp_path, workers=1, progress=False)
    assert result["summary"]["shards_made_last_run"] == 2
    assert checksums(tmp_path) == checksums(reference)
    assert set(result["shards"]) == {str(k) for k in range(CONFIG.envs)}


def test_killed_generation_resumes_to_the_same_dataset(tmp_path):
    config = GenerationConfig("panda", envs=24, states=48, seed=5)
    killed, complete = tmp_path / "killed", tmp_path / "complete"
    code = ("from armfilter.data.generation import GenerationConfig, generate\n"
            f"generate(GenerationConfig('panda', envs={config.envs}, states={config.states}, seed={config.seed}), "
            f"{str(killed)!r}, workers=2, progress=False)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(killed.glob("shard-*.npz"))) < 2:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the parent and its workers, mid-run
    proc.wait()
    assert len(list(killed.glob("shard-*.npz"))) < config.envs, "killed too late to test resuming"
    for path in killed.glob("shard-*.npz"):
        read_shard(path)  # every file that looks like a shard is a complete one
    generate(config, killed, workers=1, progress=False)
    generate(config, complete, workers=1, progress=False)
    assert checksums(killed) == checksums(complete)


def test_another_config_in_the_same_folder_is_refused(reference):
    with pytest.raises(DatasetError, match="holds another dataset"):
        generate(GenerationConfig("panda", envs=6, states=48, seed=4), reference, progress=False)


def test_the_voxel_clearance_is_part_of_the_config_only_when_set():
    """Datasets made before the option existed keep their digest; another clearance is another
    dataset; a clearance that is not a positive distance is refused."""
    assert "clearance" not in CONFIG.describe()
    wide = GenerationConfig("panda", envs=6, states=48, seed=3, clearance=0.05)
    assert wide.describe()["clearance"] == 0.05 and wide.digest != CONFIG.digest
    for bad in (0.0, -0.05, float("nan")):
        with pytest.raises(ArmfilterError, match="clearance must be in"):
            GenerationConfig("panda", envs=6, states=48, clearance=bad)


def test_reader_equals_feature_builder_from_scratch(reference, panda):
    data = Dataset(reference)
    x, y, q = data.load(3)
    shard = read_shard(reference / shard_name(3))
    assert np.array_equal(q, shard.q) and np.array_equal(y, shard.depths)
    fresh = FeatureBuilder(panda, VoxelGrid(panda, shard.scene))
    assert np.array_equal(x, fresh(q))
    assert x.shape == (CONFIG.states, 1854) and y.shape == (CONFIG.states, 8)


def test_labels_equal_the_exact_checker(reference, panda):
    from armfilter.exact import ExactChecker

    shard = read_shard(reference / shard_name(0))
    with ExactChecker(panda, shard.scene) as checker:
        assert np.array_equal(checker.depths(shard.q), shard.depths)


def test_split_is_by_environment_and_batches_cover_the_split(reference):
    data = Dataset(reference)
    train, test = data.split(0.2, seed=0)
    assert not set(train) & set(test) and sorted(train + test) == list(range(CONFIG.envs))
    assert data.split(0.2, seed=0) == (train, test) and data.split(0.2, seed=1) != (train, test)
    batches = list(data.batches(train, batch_size=32, shuffle=True, seed=0, pool=2))
    assert sum(len(x) for x, _ in batches) == len(train) * CONFIG.states
    assert all(len(x) == 32 for x, _ in batches[:-1])
    x_all, y_all = data.arrays(train)
    got = np.concatenate([x.numpy() for x, _ in batches])
    assert not np.array_equal(got, x_all)  # shuffled across environments
    order = np.lexsort(got.T[::-1])
    assert np.array_equal(got[order], x_all[np.lexsort(x_all.T[::-1])])
    inline = list(data.batches(train, batch_size=32, shuffle=True, seed=0, pool=2, prefetch=False))
    assert len(inline) == len(batches)  # the background reader changes nothing
    assert all(torch.equal(a, c) and torch.equal(b, d) for (a, b), (c, d) in zip(batches, inline))


def test_raw_layout_round_trip(reference, tmp_path):
    data = Dataset(reference)
    envs = [0, 2]
    n = export_raw(data, envs, tmp_path / "train.bin")
    assert (tmp_path / "train.bin").stat().st_size == n * 1862 * 4
    x, y = read_raw(tmp_path / "train.bin")
    x_ref, y_ref = data.arrays(envs)
    assert np.array_equal(x, x_ref) and np.array_equal(y, y_ref)
    (tmp_path / "bad.bin").write_bytes(b"\0" * 12)
    with pytest.raises(ValueError, match="not a whole number"):
        read_raw(tmp_path / "bad.bin")


def test_dataset_for_another_robot_or_layout_is_refused(reference, tmp_path, xarm7):
    with pytest.raises(LayoutMismatchError, match="made for robot 'panda'"):
        Dataset(reference, robot=xarm7)
    for p in reference.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    manifest["layout"]["patch_sizes"][0] = 5
    (tmp_path / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(LayoutMismatchError, match="patch_sizes"):
        Dataset(tmp_path)


def test_corrupt_shard_is_never_read_as_data(reference, tmp_path):
    for p in reference.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    raw = bytearray((tmp_path / shard_name(1)).read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / shard_name(1)).write_bytes(bytes(raw))
    with pytest.raises(ShardError, match="does not match the manifest"):
        Dataset(tmp_path).load(1)
    for prefetch in (True, False):  # read by the background reader or not, the error reaches the caller
        with pytest.raises(ShardError, match="does not match the manifest"):
            list(Dataset(tmp_path).batches([0, 2, 1], batch_size=16, shuffle=False, pool=1, sparse=True,
                                           prefetch=prefetch))


def test_ray_executor_gives_the_same_shards(reference, tmp_path):
    ray = pytest.importorskip("ray")
    try:
        generate(CONFIG, tmp_path, workers=2, executor="ray", progress=False)
    finally:
        ray.shutdown()
    assert checksums(tmp_path) == checksums(reference)
