"""Atomic file writes (temp file in the same folder, fsync, rename, fsync of the folder) and
advisory locks.

The folder's fsync makes the rename itself durable: without it a power cut shortly after a
save can bring back the old file, or no file, though the new one was complete on disk."""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# mkstemp makes files 0600; a finished file gets the mode a plain open() would give it.
FILE_MODE = 0o666 & ~_current_umask()
DIR_MODE = 0o777 & ~_current_umask()


def stage_dir(parent: Path, name: str) -> Path:
    """A new hidden folder ``parent/.stage-<name>-*`` with a plain folder's mode, to fill and
    then rename into place (a half-built folder is never seen under its final name)."""
    stage = Path(tempfile.mkdtemp(prefix=f".stage-{name}-", dir=parent))
    os.chmod(stage, DIR_MODE)  # mkdtemp makes it 0700
    return stage


def fsync_dir(folder: str | Path) -> None:
    """Flush ``folder``'s entries (a rename or a new name in it) to disk."""
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_file(path: str | Path) -> None:
    """Flush ``path``'s contents to disk (a file written by another library, or copied)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def durable_replace(src: str | Path, dst: str | Path) -> None:
    """``os.replace(src, dst)`` of a temp file in ``dst``'s folder, then fsync of that folder."""
    os.replace(src, dst)
    fsync_dir(Path(dst).parent)


def atomic_write(path: str | Path, writer: Callable[[IO[bytes]], None]) -> None:
    """Write ``path`` through ``writer(file)``; readers see the old or the new file, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fchmod(fh.fileno(), FILE_MODE)
            os.fsync(fh.fileno())
        durable_replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def json_default(value: Any) -> Any:
    """NumPy scalars and arrays as the Python numbers and lists they hold (``np.float32``,
    ``np.int64`` in a trial's ``extra`` were a bare TypeError)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON: {value!r}")


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """``obj`` as indented JSON, atomically; NumPy scalars and arrays are written as
    numbers and lists."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=json_default)
                      + "\n")


@contextlib.contextmanager
def file_lock(path: str | Path) -> Iterator[None]:
    """Exclusive advisory lock on ``path`` (created if needed), released on exit."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def atomic_write_png(path: str | Path, figure: Any, **savefig_kwargs: Any) -> Path:
    """Render a matplotlib figure to PNG and write it atomically; the caller closes it."""
    buf = io.BytesIO()
    figure.savefig(buf, format="png", **savefig_kwargs)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)
