"""A trained depth network bound to a robot and a scene: batched per-body depth predictions."""
from __future__ import annotations

import os
import time
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

import numba
import numpy as np
import torch

from armfilter.errors import ArmfilterError
from armfilter.network.checkpoint import CheckpointError, load_model, read_checkpoint
from armfilter.network.fastpath import PARALLEL_FROM, SparsePredictor
from armfilter.network.features import FeatureBuilder, FeatureLayout, LayoutMismatchError
from armfilter.network.model import FastNet
from armfilter.robots.model import Robot
from armfilter.robots.spec import robot_for
from armfilter.scenes.scene import Scene
from armfilter.util.machine import this_machine

PRECISIONS = {"float32": torch.float32, "bfloat16": torch.bfloat16}


def shipped_models() -> dict[str, Path]:
    """Models that ship inside the package, by robot name."""
    folder = resources.files("armfilter.network") / "models"
    return {p.name[:-3]: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".pt")} if folder.is_dir() else {}


def model_file(model: str | os.PathLike) -> Path:
    """The checkpoint `model` names: a shipped model's robot name, or a path; CheckpointError if
    it is neither."""
    shipped = shipped_models()
    path = shipped[model] if isinstance(model, str) and model in shipped else Path(model)
    if not path.is_file():
        raise CheckpointError(f"no model {model!r}: not a file, and the shipped models are {sorted(shipped)}")
    return path


class Prefilter:
    """Predicts the 8 per-body depths of joint states; > threshold means predicted collision.

    Prefilter.load("panda") gives the shipped Panda model; Prefilter.load(path) any checkpoint.
    Call `set_scene` before `predict`; the voxel grid is cached per scene.
    """

    def __init__(self, net, robot: Robot, precision: str = "float32", info: dict | None = None, threads: int = 1,
                 layout: FeatureLayout | None = None):
        """layout: the inputs `net` was trained on (a checkpoint's); default the robot's default layout."""
        if precision not in PRECISIONS:
            raise ArmfilterError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
        layout = layout or FeatureLayout.for_robot(robot)
        if net.config.input_dim != layout.dim:
            raise LayoutMismatchError(f"the network takes {net.config.input_dim} inputs, its layout has {layout.dim}")
        self.robot, self.precision, self.info = robot, precision, info or {}
        self.threads = threads
        """Threads for a prediction of PARALLEL_FROM states or more (numba; torch too in
        predict_reference), restored after the call; smaller batches run on one. 1 by default:
        planner batches are small, and a thread pool competing with other busy threads stalls."""
        self.fast = FastNet(net, PRECISIONS[precision])
        self.grid = layout.grid(robot)
        self._has_scene = False
        self.features = FeatureBuilder(robot, self.grid)
        self.features.layout.require(layout, "the model")
        self.sparse = SparsePredictor(net, self.features)
        self.threshold = float(self.info.get("threshold", 0.0))
        """Decision threshold shipped with the model (metres); 0.0 unless the model says otherwise."""
        self.feature_seconds = 0.0
        self.network_seconds = 0.0
        self.predicted = 0
        self._buffer = np.zeros((0, self.features.layout.dim), dtype=np.float32)

    @classmethod
    def load(cls, model: str | os.PathLike = "panda", robot: Robot | None = None,
             precision: str | None = None, threads: int = 1) -> Prefilter:
        path = model_file(model)
        payload = read_checkpoint(path)
        robot = robot_for(payload["robot"], robot, f"model {path}")
        net, payload = load_model(path, robot, payload=payload)
        info = payload["info"]
        if precision is None:  # the model's choice where the CPU runs it natively, else float32
            precision = info.get("precision", "float32")
            if precision == "bfloat16" and not this_machine().native_bf16:
                precision = "float32"
        try:
            return cls(net, robot, precision, info, threads, FeatureLayout.from_dict(payload["layout"]))
        except LayoutMismatchError as e:
            raise LayoutMismatchError(f"{path}: {e}") from None

    @property
    def scene(self) -> Scene:
        return self.grid.scene

    def set_scene(self, scene: Scene) -> None:
        if not isinstance(scene, Scene):
            raise ArmfilterError(f"set_scene takes an armfilter Scene, got {type(scene).__name__}")
        self.grid.scene = scene
        self._has_scene = True

    def _require_scene(self) -> None:
        if not self._has_scene:
            raise ArmfilterError("no scene: call Prefilter.set_scene(scene) before predicting "
                                 "(Scene(()) for an empty one)")

    def warm_up(self, states: int = 8192, seed: int = 0) -> float:
        """Compute the scene's voxel grid over the arm's reach, so that predictions during
        planning find every voxel cached; returns the seconds it took. The reach: the box of
        every patch of `states` uniform states (the arm's FK only), filled in one batch (cheaper
        than filling it patch by patch as predictions ask, and later predictions outside it
        still fill what they need)."""
        start = time.perf_counter()
        self._require_scene()
        lo, hi = self.sparse.patch_box(self.robot.sample(states, seed))
        axes = [np.arange(lo[a], hi[a] + 1) for a in range(3)]
        self.grid.values(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3))
        return time.perf_counter() - start

    PREDICT_PRECISION = "float32"
    """The precision of `predict` (the compiled path); `precision` applies to predict_reference
    and `fast` (the batched torch path that evaluation uses)."""

    def predict(self, q) -> np.ndarray:
        """(N, n_bodies) float32 predicted depths for joint states q (N, dof).

        The compiled sparse path (armfilter.network.fastpath), float32 weights, equal to
        `predict_reference` within rounding."""
        start = time.perf_counter()
        self._require_scene()
        qs = self.robot.validate(q)
        if self.threads > 1 and len(qs) >= PARALLEL_FROM:  # setting thread counts costs more than a small batch
            with _threads(self.threads):
                out = self.sparse(qs, parallel=True)
        else:
            out = self.sparse(qs)
        self.network_seconds += time.perf_counter() - start
        self.predicted += len(qs)
        return out

    def predict_reference(self, q) -> np.ndarray:
        """The same predictions through the full 1854-value inputs and FastNet in `precision`."""
        self._require_scene()
        n = len(q)
        if len(self._buffer) < n:
            self._buffer = np.zeros((n, self.features.layout.dim), dtype=np.float32)
        start = time.perf_counter()
        with _threads(self.threads):
            x = self.features(q, out=self._buffer[:n])
            mid = time.perf_counter()
            out = self.fast(torch.from_numpy(x)).numpy()
        self.feature_seconds += mid - start
        self.network_seconds += time.perf_counter() - mid
        self.predicted += n
        return out

    def colliding(self, q) -> np.ndarray:
        """(N,) bool: any body's predicted depth above the threshold."""
        return self.predict(q).max(axis=1) > self.threshold


@contextmanager
def _threads(n: int):
    """Run torch and numba with n threads inside the block, then restore the caller's setting."""
    before_torch, before_numba = torch.get_num_threads(), numba.get_num_threads()
    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        torch.set_num_threads(before_torch)
        numba.set_num_threads(before_numba)
