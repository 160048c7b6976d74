"""Atomic file writes: a temporary file in the same folder, then ``os.replace``."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "write_bytes"]


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it onto ``path``.

    The temporary name is hidden and ends in ``.tmp``, so a file left by a killed job never
    matches the loader's ``*.jpg`` / ``*.npy`` / ``*.flo`` globs; it is unique per process and
    call, so parallel jobs never share one. On an exception the temporary file is removed and
    ``path`` is left as it was.

    Args:
        path: the final file; its parent folders are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (parent folders created)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
