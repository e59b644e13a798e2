"""Training (the paper's recipe): Adam, MSE over the 8 outputs, StepLR, batch 1024, 20 epochs,
an environment-level 80/20 split; optionally misses weighted up (`miss_weight`) and started from
a trained model (`init`). Logs every epoch, checkpoints every epoch, resumes."""
from __future__ import annotations

import csv
import io
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from armfilter.data.dataset import Dataset
from armfilter.errors import ArmfilterError
from armfilter.network.checkpoint import load_model, read_checkpoint, save_model
from armfilter.network.fastpath import SparseInputs, layout_columns
from armfilter.network.model import CollisionDepthNet, NetConfig
from armfilter.network.prefilter import model_file
from armfilter.util.io import check_output, write_atomic, write_json
from armfilter.util.progress import Progress

DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class TrainConfig:
    """The training loop's settings, validated when built; stored in every checkpoint."""

    epochs: int = 20
    batch_size: int = 1024
    lr: float = 0.002
    lr_step: int = 6
    lr_gamma: float = 0.5
    seed: int = 0
    test_fraction: float = 0.2
    split_seed: int = 0
    device: str = "auto"
    miss_weight: float = 1.0
    """How many times the squared error of a colliding link (true depth > 0) predicted shallower
    than it is counts; 1 is the paper's plain MSE. Plain MSE leaves a link just in collision
    predicted just below 0 as often as just above it, which is a miss at threshold 0."""

    def __post_init__(self):
        for name in ("epochs", "batch_size", "lr_step"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                raise ArmfilterError(f"train {name} must be a positive integer, got {value!r}")
        for name in ("lr", "lr_gamma", "miss_weight"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < float("inf")):
                raise ArmfilterError(f"train {name} must be a positive number, got {value!r}")
        if self.miss_weight < 1:
            raise ArmfilterError(f"train miss_weight must be at least 1 (1: plain MSE), got {self.miss_weight!r}")
        if not 0 < self.test_fraction < 1:
            raise ArmfilterError(f"train test_fraction must be in (0, 1), got {self.test_fraction!r}")
        if self.device not in DEVICES:
            raise ArmfilterError(f"train device must be one of {DEVICES}, got {self.device!r}")


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ArmfilterError("--device cuda: no CUDA device is available")
    return torch.device(name)


class SparseForward:
    """The network on Dataset.batches(sparse=True) batches: the dense inputs are scattered from
    the sparse ones in torch (cheap), so they are never assembled through FeatureBuilder, whose
    FK and patch copies dominated an epoch; equals net(dense inputs)."""

    def __init__(self, net: CollisionDepthNet, layout, device: torch.device):
        pose_columns, voxel_columns, _ = layout_columns(layout)
        self.net, self.device = net, device
        self.pose_columns = torch.as_tensor(pose_columns, device=device)
        self.dim, self.clearance = layout.dim, layout.clearance
        self.voxel_columns = torch.as_tensor(voxel_columns, device=device)

    def __call__(self, inputs: SparseInputs) -> torch.Tensor:
        return self.net(self.dense(inputs))

    def dense(self, inputs: SparseInputs) -> torch.Tensor:
        """The (N, dim) inputs: free everywhere but at the pose values and the non-free voxels."""
        d, n = self.device, len(inputs.counts)
        x = torch.full((n, self.dim), -self.clearance, dtype=torch.float32, device=d)
        x[:, self.pose_columns] = torch.from_numpy(inputs.pose).to(d)
        rows = torch.from_numpy(np.repeat(np.arange(n), inputs.counts)).to(d)
        x[rows, self.voxel_columns[torch.from_numpy(inputs.cols).to(d)]] = torch.from_numpy(inputs.vals).to(d)
        return x


def weighted_mse(pred: torch.Tensor, true: torch.Tensor, miss_weight: float) -> torch.Tensor:
    """Mean squared error, each colliding link predicted too shallow counted `miss_weight` times."""
    err = pred - true
    if miss_weight == 1:
        return torch.mean(err * err)
    weight = torch.where((true > 0) & (err < 0), miss_weight, 1.0)
    return torch.mean(weight * err * err)


@torch.no_grad()
def dataset_mse(forward: SparseForward, data: Dataset, envs: list[int]) -> float:
    forward.net.eval()
    total, count = 0.0, 0
    for inputs, y in data.batches(envs, batch_size=8192, shuffle=False, sparse=True):
        total += F.mse_loss(forward(inputs), y.to(forward.device), reduction="sum").item()
        count += y.numel()
    return total / max(count, 1)


def train(data_dir: str | os.PathLike, run_dir: str | os.PathLike, net_config: NetConfig = NetConfig(),
          config: TrainConfig = TrainConfig(), resume: bool = False, progress: bool = True,
          robot=None, init: str | os.PathLike | None = None) -> dict:
    """Train a CollisionDepthNet on a dataset; writes RUN/model.pt, checkpoint.pt, log.csv/json,
    loss.png. robot: the dataset's robot, where the URDF its manifest records has moved.
    init: a checkpoint (or a shipped model's name) to start from instead of random weights; it
    must be of the dataset's robot and feature layout, and its architecture replaces net_config."""
    run = Path(run_dir)
    check_output(run, folder=True)
    data = Dataset(data_dir, robot=robot)  # every shard the manifest lists is checked to be there
    data.verify()  # and to hold what the manifest says, before the first step
    checkpoint = run / "checkpoint.pt"
    if resume and not checkpoint.is_file():
        raise ArmfilterError(f"--resume: {checkpoint} does not exist (nothing to resume; leave out --resume to start)")
    start, init_record = initial_model(init, data, config) if init is not None else (None, None)
    net_config = start.config if start is not None else net_config.for_layout(data.layout)  # the dataset's robot
    device = pick_device(config.device)
    torch.manual_seed(config.seed)
    net = (start if start is not None else CollisionDepthNet(net_config)).to(device)
    forward = SparseForward(net, data.layout, device)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=config.lr_step, gamma=config.lr_gamma)
    train_envs, test_envs = data.split(config.test_fraction, config.split_seed)
    log, first_epoch = [], 0
    if resume:
        state = read_checkpoint(checkpoint)
        if (state["info"]["train_config"] != asdict(config) or state["net"] != net_config.to_dict()
                or state["info"].get("init") != init_record):
            raise ArmfilterError(f"{checkpoint} was made with other settings; resume with the same ones or a new --out")
        net.load_state_dict(state["state_dict"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        log, first_epoch = state["info"]["log"], state["info"]["log"][-1]["epoch"] + 1
    info = {"dataset": str(data_dir), "train_config": asdict(config), "device": str(device),
            "train_envs": len(train_envs), "test_envs": len(test_envs),
            "train_states": sum(data.manifest["shards"][str(k)]["states"] for k in train_envs),
            "test_states": sum(data.manifest["shards"][str(k)]["states"] for k in test_envs),
            **({"init": init_record} if init_record else {})}
    run.mkdir(parents=True, exist_ok=True)
    for epoch in range(first_epoch, config.epochs):
        net.train()
        start = time.perf_counter()
        bar = Progress(info["train_states"], label=f"epoch {epoch + 1}/{config.epochs} ") if progress else None
        total, count = 0.0, 0
        for inputs, y in data.batches(train_envs, config.batch_size, shuffle=True, seed=config.seed * 1000 + epoch,
                                      sparse=True):
            y = y.to(device)
            loss = weighted_mse(forward(inputs), y, config.miss_weight)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * len(y)
            count += len(y)
            if bar:
                bar.update(len(y))
        if bar:
            bar.close()
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        test_mse = dataset_mse(forward, data, test_envs)
        log.append({"epoch": epoch, "lr": lr, "train_mse": total / max(count, 1), "test_mse": test_mse,
                    "seconds": time.perf_counter() - start})
        print(f"epoch {epoch + 1}: train MSE {log[-1]['train_mse']:.3e}, test MSE {test_mse:.3e}, "
              f"{log[-1]['seconds']:.0f} s")
        save_model(checkpoint, net, data.layout, data.robot, {**info, "log": log},
                   extra={"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict()})
        write_log(run, log)
    info.update(log=log, test_mse=log[-1]["test_mse"], train_seconds=sum(e["seconds"] for e in log))
    save_model(run / "model.pt", net, data.layout, data.robot, info)
    return info


def initial_model(init, data: Dataset, config: TrainConfig) -> tuple[CollisionDepthNet, dict]:
    """The network `init` names (a path or a shipped model), refused unless it is of the dataset's
    robot and layout, and what the run records of it. A model trained on this dataset (by name)
    must have held out the same environments, else the run's test split would be trained on."""
    path = model_file(init)
    net, payload = load_model(path, data.robot, data.layout)
    made = payload["info"]
    split = {k: made.get("train_config", {}).get(k) for k in ("test_fraction", "split_seed")}
    if (Path(str(made.get("dataset"))).name == Path(data.folder).name
            and split != {"test_fraction": config.test_fraction, "split_seed": config.split_seed}):
        raise ArmfilterError(f"--init {init}: trained on {made['dataset']} with split {split}, not this run's "
                             f"test_fraction {config.test_fraction} / split_seed {config.split_seed}: "
                             f"its training environments would be in this run's test split")
    return net.train(), {"model": path.name, "sha256": payload["sha256"], "dataset": made.get("dataset")}


def write_log(run: Path, log: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(log[0]))
    writer.writeheader()
    writer.writerows(log)
    write_atomic(run / "log.csv", buf.getvalue().encode())
    write_json(run / "log.json", log)
    from armfilter.figures import loss_curve

    loss_curve(log, run / "loss.png")

