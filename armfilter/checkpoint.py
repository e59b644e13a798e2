"""Model checkpoints: weights, architecture, feature layout and robot, loadable with weights_only.

A checkpoint is a torch.save'd dict of plain values and tensors:
    format, kind, net (NetConfig), layout (FeatureLayout), robot {name, fingerprint},
    state_dict, info (free-form: training and test metrics)
Loading refuses a checkpoint for another robot or input layout with a clear error.
"""
from __future__ import annotations

import io
import os
import pickle
import zipfile
from pathlib import Path

import torch

from .features import FeatureLayout, LayoutMismatchError
from .io import write_atomic
from .model import CollisionDepthNet, NetConfig
from .robot import Robot

CHECKPOINT_FORMAT = 1
KIND = "armfilter.collision_depth_net"


class CheckpointError(ValueError):
    """A file that is not a readable armfilter model checkpoint."""


def save_model(path: str | os.PathLike, net: CollisionDepthNet, layout: FeatureLayout, robot: Robot,
               info: dict | None = None, extra: dict | None = None) -> None:
    """Write a model checkpoint (atomically). `extra` adds entries (e.g. optimizer state)."""
    payload = {"format": CHECKPOINT_FORMAT, "kind": KIND, "net": net.config.to_dict(), "layout": layout.to_dict(),
               "robot": {"name": robot.name, "fingerprint": robot.fingerprint},
               "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}, "info": info or {}}
    payload.update(extra or {})
    buf = io.BytesIO()
    torch.save(payload, buf)
    write_atomic(path, buf.getvalue())


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint's dict (weights_only loading); CheckpointError if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such model checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, zipfile.BadZipFile, ValueError) as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict) or payload.get("kind") != KIND:
        raise CheckpointError(f"{path}: not an armfilter model checkpoint")
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {payload.get('format')!r}, this armfilter reads {CHECKPOINT_FORMAT}")
    return payload


def load_model(path: str | os.PathLike, robot: Robot, layout: FeatureLayout | None = None,
               payload: dict | None = None) -> tuple[CollisionDepthNet, dict]:
    """The network of a checkpoint made for `robot` (and `layout`, when given) and its dict.
    `payload`: the checkpoint's dict when it has been read already (read_checkpoint(path))."""
    payload = payload if payload is not None else read_checkpoint(path)
    made_for = payload["robot"]
    if made_for["fingerprint"] != robot.fingerprint:
        raise LayoutMismatchError(f"{path} was trained for robot {made_for['name']!r} (fingerprint "
                                  f"{made_for['fingerprint']}), not {robot.name!r} ({robot.fingerprint})")
    if layout is not None:
        layout.require(FeatureLayout.from_dict(payload["layout"]), f"model {path}")
    net = CollisionDepthNet(NetConfig.from_dict(payload["net"]))
    try:
        net.load_state_dict(payload["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit its architecture ({e})") from None
    return net.eval(), payload
