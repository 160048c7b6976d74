"""Reading a finished (or partly done) ``vis-annotate run`` output: its manifest, its sequences,
and each sequence's files frame by frame; the viewer and ``vis-annotate render`` both read it so.
:func:`map_sequences` runs one function per sequence, in processes when asked.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from vis_annotate.writers.instadm import read_flow
from vis_annotate.writers.instance_map import read_instance_map

__all__ = ["read_manifest", "dataset_sequences", "SequenceFiles", "map_sequences", "progress_bar"]

T = TypeVar("T")


def read_manifest(root: str | Path) -> dict | None:
    """``OUT/manifest.json``, or None when the dataset has none (yet).

    Raises:
        ValueError: the file is not valid JSON.
    """
    path = Path(root) / "manifest.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def dataset_sequences(root: str | Path, manifest: Mapping | None = None) -> list[str]:
    """The annotated sequences of a dataset: the manifest's; before the run has merged (no
    manifest yet), those whose ``.state/<seq>/done.json`` says they are complete; in a dataset
    made by other means (no ``.state``), every folder of ``image/``.

    Raises:
        FileNotFoundError: ``root`` has no ``image/`` folder (not a vis-annotate dataset).
        ValueError: no sequence.
    """
    root = Path(root)
    if not (root / "image").is_dir():
        raise FileNotFoundError(f"{root}: no image/ folder; is this the output of `vis-annotate run`?")
    if manifest is not None and manifest.get("sequences"):
        return sorted(manifest["sequences"])
    names = sorted(p.name for p in (root / "image").iterdir() if p.is_dir())
    if (root / ".state").is_dir():
        names = [n for n in names if (root / ".state" / n / "done.json").is_file()]
        if not names:
            raise ValueError(f"{root}: no sequence is done yet (no .state/<seq>/done.json)")
    if not names:
        raise ValueError(f"{root / 'image'}: no sequence folder")
    return names


@dataclass(frozen=True)
class SequenceFiles:
    """The files of one annotated sequence, frame by frame (frames in sorted file-name order).

    Attributes:
        root: the dataset folder.
        name: the sequence.
        stems: frame stems, in order.
    """

    root: Path
    name: str
    stems: list[str]

    @classmethod
    def open(cls, root: str | Path, name: str) -> SequenceFiles:
        """List a sequence's frames.

        Raises:
            FileNotFoundError: the sequence has no ``image/<seq>`` folder.
            ValueError: the folder holds no ``.jpg`` frame.
        """
        root = Path(root)
        folder = root / "image" / name
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: no such sequence in the dataset")
        # Ordered by file name, as the run and the official loader order them ("a 2" < "a-1" < "a" by
        # name, while sorting the stems puts "a" first).
        stems = [p.stem for p in sorted(folder.glob("*.jpg"), key=lambda p: p.name)]
        if not stems:
            raise ValueError(f"{folder}: no .jpg frame")
        return cls(root, name, stems)

    def __len__(self) -> int:
        return len(self.stems)

    def path(self, folder: str, t: int, suffix: str) -> Path:
        """The file of frame ``t`` in ``folder`` (``image``, ``instances``, ``flow_f``...)."""
        return self.root / folder / self.name / f"{self.stems[t]}{suffix}"

    def frame(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``t`` and its id map.

        Returns:
            ``[H, W, 3]`` uint8 RGB and ``[H, W]`` uint16 ``class_id * 1000 + track_id``.

        Raises:
            FileNotFoundError, ValueError: a file is missing or unreadable, or the sizes differ.
        """
        path = self.path("image", t, ".jpg")
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: cannot read the frame (not an image)")
        path = self.path("instances", t, ".png")
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing instance id map")
        ids = read_instance_map(path)
        _check_size(path, ids.shape, bgr.shape)
        return np.ascontiguousarray(bgr[..., ::-1]), ids

    def flows(self, t: int, size: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray] | None:
        """Flow from frame ``t`` to ``t + 1`` and back, ``[H, W, 2]`` each; None for the last frame.

        Raises:
            ValueError: a flow file is missing or unreadable, or is not of ``size`` (H, W).
        """
        if t == len(self.stems) - 1:
            return None
        pair = []
        for folder in ("flow_f", "flow_b"):
            path = self.path(folder, t, ".flo")
            pair.append(read_flow(path))
            _check_size(path, pair[-1].shape, size)
        return pair[0], pair[1]

    def forward_flows(self) -> Iterator[np.ndarray]:
        """The forward flows, ``[H, W, 2]`` each, from frame 0 to the one before the last."""
        return (read_flow(self.path("flow_f", t, ".flo")) for t in range(len(self) - 1))


def _check_size(path: Path, shape: tuple[int, ...], frame: tuple[int, ...]) -> None:
    if shape[:2] != frame[:2]:
        raise ValueError(f"{path}: size {shape[:2]} differs from the frame's {frame[:2]}")


def progress_bar(items: Iterable, enabled: bool, desc: str, unit: str = "frame", total: int | None = None):
    """``items`` counted by :func:`vis_annotate.progress.progress` when ``enabled``: a bar on a
    terminal (frame bars vanish when done), periodic lines in a log."""
    from vis_annotate.progress import progress

    return progress(items, desc, unit, total=total, enabled=enabled, leave=unit != "frame")


def map_sequences(fn: Callable[[str], T], names: Sequence[str], *, jobs: int = 1, progress: bool = False) -> list[T]:
    """``[fn(name) for name in names]``, in ``jobs`` processes when more than one (joblib), with a
    progress bar over the sequences."""
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    if jobs == 1 or len(names) < 2:
        return [fn(name) for name in progress_bar(names, progress, "sequences", "seq")]
    from joblib import Parallel, delayed

    results = Parallel(n_jobs=min(jobs, len(names)), return_as="generator")(delayed(fn)(name) for name in names)
    return list(progress_bar(results, progress, "sequences", "seq", total=len(names)))
