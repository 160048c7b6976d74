"""Training snippets from a vis-annotate dataset: three frames, their intrinsics, matched instance masks.

Reads the on-disk contract of ``DESIGN.md``::

    image/<seq>/<frame>.jpg      frames, ordered by file name
    image/<seq>/cam.txt          3x3 intrinsics of those frames (9 numbers, row-major)
    instances/<seq>/<frame>.png  uint16 id maps, class_id * 1000 + track_id, 0 = background
    train.txt, val.txt           sequence names, one a line

A snippet is a target frame ``t`` and its neighbours ``t - 1`` and ``t + 1``. For each pair
(target, neighbour) the instances are the tracks present in both frames, ordered by track id, which
vis-annotate assigns by size (track 1 is the largest), so the first ``max_instances`` are the largest.
A pixel whose track id is 0 (as in KITTI-MOTS ignore regions, ``10000``) is background.

Augmentation (``augment=True``) is one geometric transform per snippet, the same for the three
frames, all masks and ``K``: resize by a random scale in ``[1, 1.15]`` per axis, crop a random
``height x width`` window, mirror left-right with probability 0.5 (:class:`SnippetTransform`).
Instances are chosen after it, so a track cropped out of either frame of a pair leaves its slot to
the next one.

Randomness: each process draws from its own ``numpy.random.Generator`` seeded with
``torch.initial_seed()``. In a ``DataLoader`` worker that seed is ``base_seed + worker_id``, with
``base_seed`` drawn from the main process's torch RNG (or the loader's ``generator``) each time an
iterator starts: workers never repeat each other, epochs differ, and calling ``torch.manual_seed(s)``
before the loader repeats a run exactly. With ``num_workers=0`` the seed is the main process's.
Under DistributedDataParallel seed each rank differently (``seed + rank``), or ranks draw alike.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from insta_dm.geometry import crop_intrinsics, scale_intrinsics
from vis_annotate.writers.mots import OBJECT_ID_BASE as _TRACK_MODULUS  # object id = class_id * 1000 + track_id

__all__ = ["MAX_SCALE", "SPLITS", "SnippetTransform", "VISDataset", "read_intrinsics"]

SPLITS = ("train", "val")
MAX_SCALE = 1.15
"""Largest random scale of the augmentation (the peers' value)."""


def read_intrinsics(path: str | Path) -> np.ndarray:
    """Read a ``cam.txt``: nine numbers, row-major.

    Returns:
        ``[3, 3]`` float64 intrinsics.

    Raises:
        ValueError: not nine finite numbers, or a last row other than ``0 0 1``.
    """
    try:
        K = np.array(Path(path).read_text().split(), dtype=np.float64)
    except ValueError:
        raise ValueError(f"{path}: expected 9 numbers (3x3 intrinsics), found text that is not a number") from None
    if K.size != 9 or not np.isfinite(K).all():
        raise ValueError(f"{path}: expected 9 finite numbers (3x3 intrinsics), got {K.size} values")
    K = K.reshape(3, 3)
    if not np.array_equal(K[2], [0, 0, 1]) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{path}: not pinhole intrinsics (expected fx, fy > 0 and a last row 0 0 1), got {K.tolist()}")
    return K


@dataclass(frozen=True)
class SnippetTransform:
    """One geometric transform for every frame and mask of a snippet, and the intrinsics that follow it.

    The stored frames are resized to ``resized``, the ``size`` window at ``(top, left)`` is cut out,
    and the result is mirrored left-right if ``flip``. Pixel ``(u, v)`` is the pixel centre, so a
    resize by ``s`` maps ``u' = s (u + 0.5) - 0.5`` and ``fx' = s fx``, ``cx' = s (cx + 0.5) - 0.5``;
    the crop subtracts ``(left, top)``; the flip maps ``u' = W - 1 - u``.

    Attributes:
        resized: ``(H', W')`` the stored frames are resized to.
        top: first row kept. left: first column kept.
        size: ``(H, W)`` of the output.
        flip: mirror left-right.
    """

    resized: tuple[int, int]
    top: int
    left: int
    size: tuple[int, int]
    flip: bool

    @classmethod
    def resize(cls, height: int, width: int) -> SnippetTransform:
        """Resize only, to ``height x width``."""
        return cls((height, width), 0, 0, (height, width), False)

    @classmethod
    def random(
        cls, rng: np.random.Generator, height: int, width: int, *, max_scale: float = MAX_SCALE
    ) -> SnippetTransform:
        """The training augmentation: scales ``sx, sy`` drawn independently from ``[1, max_scale]``
        (of the ``height x width`` output), a uniform crop back to that size, a flip with p = 0.5."""
        sx, sy = rng.uniform(1.0, max_scale, size=2)
        resized = (int(round(height * sy)), int(round(width * sx)))
        top = int(rng.integers(0, resized[0] - height + 1))
        left = int(rng.integers(0, resized[1] - width + 1))
        return cls(resized, top, left, (height, width), bool(rng.random() < 0.5))

    def _apply(self, array: np.ndarray, interpolation: int) -> np.ndarray:
        if array.shape[:2] != self.resized:
            array = cv2.resize(array, self.resized[::-1], interpolation=interpolation)
        array = array[self.top : self.top + self.size[0], self.left : self.left + self.size[1]]
        return np.ascontiguousarray(array[:, ::-1] if self.flip else array)

    def image(self, rgb: np.ndarray) -> np.ndarray:
        """``[H0, W0, 3]`` uint8 -> ``[H, W, 3]`` uint8 (area interpolation to shrink, linear to enlarge)."""
        shrinks = self.resized[0] <= rgb.shape[0] and self.resized[1] <= rgb.shape[1]
        return self._apply(rgb, cv2.INTER_AREA if shrinks else cv2.INTER_LINEAR)

    def labels(self, label_map: np.ndarray) -> np.ndarray:
        """``[H0, W0]`` integer labels -> ``[H, W]`` (nearest neighbour of each pixel centre)."""
        return self._apply(label_map, cv2.INTER_NEAREST_EXACT)

    def intrinsics(self, K: np.ndarray, stored: tuple[int, int]) -> np.ndarray:
        """The intrinsics of the transformed frames.

        After a flip they describe the mirrored scene (camera ``x`` negated), which is what the
        flipped frame shows: ``cx' = W - 1 - cx`` and the skew changes sign.

        Args:
            K: ``[3, 3]`` intrinsics of the stored frames.
            stored: ``(H0, W0)`` of the stored frames.

        Returns:
            ``[3, 3]`` float64.
        """
        (h0, w0), (h, w) = stored, self.resized
        K_t = scale_intrinsics(torch.from_numpy(np.asarray(K, dtype=np.float64))[None], w / w0, h / h0)
        K = crop_intrinsics(K_t, self.left, self.top)[0].numpy()
        if self.flip:
            K[0, 1], K[0, 2] = -K[0, 1], self.size[1] - 1 - K[0, 2]
        return K


@dataclass(frozen=True)
class _Sequence:
    name: str
    frames: tuple[str, ...]  # stems in file-name order
    K: np.ndarray  # [3, 3] at the stored size


def _examples(names: list[str], limit: int = 3) -> str:
    return ", ".join(names[:limit]) + (" ..." if len(names) > limit else "")


def _scan(root: Path, split: str | None) -> list[_Sequence]:
    """The sequences of a split, checked against the contract (one error listing every problem)."""
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset folder")
    for sub in ("image", "instances"):
        if not (root / sub).is_dir():
            raise FileNotFoundError(f"{root} is not a vis-annotate dataset: it has no {sub}/ folder")
    if split is None:
        names = sorted(p.name for p in (root / "image").iterdir() if p.is_dir())
    elif split in SPLITS:
        listing = root / f"{split}.txt"
        if not listing.is_file():
            raise FileNotFoundError(
                f"{root} is not a vis-annotate dataset: it has no {split}.txt (the {split} sequences)"
            )
        names = [line.strip() for line in listing.read_text(encoding="utf-8").splitlines() if line.strip()]
    else:
        raise ValueError(f"split: expected one of {SPLITS} or None, got {split!r}")

    sequences, problems = [], []
    for name in names:
        sequence, found = _read_sequence(root, name)
        problems += found
        if sequence is None or found:
            continue
        if len(sequence.frames) < 3:
            warnings.warn(
                f"{root}: sequence {name} has {len(sequence.frames)} frame(s), a snippet needs 3; skipped",
                stacklevel=3,
            )
        else:
            sequences.append(sequence)
    if problems:
        raise ValueError(f"{root} is not a vis-annotate dataset: {'; '.join(problems)}")
    return sequences


def _read_sequence(root: Path, name: str) -> tuple[_Sequence | None, list[str]]:
    """One sequence's frames and intrinsics, and what is wrong with its files."""
    image_dir, instance_dir = root / "image" / name, root / "instances" / name
    for folder in (image_dir, instance_dir):
        if not folder.is_dir():
            return None, [f"{folder.relative_to(root)}/ is missing"]
    frames = [p.stem for p in sorted(image_dir.glob("*.jpg"), key=lambda p: p.name)]
    maps = {p.stem for p in instance_dir.glob("*.png")}
    lacking, extra = [f for f in frames if f not in maps], sorted(maps - set(frames))
    problems = []
    if lacking:
        problems.append(f"instances/{name}/ lacks the id maps of {len(lacking)} frame(s) ({_examples(lacking)})")
    if extra:
        problems.append(
            f"instances/{name}/ has {len(extra)} id map(s) of no frame in image/{name}/ ({_examples(extra)})"
        )
    cam = image_dir / "cam.txt"
    if not cam.is_file():
        return None, [*problems, f"image/{name}/cam.txt is missing"]
    try:
        K = read_intrinsics(cam)
    except ValueError as err:
        return None, [*problems, str(err)]
    return _Sequence(name, tuple(frames), K), problems


def _read_image(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: cannot read the frame (missing or not an image)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_track_map(path: Path) -> np.ndarray:
    """An id map as ``[H, W]`` uint16 track ids (0 = background)."""
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if ids is None:
        raise ValueError(f"{path}: cannot read the instance id map (missing or not an image)")
    if ids.ndim != 2 or ids.dtype != np.uint16:
        raise ValueError(f"{path}: expected a single-channel 16-bit PNG id map, got {ids.dtype} {list(ids.shape)}")
    objects = np.unique(ids)
    tracks = objects % _TRACK_MODULUS
    objects, tracks = objects[tracks > 0], tracks[tracks > 0]
    if len(np.unique(tracks)) < len(tracks):
        raise ValueError(f"{path}: one track id under two class ids (object ids {objects.tolist()})")
    return ids % _TRACK_MODULUS


def matched_masks(tgt: np.ndarray, ref: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first ``n`` tracks (by id) present in both track maps ``[H, W]``: their ids ``[n_j]`` and
    masks ``[n_j, H, W]`` bool in each frame."""
    present = [np.bincount(m.ravel(), minlength=_TRACK_MODULUS) > 0 for m in (tgt, ref)]
    ids = np.flatnonzero(present[0][1:] & present[1][1:])[:n] + 1
    return ids, tgt == ids[:, None, None], ref == ids[:, None, None]


class VISDataset(torch.utils.data.Dataset):
    """Three-frame snippets of a vis-annotate dataset (layout, instance choice, augmentation and
    seeding in the module docstring).

    Args:
        root: the dataset folder.
        split: ``"train"`` or ``"val"`` (the sequences in ``root/train.txt`` or ``val.txt``), or
            ``None`` for every sequence in ``image/``.
        height: ``H`` of the returned frames.
        width: ``W`` of the returned frames.
        max_instances: ``N``, the instance slots per pair.
        augment: random scale, crop and flip; otherwise the frames are only resized.

    Raises:
        FileNotFoundError: ``root``, ``image/``, ``instances/`` or the split file is missing.
        ValueError: a listed sequence is missing or inconsistent (frames without id maps, id maps
            without frames, no or a bad ``cam.txt``); one error names the folder and every problem.

    Sequences of fewer than 3 frames are skipped with a warning.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        *,
        height: int,
        width: int,
        max_instances: int = 3,
        augment: bool = True,
    ) -> None:
        for name, value, least in (("height", height, 1), ("width", width, 1), ("max_instances", max_instances, 0)):
            if not isinstance(value, int) or value < least:
                raise ValueError(f"{name}: expected an integer >= {least}, got {value!r}")
        self.root = Path(root)
        self.split = split
        self.height, self.width = height, width
        self.max_instances = max_instances
        self.augment = augment
        self.sequences = _scan(self.root, split)
        self._snippets = [(s, t) for s, seq in enumerate(self.sequences) for t in range(1, len(seq.frames) - 1)]
        self._rng: np.random.Generator | None = None
        self._rng_seed: int | None = None

    def __len__(self) -> int:
        """The number of snippets: every frame with both neighbours is a target."""
        return len(self._snippets)

    def _generator(self) -> np.random.Generator:
        # Re-seeded when the process's torch seed changes: a copy of the dataset in a new DataLoader
        # worker starts its own stream instead of continuing the parent's.
        seed = torch.initial_seed()
        if self._rng is None or self._rng_seed != seed:
            self._rng, self._rng_seed = np.random.default_rng(seed), seed
        return self._rng

    def __getitem__(self, index: int) -> dict:
        """One snippet, augmented with this process's generator (see the module docstring)."""
        return self.snippet(index, self._generator() if self.augment else None)

    def snippet(self, index: int, rng: np.random.Generator | None = None) -> dict:
        """One snippet, augmented (when ``augment``) with draws from ``rng``.

        The trainer passes a generator seeded by (seed, epoch, position), so a resumed run sees the
        very augmentation an uninterrupted one would have.

        Returns:
            A dict:

            - ``"tgt"``: ``[3, H, W]`` float32 RGB in ``[0, 1]``, frame ``t``.
            - ``"refs"``: ``[2, 3, H, W]`` frames ``t - 1`` and ``t + 1``.
            - ``"K"``: ``[3, 3]`` float32 intrinsics of these frames.
            - ``"tgt_masks"``: ``[2, N, H, W]`` float32 in ``{0, 1}``; pair ``j`` = (target,
              ``refs[j]``): the first ``n_j`` tracks present in both, by track id, then zeros.
            - ``"ref_masks"``: ``[2, N, H, W]`` the same tracks, same slots, in ``refs[j]``.
            - ``"num_instances"``: ``[2]`` int64 ``n_j``.
            - ``"track_ids"``: ``[2, N]`` int64, 0 for an empty slot.
            - ``"sequence"``, ``"frame"``: the target's sequence name and frame stem.

        Raises:
            ValueError: a file of the snippet cannot be read, or the frames and id maps differ in size.
        """
        if not 0 <= index < len(self):
            raise IndexError(f"snippet {index} out of range for a dataset of {len(self)}")
        s, t = self._snippets[index]
        seq = self.sequences[s]
        stems = (seq.frames[t], seq.frames[t - 1], seq.frames[t + 1])
        images = [_read_image(self.root / "image" / seq.name / f"{stem}.jpg") for stem in stems]
        tracks = []
        for stem, image in zip(stems, images):
            path = self.root / "instances" / seq.name / f"{stem}.png"
            tracks.append(read_track_map(path))
            if image.shape[:2] != images[0].shape[:2] or tracks[-1].shape != image.shape[:2]:
                raise ValueError(
                    f"{path}: frames and id maps of one snippet must share a size, got id map {list(tracks[-1].shape)}"
                    f", frame {list(image.shape[:2])}, target frame {list(images[0].shape[:2])}"
                )

        size = (self.height, self.width)
        if self.augment and rng is None:
            raise ValueError("snippet: an augmenting dataset needs a random generator")
        transform = SnippetTransform.random(rng, *size) if self.augment else SnippetTransform.resize(*size)
        K = transform.intrinsics(seq.K, images[0].shape[:2])
        frames = np.stack([transform.image(image) for image in images])  # [3, H, W, 3]
        tracks = [transform.labels(track) for track in tracks]

        N = self.max_instances
        tgt_masks = np.zeros((2, N, *size), dtype=np.float32)
        ref_masks = np.zeros((2, N, *size), dtype=np.float32)
        track_ids = np.zeros((2, N), dtype=np.int64)
        for j, ref in enumerate(tracks[1:]):
            ids, in_tgt, in_ref = matched_masks(tracks[0], ref, N)
            tgt_masks[j, : len(ids)], ref_masks[j, : len(ids)], track_ids[j, : len(ids)] = in_tgt, in_ref, ids

        images_t = torch.from_numpy(frames).permute(0, 3, 1, 2).float().div_(255).contiguous()
        return {
            "tgt": images_t[0],
            "refs": images_t[1:],
            "K": torch.from_numpy(K).float(),
            "tgt_masks": torch.from_numpy(tgt_masks),
            "ref_masks": torch.from_numpy(ref_masks),
            "num_instances": torch.from_numpy((track_ids > 0).sum(1)),
            "track_ids": torch.from_numpy(track_ids),
            "sequence": seq.name,
            "frame": stems[0],
        }
