"""One environment of a dataset as one file: its scene, states, exact labels and voxel values.

A shard is a zip of .npy arrays and JSON with fixed timestamps, so the same content always
gives the same bytes (and checksum):

    meta.json          format, shard index, config hash, robot fingerprint, probe count
    scene.json         the scene (Scene.to_dict)
    q.npy              (S, dof) float64 joint states
    depths.npy         (S, n_bodies) float32 exact per-body depths (the labels)
    voxel_index.npy    (M,) int32 flat positions in the voxel grid's cache
    voxel_value.npy    (M,) float32 their values: every voxel the states' patches need

Inputs are not stored: they are rebuilt from q and the voxels by FeatureBuilder, the code the
planner runs.
"""
from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.scenes.scene import Scene

SHARD_FORMAT = 1
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class ShardError(ArmfilterError):
    """A shard file that is incomplete, corrupt or from another dataset."""


@dataclass
class Shard:
    meta: dict
    scene: Scene
    q: np.ndarray
    depths: np.ndarray
    voxel_index: np.ndarray
    voxel_value: np.ndarray


def shard_bytes(shard: Shard) -> bytes:
    """The shard's file content (deterministic)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        def put(name: str, data: bytes) -> None:
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, data)

        put("meta.json", json.dumps(shard.meta, sort_keys=True).encode())
        put("scene.json", json.dumps(shard.scene.to_dict(), sort_keys=True).encode())
        for name in ("q", "depths", "voxel_index", "voxel_value"):
            arr = io.BytesIO()
            np.lib.format.write_array(arr, np.ascontiguousarray(getattr(shard, name)), allow_pickle=False)
            put(f"{name}.npy", arr.getvalue())
    return buf.getvalue()


def read_shard(path: str | Path) -> Shard:
    """Load and check a shard file; ShardError names what is wrong."""
    try:
        with zipfile.ZipFile(path) as z:
            meta = json.loads(z.read("meta.json"))
            scene = Scene.from_dict(json.loads(z.read("scene.json")), f"{path}:scene.json")
            arrays = {name: np.lib.format.read_array(io.BytesIO(z.read(f"{name}.npy")), allow_pickle=False)
                      for name in ("q", "depths", "voxel_index", "voxel_value")}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise ShardError(f"{path}: unreadable shard ({e})") from None
    shard = Shard(meta, scene, **arrays)
    if meta.get("format") != SHARD_FORMAT:
        raise ShardError(f"{path}: shard format {meta.get('format')!r}, expected {SHARD_FORMAT}")
    if shard.q.ndim != 2 or shard.depths.shape[0] != shard.q.shape[0] or shard.voxel_index.shape != shard.voxel_value.shape:
        raise ShardError(f"{path}: inconsistent array shapes")
    return shard


def sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
