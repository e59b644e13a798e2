"""Reading a generated dataset: inputs rebuilt on the fly, an environment-level split, batches,
and the paper's raw record layout for interop with its training code."""
from __future__ import annotations

import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from armfilter.data.generation import MANIFEST, DatasetError, shard_name
from armfilter.data.shards import ShardError, read_shard, sha256
from armfilter.errors import ArmfilterError
from armfilter.network.fastpath import SparseInputs, sparse_inputs
from armfilter.network.features import FeatureBuilder, FeatureLayout, require_robot
from armfilter.robots.model import Robot
from armfilter.robots.spec import robot_for


class Dataset:
    """A dataset folder made by `armfilter generate`, for `robot` (default: the one it names)."""

    def __init__(self, folder: str | os.PathLike, robot: Robot | None = None):
        self.folder = Path(folder)
        path = self.folder / MANIFEST
        if not path.is_file():
            raise DatasetError(f"{self.folder} is not a dataset: no {MANIFEST}")
        try:
            self.manifest = json.loads(path.read_text())
            made_for = self.manifest["robot"]
            shards = self.manifest["shards"]
            layout = self.manifest["layout"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as e:
            raise DatasetError(f"{path}: not a dataset manifest ({type(e).__name__}: {e})") from None
        missing = [entry.get("file", shard_name(int(k))) for k, entry in sorted(shards.items())
                   if not (self.folder / shard_name(int(k))).is_file()]
        if missing:
            raise DatasetError(f"{self.folder}: {len(missing)} shard(s) the manifest lists are missing "
                               f"({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}); re-run the "
                               f"generation to repair it")
        self.robot = robot_for(made_for, robot, f"dataset {self.folder}")
        require_robot(self.robot, made_for, f"dataset {self.folder}")
        self.layout = FeatureLayout.from_dict(layout)
        self.builder = FeatureBuilder(self.robot, self.layout.grid(self.robot))
        self.builder.layout.require(self.layout, f"dataset {self.folder}")
        self.envs = sorted(int(k) for k in self.manifest["shards"])
        """Indices of the environments (shards) the manifest lists as complete."""

    def verify(self) -> None:
        """ShardError naming every shard whose bytes do not match the manifest's sha256: what
        training calls before its first step, so that a damaged shard does not stop it mid-epoch."""
        damaged = [shard_name(k) for k in self.envs
                   if sha256(self.folder / shard_name(k)) != self.manifest["shards"][str(k)]["sha256"]]
        if damaged:
            raise ShardError(f"{self.folder}: {len(damaged)} shard(s) do not match the manifest ("
                             f"{', '.join(damaged[:3])}{', ...' if len(damaged) > 3 else ''}); re-run the "
                             f"generation to repair them")

    def __len__(self) -> int:
        return sum(self.manifest["shards"][str(k)]["states"] for k in self.envs)

    def split(self, test_fraction: float = 0.2, seed: int = 0) -> tuple[list[int], list[int]]:
        """(train, test) environment indices: a seeded split by environment, never by state."""
        if not 0 < test_fraction < 1:
            raise ArmfilterError(f"test_fraction must be in (0, 1), got {test_fraction}")
        order = np.random.default_rng(seed).permutation(self.envs)
        n_test = max(1, math.ceil(len(order) * test_fraction))
        return sorted(order[n_test:].tolist()), sorted(order[:n_test].tolist())

    def _open(self, k: int):
        """Shard k checked against the manifest, with its scene and voxels in the builder's grid."""
        entry = self.manifest["shards"].get(str(k))
        path = self.folder / shard_name(k)
        if entry is None or not path.is_file() or sha256(path) != entry["sha256"]:
            raise ShardError(f"{path}: missing or does not match the manifest; re-run the generation to repair it")
        shard = read_shard(path)
        grid = self.builder.grid
        grid.scene = shard.scene
        grid.import_values(shard.voxel_index, shard.voxel_value)
        return shard

    def load(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Environment k: inputs (S, dim) float32, labels (S, n_bodies) float32, states (S, dof)."""
        shard = self._open(k)
        return self.builder(shard.q), shard.depths.astype(np.float32), shard.q

    def load_sparse(self, k: int) -> tuple[SparseInputs, np.ndarray]:
        """Environment k's inputs without their free voxels (armfilter.network.fastpath.SparseInputs) and
        its labels: what training reads, several times cheaper to build than `load`'s."""
        shard = self._open(k)
        return sparse_inputs(self.builder, shard.q), shard.depths.astype(np.float32)

    def arrays(self, envs: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """All inputs and labels of `envs`, concatenated."""
        parts = [self.load(k)[:2] for k in envs]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def batches(self, envs: list[int], batch_size: int = 1024, shuffle: bool = True, seed: int = 0,
                pool: int = 8, sparse: bool = False, prefetch: bool = True) -> Iterator[tuple]:
        """(inputs, labels) batches over `envs`: torch (B, dim) float32 inputs, or with sparse=True
        SparseInputs (what training reads: no free voxel is built), and torch labels.

        With shuffle, environments come in a seeded random order and the states of `pool`
        environments at a time are mixed, so every batch draws from several environments. With
        prefetch, a background thread reads and builds the next `pool` environments while the
        caller works on the current ones (the same batches, in the same order; do not call
        `load` meanwhile, the reader uses the dataset's voxel grid).
        """
        rng = np.random.default_rng(seed)
        order = rng.permutation(envs) if shuffle else list(envs)
        load = self.load_sparse if sparse else (lambda k: self.load(k)[:2])

        def read(group):
            return [load(k) for k in group]

        groups = [order[start:start + pool] for start in range(0, len(order), pool)]
        carry = None
        with ThreadPoolExecutor(max_workers=1) as reader:  # the only user of the builder's grid meanwhile
            pending = reader.submit(read, groups[0]) if groups else None
            for i in range(len(groups)):
                group = pending.result()
                ahead = i + 1 < len(groups)
                if ahead and prefetch:
                    pending = reader.submit(read, groups[i + 1])
                parts = ([carry] if carry is not None else []) + group
                x = SparseInputs.concatenate([p[0] for p in parts]) if sparse else np.concatenate([p[0] for p in parts])
                y = np.concatenate([p[1] for p in parts])
                rows = rng.permutation(len(y)) if shuffle else np.arange(len(y))
                full = len(y) // batch_size * batch_size
                for b in range(0, full, batch_size):
                    yield _select(x, rows[b:b + batch_size], sparse), torch.from_numpy(y[rows[b:b + batch_size]])
                carry = (_select(x, rows[full:], sparse, torch_out=False), y[rows[full:]])
                if ahead and not prefetch:
                    pending = reader.submit(read, groups[i + 1])
        if carry is not None and len(carry[1]):
            yield _select(carry[0], np.arange(len(carry[1])), sparse), torch.from_numpy(carry[1])


def _select(x, rows: np.ndarray, sparse: bool, torch_out: bool = True):
    if sparse:
        return x.take(rows)
    return torch.from_numpy(x[rows]) if torch_out else x[rows]


# ---------------------------------------------------------------------- the paper's raw layout
def export_raw(dataset: Dataset, envs: list[int], path: str | os.PathLike) -> int:
    """Write `envs` as raw float32 records (inputs then labels per state, no header).

    Written to a temporary name and renamed; a `.json` sidecar names the layout. Returns the
    number of records.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    records = 0
    try:
        with open(tmp, "wb") as f:
            for k in envs:
                x, y, _ = dataset.load(k)
                f.write(np.concatenate([x, y], axis=1).astype(np.float32).tobytes())
                records += len(x)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    sidecar = {"records": records, "input_dim": dataset.layout.dim, "outputs": len(dataset.layout.bodies),
               "dtype": "float32", "layout": dataset.layout.to_dict(), "environments": list(map(int, envs))}
    Path(str(path) + ".json").write_text(json.dumps(sidecar, indent=1))
    return records


def read_raw(path: str | os.PathLike, input_dim: int = 1854, outputs: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Memory-mapped (inputs (N, input_dim), labels (N, outputs)) of a raw record file."""
    width = input_dim + outputs
    size = Path(path).stat().st_size
    if size % (4 * width):
        raise ArmfilterError(f"{path}: {size} bytes is not a whole number of {width}-float32 records")
    records = np.memmap(path, dtype=np.float32, mode="r").reshape(-1, width)
    return records[:, :input_dim], records[:, input_dim:]
