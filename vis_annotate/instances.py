"""The data passed between stages: per-frame detections and tracked instances.

All masks are boolean numpy arrays ``[N, H, W]``; ``N`` may be zero. Category ids are COCO ids
(person 1, bicycle 2, car 3, motorcycle 4, bus 6, train 7, truck 8) until a writer maps them to
the dataset's own class ids (see :mod:`vis_annotate.classes`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Detections", "TrackedInstances"]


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

    Masks never overlap. Track ids are unique within a sequence, 1-based, and after
    :func:`vis_annotate.track.order_tracks_by_size` track 1 is the track with the largest
    maximum area over its frames.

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

    def __post_init__(self) -> None:
        _check(self.masks, self.track_ids, self.category_ids, self.scores)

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
