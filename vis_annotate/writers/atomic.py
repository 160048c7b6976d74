"""Atomic file writes: a temporary file in the same folder, then ``os.replace``; and
:func:`sync_to_disk`, which a marker that vouches for files (``done.json``, ``manifest.json``)
waits on.

A write that fails because of the output folder itself (no space left, a read-only file system,
no permission) raises :class:`OutputError`, one line that names the folder and the cause: the run
stops there, since every later write would fail the same way.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import json
import os
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

__all__ = ["OutputError", "atomic_path", "output_errors", "sync_to_disk", "write_bytes", "write_json"]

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


@functools.cache
def _syncfs() -> Callable[[int], int] | None:
    """libc's ``syncfs(2)`` (Linux), None where there is none."""
    try:
        return ctypes.CDLL(None, use_errno=True).syncfs
    except (OSError, AttributeError):
        return None


def sync_to_disk(folder: str | Path) -> None:
    """Wait until what has been written to ``folder``'s file system is on its disk.

    A rename is atomic against a crash of the process, not against a power cut: the kernel may
    write the renamed name before the data, and a marker written after the files it vouches for
    could then survive them, empty. Writes that fail late (a full disk or quota on a network file
    system) fail here too, instead of nowhere. ``syncfs(2)`` flushes that file system only;
    ``sync(2)``, everything, where there is no ``syncfs``.

    Raises:
        OutputError: the file system reports that a write failed (no space left, quota...).
    """
    syncfs = _syncfs()
    with output_errors(folder):
        if syncfs is None:
            os.sync()
            return
        fd = os.open(folder, os.O_RDONLY)
        try:
            if syncfs(fd) != 0:
                code = ctypes.get_errno()
                raise OSError(code, os.strerror(code), str(folder))
        finally:
            os.close(fd)
