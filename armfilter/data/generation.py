"""Dataset generation: one shard per random environment, deterministic, resumable, local or Ray.

Shard k depends only on (seed, k, robot, config): its scene is drawn from the family the
config's scene mix gives it (default: the paper's Scene.random) with seed scene_seed(seed, k),
and its states are drawn from numpy's PCG64 seeded with (seed, k, 1). Every shard is written to
a temporary name and renamed when complete; `manifest.json` records the config, the robot, the
feature layout and each shard's checksum and statistics. Running the same generation again
verifies what is there, keeps complete shards and redoes missing or corrupt ones.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from armfilter.data.shards import SHARD_FORMAT, Shard, ShardError, read_shard, sha256, shard_bytes
from armfilter.errors import ArmfilterError
from armfilter.exact.depth import DEFAULT_CLEARANCE, checked_clearance
from armfilter.robots.spec import RobotSpec
from armfilter.scenes.families import FAMILIES, family_of_shard, family_scene
from armfilter.scenes.scene import BASE_KEEP_OUT, PAPER_WORKSPACE, Scene
from armfilter.util.io import check_output, write_atomic, write_json
from armfilter.util.progress import Progress

PRESETS = {"small": {"envs": 16, "states": 256}, "paper": {"envs": 4096, "states": 2048}}
"""`small` for demos and tests; `paper` is the paper's 4096 environments x 2048 states."""

LABEL_BINS = (-np.inf, -0.00999, -0.005, 0.0, 0.005, 0.01, 0.02, 0.05, 0.1, np.inf)
"""Label histogram edges (metres); the first bin holds the free value -0.01."""

MANIFEST = "manifest.json"
EXECUTORS = ("local", "ray")


class DatasetError(ArmfilterError):
    """A dataset folder that holds something else than what was asked for."""


PAPER_SCENES = (("paper", 1.0),)
"""The default scene mix: the paper's random scenes only."""


