"""Atomic file writes: a temporary file in the same folder, then ``os.replace``.

A write that fails because of the output folder itself (no space left, a read-only file system,
no permission) raises :class:`OutputError`, one line that names the folder and the cause: the run
stops there, since every later write would fail the same way.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

__all__ = ["OutputError", "atomic_path", "output_errors", "write_bytes", "write_json"]

# errno -> (what is wrong, what to do)
_CAUSES = {
    errno.ENOSPC: ("no space left on the device", "free some space and run again: what is done is kept"),
    errno.EDQUOT: ("disk quota exceeded", "free some space and run again: what is done is kept"),
    errno.EROFS: ("read-only file system", "choose another --output"),
    errno.EACCES: ("permission denied", "choose another --output, or make it writable"),
    errno.EPERM: ("operation not permitted", "choose another --output, or make it writable"),
}


class OutputError(OSError):
    """The output folder cannot be written: no space left, read-only, no permission.

    ``str(error)`` is ``"<folder>: <cause> (<what to do>)"``; ``errno`` is the cause's.
    """


@contextlib.contextmanager
def output_errors(folder: str | Path) -> Iterator[None]:
    """Turn an OSError of the block that :class:`OutputError` covers into one, naming ``folder``;
    other errors pass unchanged."""
    try:
        yield
    except OSError as e:
        cause = _CAUSES.get(e.errno)
        if cause is None or isinstance(e, OutputError):
            raise
        error = OutputError(f"{folder}: {cause[0]} ({cause[1]})")
        error.errno = e.errno
        raise error from e


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it onto ``path``.

    The temporary name is hidden and ends in ``.tmp``, so a file left by a killed job never
    matches the loader's ``*.jpg`` / ``*.npy`` / ``*.flo`` globs; it is unique per process and
    call, so parallel jobs never share one. On an exception the temporary file is removed and
    ``path`` is left as it was.

    Args:
        path: the final file; its parent folders are created.

    Raises:
        OutputError: the folder cannot be written (no space left, read-only, no permission).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with output_errors(path.parent):
            path.parent.mkdir(parents=True, exist_ok=True)
            yield tmp
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes(path: str | Path, *chunks: bytes | memoryview | np.ndarray) -> None:
    """Write ``chunks`` one after the other to ``path``, atomically (parent folders created).

    A chunk is anything with a C-contiguous buffer (bytes, a memoryview, a numpy array, whose
    bytes in memory order are written): a header and a large array go out without first being
    joined into one copy.
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        for chunk in chunks:
            f.write(chunk)


def write_json(path: str | Path, obj: Any, *, indent: int | None = None) -> None:
    """Write ``obj`` as JSON and a final newline, atomically (parent folders created).

    Args:
        path: the ``.json`` file.
        obj: anything :func:`json.dumps` takes.
        indent: None writes compact JSON (no spaces: the large dataset files); a number indents
            nested levels by that many spaces (files people read).
    """
    separators = (",", ":") if indent is None else None
    write_bytes(path, (json.dumps(obj, indent=indent, separators=separators) + "\n").encode("utf-8"))
