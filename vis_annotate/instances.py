"""The data passed between stages: per-frame detections, tracked instances and what is known of each track.

All masks are boolean numpy arrays ``[N, H, W]``; ``N`` may be zero. Category ids are COCO ids
(person 1, bicycle 2, car 3, motorcycle 4, bus 6, train 7, truck 8) until a writer maps them to
the dataset's own class ids (see :mod:`vis_annotate.classes`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from vis_annotate.masks import BoxedMask

__all__ = ["Detections", "TrackedInstances", "TrackInfo", "TrackedSequence", "frame_runs"]


def _check(masks: np.ndarray, *columns: np.ndarray) -> None:
    if masks.ndim != 3:
        raise ValueError(f"masks must be [N, H, W], got shape {masks.shape}")
    for col in columns:
        if col.shape != (masks.shape[0],):
            raise ValueError(f"expected a [{masks.shape[0]}] column next to masks, got shape {col.shape}")


@dataclass(frozen=True)
class Detections:
    """Instance detections of one frame, as a segmenter gives them (masks may overlap).

    Attributes:
        masks: ``[N, H, W]`` bool.
        category_ids: ``[N]`` int64 COCO category ids.
        scores: ``[N]`` float32 confidences in [0, 1].
    """

    masks: np.ndarray
    category_ids: np.ndarray
    scores: np.ndarray

    def __post_init__(self) -> None:
        _check(self.masks, self.category_ids, self.scores)

    @classmethod
    def empty(cls, height: int, width: int) -> Detections:
        return cls(np.zeros((0, height, width), bool), np.zeros(0, np.int64), np.zeros(0, np.float32))

    def __len__(self) -> int:
        return self.masks.shape[0]

    def select(self, keep: np.ndarray) -> Detections:
        """The subset given by a boolean ``[N]`` mask or an index array."""
        return Detections(self.masks[keep], self.category_ids[keep], self.scores[keep])


@dataclass(frozen=True)
class TrackedInstances:
    """Tracked instances of one frame: what every writer consumes.

    Masks never overlap. Track ids are unique within a sequence, 1-based, and ordered by size
    (:mod:`vis_annotate.track.finish`): track 1 is the track with the largest maximum area over
    its frames.

    Attributes:
        masks: ``[M, H, W]`` bool, pairwise disjoint.
        track_ids: ``[M]`` int64, unique in the frame.
        category_ids: ``[M]`` int64 COCO category ids.
        scores: ``[M]`` float32 confidences of the detections behind the masks.
    """

    masks: np.ndarray
    track_ids: np.ndarray
    category_ids: np.ndarray
    scores: np.ndarray
    _boxed: tuple[BoxedMask, ...] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check(self.masks, self.track_ids, self.category_ids, self.scores)
        if self._boxed is not None and len(self._boxed) != len(self.masks):
            raise ValueError(f"expected {len(self.masks)} boxed masks next to masks, got {len(self._boxed)}")

    @classmethod
    def empty(cls, height: int, width: int) -> TrackedInstances:
        return cls(
            np.zeros((0, height, width), bool),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.float32),
        )

    def __len__(self) -> int:
        return self.masks.shape[0]

    def boxed(self) -> tuple[BoxedMask, ...]:
        """The masks as :class:`~vis_annotate.masks.BoxedMask` (kept when the frame came from them:
        writers encode crops, not frames)."""
        return self._boxed if self._boxed is not None else tuple(BoxedMask.of(m) for m in self.masks)


@dataclass(frozen=True)
class TrackInfo:
    """What the tracker knows of one written track that the per-frame files do not keep.

    Attributes:
        track_id: the id written in the files.
        category_id: the track's COCO category (every frame of the track carries it).
        observed: sorted 0-based frame indices whose mask is a detection matched to the track.
        interpolated: sorted frame indices whose mask was filled in: between two observations, or
            just past the track's first or last one (``extend_frames``).
    """

    track_id: int
    category_id: int
    observed: tuple[int, ...]
    interpolated: tuple[int, ...]


class TrackedSequence(Sequence[TrackedInstances]):
    """The tracked frames of a sequence, stored as boxed masks and expanded one frame at a time
    (a full-frame mask per object and frame would not fit in memory for long videos).

    Args:
        frames: per frame, ``(mask, track_id, category_id, score)`` of each instance.
        height, width: frame size.
        tracks: one :class:`TrackInfo` per track id, in id order.
    """

    def __init__(
        self,
        frames: list[list[tuple[BoxedMask, int, int, float]]],
        height: int,
        width: int,
        tracks: Sequence[TrackInfo] = (),
    ):
        self._frames = frames
        self.height, self.width = height, width
        self.tracks = tuple(tracks)

    def __len__(self) -> int:
        return len(self._frames)

    def __getitem__(self, t):  # noqa: ANN001 - int or slice, as Sequence defines it
        if isinstance(t, slice):
            return [self[i] for i in range(*t.indices(len(self)))]
        items = self._frames[t]
        if not items:
            return TrackedInstances.empty(self.height, self.width)
        # One zeroed stack with each crop written into it: the pages no crop touches are never
        # written (the writers read the crops, not the frames), where np.stack of full masks
        # wrote every byte twice.
        masks = np.zeros((len(items), self.height, self.width), bool)
        for k, (m, _, _, _) in enumerate(items):
            if m.box is not None:
                masks[k, m.box[0] : m.box[1], m.box[2] : m.box[3]] = m.crop
        return TrackedInstances(
            masks=masks,
            track_ids=np.array([tid for _, tid, _, _ in items], dtype=np.int64),
            category_ids=np.array([cat for _, _, cat, _ in items], dtype=np.int64),
            scores=np.array([score for _, _, _, score in items], dtype=np.float32),
            _boxed=tuple(m for m, _, _, _ in items),
        )


def frame_runs(frames: Iterable[int]) -> list[list[int]]:
    """Frame indices as inclusive runs of consecutive frames: ``[0, 1, 2, 5]`` -> ``[[0, 2], [5, 5]]``."""
    out: list[list[int]] = []
    for t in sorted(set(frames)):
        if out and t == out[-1][1] + 1:
            out[-1][1] = t
        else:
            out.append([t, t])
    return out
