"""Model weights from a local file only: a ``state_dict`` the user names, or the torchvision cache.

Weights are never downloaded. A torchvision weights entry (``Raft_Large_Weights.C_T_SKHT_K_V2``,
``MaskRCNN_ResNet50_FPN_V2_Weights.COCO_V1``, ``ResNet18_Weights.IMAGENET1K_V1``) names the file its
builder would download; when the user gives no file, that file must already be in the torch hub
cache (``$TORCH_HOME/hub/checkpoints/``). Either way the file is loaded with ``weights_only=True``,
and a file that is not this model's ``state_dict`` (truncated, another model's, a pickled module) is
one error that names it. Both packages load their weights here (vis-annotate's Mask R-CNN and RAFT,
insta-dm's ImageNet encoder).

:func:`file_record` names a file and the first 12 hex digits of its SHA-256 for the run's records
(hashed once per process); a file of the cache must match the hash prefix in its name (torchvision
names them ``<name>-<sha256 prefix>.pth``).
"""

from __future__ import annotations

import hashlib
import pickle
import re
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

__all__ = ["cached_weights_path", "weights_path", "load_weights", "state_dict_differences", "file_sha256", "file_record"]

_HASH_IN_NAME = re.compile(r"-([a-f0-9]{8,})\.")  # torch.hub's convention for checkpoint names


def cached_weights_path(entry: Any) -> Path:
    """Where the torch hub cache keeps the file of a torchvision weights entry."""
    import torch

    return Path(torch.hub.get_dir()) / "checkpoints" / Path(entry.url).name


def weights_path(weights: str | Path | None, entry: Any, *, what: str, option: str) -> Path:
    """The file to load: ``weights``, or else the cached file of the torchvision entry ``entry``.

    Args:
        weights: a ``state_dict`` file (``torch.save(model.state_dict(), path)``), or None.
        entry: the torchvision weights enum value whose cached file stands in for ``weights``
            (needed only when ``weights`` is None).
        what: the model's name, for messages (``"RAFT"``).
        option: the command-line option that gives a file, for messages (``"--raft-weights"``).

    Raises:
        FileNotFoundError: the file is missing; the message says where to put it.
    """
    if weights is not None:
        path = Path(weights)
        if not path.is_file():
            raise FileNotFoundError(f"{what} weights file {path} does not exist")
        return path
    path = cached_weights_path(entry)
    if not path.is_file():
        raise FileNotFoundError(
            f"{what} weights {entry} are not in the torch hub cache: put {path.name} in {path.parent} "
            f"(or pass {option} FILE); weights are never downloaded (the file is {entry.url})"
        )
    return path


def load_weights(
    net: Any,
    path: Path,
    *,
    what: str,
    ignore: tuple[str, ...] = (),
    others: dict[str, Callable[[], Any]] | None = None,
) -> Any:
    """Load ``net``'s parameters from the ``state_dict`` file ``path``.

    Batch norm counters (``num_batches_tracked``) may be missing from the file: files saved before
    PyTorch 0.4 lack them, and torch starts them at 0.

    Args:
        net: the ``torch.nn.Module``, built without weights.
        path: the file (see :func:`weights_path`).
        what: the model's name, for messages (``"RAFT raft_large"``).
        ignore: prefixes of the file's entries that ``net`` does not have and that are left out
            (``("fc.",)``: a classifier of the file's model).
        others: the models the file may be meant for instead, as ``hint -> builder of that model
            without weights`` (``{"Mask R-CNN v1: pass --segmenter-model v1": ...}``): a file that
            does not fit ``net`` is tried on each, and the message names the one it fits.

    Returns:
        ``net``, its parameters loaded.

    Raises:
        ValueError: the file is not a ``state_dict`` of this model that torch can load safely
            (one line: the file, and what is wrong with it).
    """
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # an unpickling, zip or EOF error, depending on how the file is broken
        # weights_only refuses pickled objects (a whole model, say) and bytes that are no pickle at all
        # alike, in a message of many lines; only the first names an "Unsupported global".
        if not isinstance(e, pickle.UnpicklingError):
            reason = _first_line(e)
        elif "Unsupported global" in str(e):
            reason = "it pickles objects other than tensors"
        else:
            reason = "not a file torch.save wrote"
        raise ValueError(
            f"{path}: not a {what} state_dict torch can load safely ({type(e).__name__}: {reason}); "
            "expected a file written by torch.save(model.state_dict(), path)"
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path}: expected a {what} state_dict (parameter names -> tensors), got {_describe(state)}")
    if ignore:
        state = {k: v for k, v in state.items() if not k.startswith(ignore)}
    if mismatch := _mismatch(net.state_dict(), state):
        fits = [hint for hint, build in (others or {}).items() if not _mismatch(build().state_dict(), state)]
        hint = f"; they are the weights of {fits[0]}" if fits else ""
        raise ValueError(f"{path}: not the weights of this {what} model ({mismatch}){hint}")
    try:
        net.load_state_dict(state)
    except RuntimeError as e:
        raise ValueError(f"{path}: not the weights of this {what} model ({_first_line(e)})") from None
    return net


