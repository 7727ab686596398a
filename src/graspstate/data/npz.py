"""Reading ``.npz`` archives (trial samples, saved models) with errors that name the file."""

from __future__ import annotations

import io
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from graspstate.errors import InputError


def read_npz(path: Path, names: Sequence[str] | None = None, data: bytes | None = None
             ) -> dict[str, np.ndarray]:
    """The arrays ``names`` (every array if None) of the ``.npz`` archive at ``path``.

    ``data``: the archive's bytes, already read from ``path`` (a caller that also checks
    them, e.g. against a checksum, parses exactly what it checked); ``path`` then only names
    the file in errors. Loaded without pickle. InputError naming the file when it is
    missing, is not a readable archive (truncated, empty, a single ``.npy`` array, another
    kind of file), or lacks one of ``names`` (the field is the first missing array's name).
    """
    if data is None and not path.is_file():
        raise InputError("missing file", file=path)
    try:
        loaded = np.load(path if data is None else io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise InputError("not a readable .npz archive (a single .npy array)", file=path)
        with loaded as npz:
            wanted = list(npz.files) if names is None else list(names)
            missing = [k for k in wanted if k not in npz.files]
            if missing:
                raise InputError("missing array", file=path, field=missing[0])
            return {k: npz[k] for k in wanted}
    except InputError:
        raise
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as exc:
        raise InputError(f"not a readable .npz archive ({type(exc).__name__}: {exc})",
                         file=path) from None
