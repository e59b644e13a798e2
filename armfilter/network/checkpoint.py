"""Model checkpoints: weights, architecture, feature layout and robot, loadable with weights_only.

A checkpoint is a torch.save'd dict of plain values and tensors:
    format, kind, net (NetConfig), layout (FeatureLayout), robot {name, fingerprint, parts},
    state_dict, info (free-form: training and test metrics), sha256
sha256 is a digest of everything else in the dict (every tensor's bytes included): torch's
reader does not check the archive's CRCs, so without it a damaged file would load with wrong
weights. Loading refuses a damaged checkpoint, or one for another robot or input layout, with
a clear error.
"""
from __future__ import annotations

import hashlib
import io
import os
import pickle
import zipfile
from pathlib import Path

import torch

from armfilter.errors import ArmfilterError
from armfilter.network.features import FeatureLayout, require_robot
from armfilter.network.model import CollisionDepthNet, NetConfig
from armfilter.robots.model import Robot
from armfilter.util.io import write_atomic

CHECKPOINT_FORMAT = 2
"""2: with the sha256 content digest (1 had none)."""
KIND = "armfilter.collision_depth_net"


class CheckpointError(ArmfilterError):
    """A file that is not a readable armfilter model checkpoint."""


def save_model(path: str | os.PathLike, net: CollisionDepthNet, layout: FeatureLayout, robot: Robot,
               info: dict | None = None, extra: dict | None = None) -> None:
    """Write a model checkpoint (atomically). `extra` adds entries (e.g. optimizer state)."""
    payload = {"format": CHECKPOINT_FORMAT, "kind": KIND, "net": net.config.to_dict(), "layout": layout.to_dict(),
               "robot": robot.record,
               "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}, "info": info or {}}
    payload.update(extra or {})
    payload["sha256"] = content_digest(payload)
    buf = io.BytesIO()
    torch.save(payload, buf)
    write_atomic(path, buf.getvalue())


def content_digest(payload: dict) -> str:
    """sha256 over the dict's content but its own "sha256" entry: keys in sorted order, tensors
    as dtype, shape and bytes, everything else by its repr."""
    h = hashlib.sha256()

    def feed(value) -> None:
        if isinstance(value, dict):
            h.update(b"{")
            for key in sorted(value, key=str):
                h.update(repr(key).encode())
                feed(value[key])
            h.update(b"}")
        elif isinstance(value, (list, tuple)):
            h.update(b"[")
            for item in value:
                feed(item)
            h.update(b"]")
        elif isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous()
            h.update(f"tensor {t.dtype} {tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        else:
            h.update(repr(value).encode())

    feed({k: v for k, v in payload.items() if k != "sha256"})
    return h.hexdigest()


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint's dict (weights_only loading), its content digest verified;
    CheckpointError if it is not one or is damaged."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such model checkpoint")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"{path}: not a readable checkpoint (not a complete torch archive)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(f"{path}: holds objects other than tensors and plain values; armfilter does not "
                              f"unpickle them (an untrusted file could run code)") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError, KeyError, OSError) as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    if not isinstance(payload, dict) or payload.get("kind") != KIND:
        raise CheckpointError(f"{path}: not an armfilter model checkpoint")
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {payload.get('format')!r}, this armfilter reads {CHECKPOINT_FORMAT}")
    if payload.get("sha256") != content_digest(payload):
        raise CheckpointError(f"{path}: damaged (its content does not match its sha256 digest)")
    return payload


def load_model(path: str | os.PathLike, robot: Robot, layout: FeatureLayout | None = None,
               payload: dict | None = None) -> tuple[CollisionDepthNet, dict]:
    """The network of a checkpoint made for `robot` (and `layout`, when given) and its dict.
    `payload`: the checkpoint's dict when it has been read already (read_checkpoint(path))."""
    payload = payload if payload is not None else read_checkpoint(path)
    require_robot(robot, payload["robot"], f"model {path}")
    if layout is not None:
        layout.require(FeatureLayout.from_dict(payload["layout"]), f"model {path}")
    net = CollisionDepthNet(NetConfig.from_dict(payload["net"]))
    try:
        net.load_state_dict(payload["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit its architecture ({e})") from None
    return net.eval(), payload