@dataclass(frozen=True)
class GenerationConfig:
    """What a dataset is made of, validated when built; described in its manifest (`describe`)."""

    robot: str | RobotSpec
    """A built-in robot's name, or how to build another (a RobotSpec)."""
    envs: int
    states: int
    seed: int = 0
    resolution: float = 0.04
    scenes: tuple[tuple[str, float], ...] = PAPER_SCENES
    """The scene families (armfilter.scenes.families) shards draw from and their shares."""
    clearance: float = DEFAULT_CLEARANCE
    """The voxel values' floor (VoxelGrid): probes free by this much or more read -clearance."""

    def __post_init__(self):
        if not isinstance(self.robot, (str, RobotSpec)):
            raise ArmfilterError(f"robot must be a built-in robot's name or a RobotSpec, got {self.robot!r}")
        for name in ("envs", "states"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                raise ArmfilterError(f"{name} must be a positive integer, got {value!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ArmfilterError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (isinstance(self.resolution, (int, float)) and 0 < self.resolution < float("inf")):
            raise ArmfilterError(f"resolution must be a positive number of metres, got {self.resolution!r}")
        checked_clearance(self.clearance)
        if not self.scenes or any(name not in FAMILIES or not share > 0 for name, share in self.scenes):
            raise ArmfilterError(f"scenes must be (family, share) pairs with families from {FAMILIES} and "
                                 f"positive shares, got {self.scenes!r}")

    def describe(self) -> dict:
        """Everything the shards depend on, including the generator's fixed choices. The paper's
        scenes alone and the default clearance are described as before those options existed (old
        datasets still match)."""
        out = {**asdict(self), "shard_format": SHARD_FORMAT, "workspace": PAPER_WORKSPACE,
               "keep_out": BASE_KEEP_OUT, "generator": "Scene.random"}
        if isinstance(self.robot, RobotSpec):  # where its URDF lies is not what the shards depend on
            out["robot"] = {k: v for k, v in self.robot.to_dict().items() if k != "urdf"}
        del out["scenes"]
        if self.clearance == DEFAULT_CLEARANCE:
            del out["clearance"]
        if self.scenes != PAPER_SCENES:
            # the module's name when datasets first recorded it (armfilter.scenes.families now): kept, so
            # their config digests still match
            out.update(generator="armfilter.scene_families", scenes=[list(p) for p in self.scenes])
        return out

    @property
    def spec(self) -> RobotSpec:
        return self.robot if isinstance(self.robot, RobotSpec) else RobotSpec(builtin=self.robot)

    @property
    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode()).hexdigest()[:16]


def config_differences(stored: dict, wanted: dict) -> str:
    """The fields in which two described configs differ (compared as JSON stores them)."""
    stored, wanted = json.loads(json.dumps(stored)), json.loads(json.dumps(wanted))
    items = [f"{k}: {json.dumps(stored.get(k))} there, {json.dumps(wanted.get(k))} asked"
             for k in sorted(set(stored) | set(wanted), key=str) if stored.get(k) != wanted.get(k)]
    return "; ".join(items) or "the same fields, another digest (a damaged manifest)"


def scene_seed(seed: int, k: int) -> int:
    """The scene seed of shard k: a 32-bit number derived from (seed, k)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1)[0])


def shard_name(k: int) -> str:
    return f"shard-{k:06d}.npz"


# ---------------------------------------------------------------------- one shard (a worker)
_context: dict = {}


def _worker_context(config: GenerationConfig):
    """The robot, checker and grid of this process, built once and reused across shards."""
    if _context.get("config") != config:
        from armfilter.exact.checker import ExactChecker
        from armfilter.network.features import FeatureBuilder
        from armfilter.network.voxels import VoxelGrid
        robot = config.spec.build()
        empty = Scene(())
        grid = VoxelGrid(robot, empty, resolution=config.resolution, clearance=config.clearance)
        _context.clear()
        _context.update(config=config, robot=robot, checker=ExactChecker(robot, empty), grid=grid,
                        builder=FeatureBuilder(robot, grid))
    return _context


def _single_threaded() -> None:
    """Workers run one thread each: the parallelism is across shards."""
    import numba
    import torch

    torch.set_num_threads(1)
    numba.set_num_threads(1)


def make_shard(config: GenerationConfig, k: int) -> tuple[int, bytes, dict]:
    """Shard k of `config`: its file content and statistics. Pure in (config, k)."""
    ctx = _worker_context(config)
    robot, checker, grid, builder = ctx["robot"], ctx["checker"], ctx["grid"], ctx["builder"]
    start = time.perf_counter()
    family = family_of_shard(config.scenes, config.seed, k)
    scene = family_scene(family, scene_seed(config.seed, k))
    q = robot.sample(config.states, np.random.default_rng([config.seed, k, 1]))
    checker.scene = scene
    depths = checker.depths(q)
    labelled = time.perf_counter()
    grid.scene = scene
    probes = grid.probes
    builder.prepare(q)
    probes = grid.probes - probes
    index, value = grid.export_values()
    meta = {"format": SHARD_FORMAT, "index": k, "config": config.digest, "robot": robot.fingerprint,
            "scene_seed": scene_seed(config.seed, k), "probes": probes}
    if config.scenes != PAPER_SCENES:
        meta["scene_family"] = family
    data = shard_bytes(Shard(meta, scene, q, depths, index, value))
    stats = shard_stats(depths, probes)
    stats["seconds"] = {"labels": labelled - start, "voxels_and_write": time.perf_counter() - labelled}
    if config.scenes != PAPER_SCENES:
        stats["scene_family"] = family
    return k, data, stats


def _make_shard_single_threaded(config: GenerationConfig, k: int):
    _single_threaded()
    return make_shard(config, k)


def shard_stats(depths: np.ndarray, probes: int) -> dict:
    colliding = depths > 0
    return {
        "states": int(len(depths)),
        "colliding_states": int(colliding.any(axis=1).sum()),
        "colliding_per_body": colliding.sum(axis=0).tolist(),
        "label_histogram": np.histogram(depths, bins=LABEL_BINS)[0].tolist(),
        "probes": int(probes),
    }


# ---------------------------------------------------------------------- the whole dataset
def generate(config: GenerationConfig, out: str | os.PathLike, workers: int = 1, executor: str = "local",
             progress: bool = True) -> dict:
    """Make (or complete) the dataset `config` in folder `out`; returns the manifest."""
    if executor not in EXECUTORS:
        raise ArmfilterError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if workers <= 0:
        raise ArmfilterError(f"workers must be positive, got {workers}")
    out = Path(out)
    check_output(out, folder=True)
    manifest = _open_manifest(config, out)  # refuses a wrong robot or another dataset before anything is made
    out.mkdir(parents=True, exist_ok=True)
    todo = _verify(config, out, manifest)
    write_json(out / MANIFEST, manifest)  # before the first shard: a run killed at once still resumes
    bar = Progress(config.envs * config.states, label="generate ") if progress else None
    if bar:
        bar.update((config.envs - len(todo)) * config.states, force=True)
    last_save = time.perf_counter()

    def done(k: int, data: bytes, stats: dict) -> None:
        nonlocal last_save
        path = out / shard_name(k)
        write_atomic(path, data)
        manifest["shards"][str(k)] = {"file": path.name, "sha256": hashlib.sha256(data).hexdigest(), **stats}
        if bar:
            bar.update(stats["states"])
        if time.perf_counter() - last_save > 2.0:
            write_json(out / MANIFEST, manifest)
            last_save = time.perf_counter()

    start = time.perf_counter()
    try:
        if executor == "ray":
            _run_ray(config, todo, workers, done)
        elif workers <= 1:
            for k in todo:
                done(*make_shard(config, k))
        else:
            _run_processes(config, todo, workers, done)
    finally:
        write_json(out / MANIFEST, manifest)
        if bar:
            bar.close()
    manifest["summary"] = summarize(manifest, config, out)
    manifest["summary"]["wall_seconds_last_run"] = time.perf_counter() - start
    manifest["summary"]["shards_made_last_run"] = len(todo)
    write_json(out / MANIFEST, manifest)
    return manifest


def _open_manifest(config: GenerationConfig, out: Path) -> dict:
    from armfilter.network.features import FeatureLayout, require_robot

    path = out / MANIFEST
    robot = config.spec.build()
    if path.is_file():
        manifest = json.loads(path.read_text())
        if manifest.get("config_digest") != config.digest:
            raise DatasetError(f"{out} holds another dataset: {config_differences(manifest.get('config') or {}, config.describe())}; "
                               f"use a new folder, or the same settings to resume")
        require_robot(robot, manifest.get("robot") or {}, f"dataset {out}")
        return manifest
    if any(out.glob("shard-*.npz")):
        raise DatasetError(f"{out} has shards but no {MANIFEST}; use an empty folder")
    layout = FeatureLayout.for_robot(robot, resolution=config.resolution, clearance=config.clearance)
    return {"format": SHARD_FORMAT, "config": config.describe(), "config_digest": config.digest,
            "robot": robot.record, "layout": layout.to_dict(),
            "shards": {}}


def _verify(config: GenerationConfig, out: Path, manifest: dict) -> list[int]:
    """Shards still to make: missing, corrupt, or not matching the manifest."""
    todo = []
    for k in range(config.envs):
        path, entry = out / shard_name(k), manifest["shards"].get(str(k))
        if path.is_file() and entry is not None and sha256(path) == entry["sha256"]:
            continue
        if path.is_file() and entry is None:  # renamed complete, but the manifest was not saved yet
            try:
                shard = read_shard(path)
                if shard.meta["config"] == config.digest and shard.meta["index"] == k:
                    manifest["shards"][str(k)] = {"file": path.name, "sha256": sha256(path),
                                                  **shard_stats(shard.depths, shard.meta["probes"])}
                    continue
            except (ShardError, KeyError):
                pass
        manifest["shards"].pop(str(k), None)
        path.unlink(missing_ok=True)
        todo.append(k)
    return todo


def _run_processes(config, todo, workers, done) -> None:
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        pending = {pool.submit(_make_shard_single_threaded, config, k) for k in todo}
        try:
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    done(*f.result())
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def _run_ray(config, todo, workers, done) -> None:
    try:
        import ray
    except ImportError:
        raise ImportError("--executor ray needs Ray: pip install 'armfilter[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=os.environ.get("RAY_ADDRESS"), num_cpus=workers if "RAY_ADDRESS" not in os.environ else None,
                 log_to_driver=False)
    remote = ray.remote(num_cpus=1)(_make_shard_single_threaded)
    pending = [remote.remote(config, k) for k in todo]
    try:
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for ref in finished:
                done(*ray.get(ref))
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


def summarize(manifest: dict, config: GenerationConfig, out: Path) -> dict:
    shards = [manifest["shards"][str(k)] for k in range(config.envs) if str(k) in manifest["shards"]]
    states = sum(s["states"] for s in shards)
    per_body = np.sum([s["colliding_per_body"] for s in shards], axis=0) if shards else []
    hist = np.sum([s["label_histogram"] for s in shards], axis=0) if shards else []
    seconds = [s["seconds"] for s in shards if "seconds" in s]
    return {
        "environments": len(shards),
        "states": states,
        "colliding_state_fraction": sum(s["colliding_states"] for s in shards) / max(states, 1),
        "colliding_body_fraction": dict(zip(manifest["layout"]["bodies"], (np.asarray(per_body) / max(states, 1)).tolist())),
        "label_histogram": {"edges": [float(e) for e in LABEL_BINS], "counts": np.asarray(hist).tolist()},
        "probes_per_state": sum(s["probes"] for s in shards) / max(states, 1),
        "worker_seconds": {"labels": sum(s["labels"] for s in seconds),
                           "voxels_and_write": sum(s["voxels_and_write"] for s in seconds)},
        "bytes_on_disk": sum((out / s["file"]).stat().st_size for s in shards if (out / s["file"]).is_file()),
    }


def print_summary(summary: dict, out=None) -> None:
    """The summary on `out` (default: stdout at the time of the call)."""
    out = out if out is not None else sys.stdout
    print(f"{summary['environments']} environments, {summary['states']:,} labelled states", file=out)
    print(f"colliding states: {summary['colliding_state_fraction']:.1%}; per body: " + ", ".join(
        f"{b} {f:.1%}" for b, f in summary["colliding_body_fraction"].items()), file=out)
    edges, counts = summary["label_histogram"]["edges"], summary["label_histogram"]["counts"]
    total = max(sum(counts), 1)
    print("labels: " + ", ".join(f"[{a:g}, {b:g}) {c / total:.1%}" for a, b, c in zip(edges, edges[1:], counts)),
          file=out)
    print(f"probes per state: {summary['probes_per_state']:.1f}", file=out)
    if summary.get("wall_seconds_last_run") is not None:
        print(f"this run: {summary['shards_made_last_run']} shards in {summary['wall_seconds_last_run']:.1f} s", file=out)
