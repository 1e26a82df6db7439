"""Atomic file writes, the one implementation of the project.

A file a reader can see is complete: it is written under a temporary name in the same folder
(``.tmp-*``, which ``Store.clean_partials`` removes after a kill), flushed to disk, then renamed
over the final name. Nothing here imports the rest of the project, so any layer may use it.

- ``atomic_write(path, data)``: bytes or text;
- ``atomic_path(path)``: a context manager yielding a temporary path for writers that open the
  file themselves (h5py, safetensors, matplotlib); renamed into place when the block succeeds,
  removed when it raises.
"""
from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager

TMP_PREFIX = ".tmp-"


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "", mode: int = 0o644) -> Iterator[str]:
    final = os.path.abspath(os.fspath(path))
    d = os.path.dirname(final)
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, suffix=suffix, dir=d)
    os.close(fd)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, mode)
        os.replace(tmp, final)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def atomic_write(path: str | os.PathLike, data: bytes | str) -> str:
    """Writes ``data`` (text as UTF-8) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
    return os.fspath(path)
