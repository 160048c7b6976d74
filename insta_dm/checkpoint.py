"""Training checkpoints: everything a run needs to continue exactly, in files ``torch.load`` reads
with ``weights_only=True``.

``RUN/checkpoints/step_00001000.pt`` holds the model (DepthNet, Ego-PoseNet, Obj-PoseNet, ``p_h``),
the optimiser, the learning-rate schedule, the gradient scaler, the random number generators, the
step (batches trained) and the run's configuration. Files are written atomically, so a run killed
while saving leaves the previous checkpoint intact (and a temporary file, which
:func:`sweep_temporaries` removes when the run starts again); a full disk is one line naming the
folder.
"""

from __future__ import annotations

import os
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vis_annotate.errors import UserError
from vis_annotate.writers.atomic import atomic_path

__all__ = [
    "CHECKPOINT_FORMAT",
    "checkpoint_path",
    "list_checkpoints",
    "resolve_checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "rng_state",
    "set_rng_state",
    "sweep_temporaries",
]

#: Bumped when the checkpoint layout changes.
CHECKPOINT_FORMAT = 1
_NAME = re.compile(r"^step_(\d{8})\.pt$")
_TEMPORARY = re.compile(r"^\.step_\d{8}\.pt\.(\d+)\.[0-9a-f]{8}\.tmp$")


def checkpoint_path(run: str | Path, step: int) -> Path:
    """``RUN/checkpoints/step_{step:08d}.pt``."""
    return Path(run) / "checkpoints" / f"step_{step:08d}.pt"


def list_checkpoints(run: str | Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of a run's checkpoints, oldest first."""
    folder = Path(run) / "checkpoints"
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return sorted(found)


def resolve_checkpoint(path: str | Path) -> Path:
    """``path`` itself, or for a run folder (or its ``checkpoints/``) its newest checkpoint.

    Raises:
        FileNotFoundError: no such file, or a run folder without checkpoints.
    """
    path = Path(path)
    if path.is_dir():
        # RUN, or RUN/checkpoints itself
        found = list_checkpoints(path) or (list_checkpoints(path.parent) if path.name == "checkpoints" else [])
        if not found:
            raise FileNotFoundError(
                f"{path}: a folder without checkpoints/step_*.pt (expected a run folder or a .pt file)"
            )
        return found[-1][1]
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    return path


def rng_state() -> dict[str, Any]:
    """The states of torch's, NumPy's and Python's global generators, as plain tensors and lists."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, gauss],
        "python": list(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (plus the format number) to ``path`` atomically.

    Raises:
        OutputError: the folder cannot be written (no space left, read-only, no permission): one
            line naming it; the previous checkpoint is intact.
    """
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save({"format": CHECKPOINT_FORMAT, **payload}, f)
        f.flush()
        os.fsync(f.fileno())  # on the disk before its name: resume loads the newest by name
    return path


def sweep_temporaries(run: str | Path) -> list[Path]:
    """Remove the temporary files of checkpoint saves that were killed (``checkpoints/.step_*.tmp``
    of any process but this one); returns what was removed.

    Call it holding the run's lock: no other process then writes checkpoints there.
    """
    folder = Path(run) / "checkpoints"
    if not folder.is_dir():
        return []
    removed = []
    for p in folder.iterdir():
        m = _TEMPORARY.match(p.name)
        if m and int(m.group(1)) != os.getpid():
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``.

    Raises:
        FileNotFoundError: no such file.
        UserError: the file is not a checkpoint of this format (names the file and what is wrong).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # a truncated or foreign file: pickle, zip and unpickler errors alike
        raise UserError(f"{path}: not an insta-dm checkpoint ({_unreadable(e)})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT or "model" not in payload:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise UserError(f"{path}: not an insta-dm checkpoint of format {CHECKPOINT_FORMAT} (found {found!r})")
    return payload


def _unreadable(e: Exception) -> str:
    """Why torch could not read a file, in a few words: weights_only's message runs to many lines
    (and suggests weights_only=False, which would run the file's pickled code)."""
    import pickle

    expected = "expected RUN/checkpoints/step_*.pt of insta-dm train"
    if isinstance(e, pickle.UnpicklingError) and "Unsupported global" in str(e):
        return f"it pickles objects other than tensors; {expected}"
    if isinstance(e, RuntimeError) and "zip archive" in str(e):  # torch's own format, cut short or damaged
        return f"a damaged torch file ({str(e).strip().splitlines()[0]})"
    return f"not a file torch.save wrote; {expected}"
