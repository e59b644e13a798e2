"""Files that are never seen half-written (write to a temporary name, then rename), and output
paths checked before the work that fills them starts."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from armfilter.errors import ArmfilterError


def cache_dir() -> Path:
    """Where armfilter keeps generated files: $ARMFILTER_CACHE or ~/.cache/armfilter."""
    path = Path(os.environ.get("ARMFILTER_CACHE", Path.home() / ".cache" / "armfilter"))
    path.mkdir(parents=True, exist_ok=True)
    return path


class OutputPathError(ArmfilterError):
    """An output path that cannot be written."""


def check_output(path: str | os.PathLike, folder: bool = False) -> Path:
    """Refuse, before any work, an output that cannot be written: a file at `path` in a folder
    that exists, or (folder=True) a folder at `path`, made with its parents when the work
    writes it. The folder that would receive it is probed with a temporary file, created and
    removed at once (permission bits alone do not tell: /proc allows root everything)."""
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise OutputPathError(f"{path}: exists and is not a folder")
        if not folder and path.is_dir():
            raise OutputPathError(f"{path}: is a folder, not a file")
        _probe(path if folder else path.parent, path)
        return path
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputPathError(f"cannot write {path}: {parent} is a file")
    if not folder and parent != path.parent:
        raise OutputPathError(f"cannot write {path}: the folder {path.parent} does not exist")
    _probe(parent, path)
    return path


def _probe(folder: Path, path: Path) -> None:
    """OutputPathError unless a file can be created (and removed) in `folder`."""
    try:
        fd, name = tempfile.mkstemp(prefix=".armfilter-probe-", dir=folder)
    except OSError as e:
        raise OutputPathError(f"cannot write {path}: {folder} does not take new files ({e.strerror})") from None
    os.close(fd)
    os.unlink(name)


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: str | os.PathLike, obj) -> None:
    write_atomic(path, (json.dumps(obj, indent=1) + "\n").encode())