def state_dict_differences(expected: dict, found: dict) -> tuple[list[str], list[str], list[str]]:
    """What keeps ``found`` from loading into a model whose ``state_dict`` is ``expected``: the keys
    missing from it (BatchNorm's ``num_batches_tracked`` counters aside), its keys the model does
    not have, and the keys whose value is not a tensor of the model's shape."""
    import torch

    missing = [k for k in expected if k not in found and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in found if k not in expected]
    shapes = [
        k
        for k, v in expected.items()
        if k in found and (not isinstance(found[k], torch.Tensor) or found[k].shape != v.shape)
    ]
    return missing, unexpected, shapes


def _mismatch(expected: dict, found: dict) -> str:
    """What keeps ``found`` from loading into a model whose ``state_dict`` is ``expected`` ('' if nothing)."""
    missing, unexpected, other = state_dict_differences(expected, found)
    shapes = [f"{k} {tuple(getattr(found[k], 'shape', ()))} instead of {tuple(expected[k].shape)}" for k in other]
    parts = []
    if missing:
        parts.append(f"{len(missing)} of its {len(expected)} entries missing, e.g. {missing[0]!r}")
    if unexpected:
        parts.append(f"{len(unexpected)} unknown entries, e.g. {unexpected[0]!r}")
    if shapes:
        parts.append(f"{len(shapes)} of other shapes, e.g. {shapes[0]}")
    return "; ".join(parts)


def _describe(value: object) -> str:
    if isinstance(value, dict):
        return f"a dict with keys {sorted(map(str, value))[:5]}"
    return type(value).__name__


def _first_line(e: Exception) -> str:
    lines = str(e).strip().splitlines()
    return re.sub(r"\x1b\[[0-9;]*m", "", lines[0]) if lines else "no message"


@lru_cache(maxsize=32)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file (hex), computed once per process while its size and time stay the same."""
    p = Path(path).resolve()
    st = p.stat()
    return _sha256(str(p), st.st_size, st.st_mtime_ns)


def file_record(path: str | Path, *, cached: bool = False) -> dict[str, str]:
    """``{"file": name, "sha256": first 12 hex digits}`` of a file, for the run's records.

    Args:
        path: the file.
        cached: the file is a torch hub cache entry, whose name carries its hash prefix.

    Raises:
        ValueError: a cached file's SHA-256 does not start with the prefix in its name
            (``raft_small_C_T_V2-01064c6d.pth``): a broken copy, or another file under its name.
    """
    path = Path(path)
    sha = file_sha256(path)
    named = _HASH_IN_NAME.search(path.name) if cached else None
    if named and not sha.startswith(named.group(1)):
        raise ValueError(
            f"{path}: its SHA-256 starts with {sha[: len(named.group(1))]}, its name says {named.group(1)}: "
            "a broken or different file; copy the original file there again"
        )
    return {"file": path.name, "sha256": sha[:12]}
