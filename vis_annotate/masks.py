"""Binary masks kept as their bounding box and the crop inside it, and the scores the tracker uses.

A frame is large and an object small: every operation here works inside boxes, so its cost grows
with the objects, not with the frame. Boxes are ``(y0, y1, x0, x1)``, half-open, in pixels of the
full frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

__all__ = [
    "Box",
    "BoxedMask",
    "bbox",
    "box_array",
    "boxes_overlap",
    "intersection",
    "iou_matrix",
    "overlap",
    "remove_overlaps",
]

Box = tuple[int, int, int, int]


def bbox(mask: np.ndarray) -> Box | None:
    """``(y0, y1, x0, x1)`` (half-open) bounding box of a ``[H, W]`` mask, None when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask[rows[0] : rows[-1] + 1].any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def overlap(a: Box, b: Box) -> tuple[slice, slice] | None:
    """The intersection of two boxes as frame slices, None when they do not overlap."""
    y0, y1, x0, x1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    if y0 < y1 and x0 < x1:
        return slice(y0, y1), slice(x0, x1)
    return None


def box_array(masks: Sequence[BoxedMask]) -> np.ndarray:
    """``[N, 4]`` int64 boxes ``(y0, y1, x0, x1)`` of ``masks``; an empty mask's ``(0, 0, 0, 0)``
    overlaps nothing."""
    return np.array([m.box or (0, 0, 0, 0) for m in masks], dtype=np.int64).reshape(len(masks), 4)


def boxes_overlap(a: np.ndarray, b: np.ndarray, margin: float | np.ndarray = 0) -> np.ndarray:
    """``[N, M]`` bool: whether box ``a[i]`` grown by ``margin`` pixels on each side (one for all, or
    ``[N]``) overlaps box ``b[j]``; boxes ``[N, 4]`` and ``[M, 4]`` as :func:`box_array` gives them.

    A cheap test before a mask score: masks whose boxes do not overlap score 0.
    """
    g = np.broadcast_to(np.asarray(margin, dtype=np.float64), (len(a),))[:, None]
    a, b = a[:, None, :], b[None, :, :]
    nonempty = (a[..., 0] < a[..., 1]) & (b[..., 0] < b[..., 1])
    return (
        nonempty
        & (a[..., 0] - g < b[..., 1])
        & (b[..., 0] < a[..., 1] + g)
        & (a[..., 2] - g < b[..., 3])
        & (b[..., 2] < a[..., 3] + g)
    )


@dataclass(frozen=True, eq=False)
class BoxedMask:
    """A ``[H, W]`` binary mask kept as its tight bounding box and the crop inside it: memory and
    time grow with the object, not the frame (a long sequence holds thousands of them).

    Attributes:
        box: ``(y0, y1, x0, x1)``, half-open and tight, or None for an empty mask.
        crop: ``[y1 - y0, x1 - x0]`` bool (``[0, 0]`` when empty).
        size: ``(H, W)`` of the full mask.
    """

    box: Box | None
    crop: np.ndarray
    size: tuple[int, int]

    @classmethod
    def of(cls, mask: np.ndarray) -> BoxedMask:
        """The boxed form of a full ``[H, W]`` mask."""
        return cls.from_window(mask.astype(bool, copy=False), 0, 0, mask.shape[:2])

    @classmethod
    def from_window(cls, window: np.ndarray, y0: int, x0: int, size: tuple[int, int]) -> BoxedMask:
        """The mask that is ``window`` (bool) placed at row ``y0``, column ``x0`` of an empty frame of
        ``size``; the window must lie inside the frame."""
        box = bbox(window)
        if box is None:
            return cls(None, np.zeros((0, 0), bool), (int(size[0]), int(size[1])))
        crop = window[box[0] : box[1], box[2] : box[3]].copy()
        return cls((box[0] + y0, box[1] + y0, box[2] + x0, box[3] + x0), crop, (int(size[0]), int(size[1])))

    @cached_property
    def area(self) -> int:
        """Pixel count."""
        return int(np.count_nonzero(self.crop))

    def centroid(self) -> np.ndarray:
        """``[2]`` float64 centroid (x, y) in frame pixels; NaN when empty."""
        return self._centroid.copy()

    @cached_property
    def _centroid(self) -> np.ndarray:
        # The tracker asks for a detection's centroid several times (the shape cue, the track's
        # observation): counted once. The coordinate sums are exact integers, so each mean is the
        # same float64 as np.nonzero's coordinates averaged.
        if self.box is None:
            return np.array([np.nan, np.nan])
        h, w = self.crop.shape
        sx = int(self.crop.sum(axis=0) @ np.arange(w))
        sy = int(self.crop.sum(axis=1) @ np.arange(h))
        return np.array([sx / self.area + self.box[2], sy / self.area + self.box[0]])

    def shifted(self, dx: float, dy: float) -> BoxedMask:
        """The mask translated by (dx, dy) pixels (each rounded to an integer), cut at the frame's borders."""
        if self.box is None:
            return self
        return self._placed(self.crop, self.box[0] + int(round(dy)), self.box[2] + int(round(dx)))

    def resized(self, height: int, width: int) -> BoxedMask:
        """The mask stretched (bilinear, cut at 0.5) to a ``height x width`` box about the same box
        centre, cut at the frame's borders; empty when either side is below one pixel."""
        if self.box is None or height < 1 or width < 1:
            return BoxedMask(None, np.zeros((0, 0), bool), self.size)
        y0, y1, x0, x1 = self.box
        if (height, width) == self.crop.shape:
            return self
        crop = cv2.resize(self.crop.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR) > 0.5
        return self._placed(crop, (y0 + y1 - height) // 2, (x0 + x1 - width) // 2)

    def scaled(self, factor: float) -> BoxedMask:
        """The mask resized by ``factor`` about its box centre (each side rounded, at least a pixel)."""
        if self.box is None or factor == 1.0:
            return self
        h, w = self.crop.shape
        return self.resized(max(int(round(h * factor)), 1), max(int(round(w * factor)), 1))

    def _placed(self, crop: np.ndarray, y0: int, x0: int) -> BoxedMask:
        """``crop`` with its top-left corner at frame row ``y0``, column ``x0``, cut at the frame's borders."""
        h, w = self.size
        y1, x1 = y0 + crop.shape[0], x0 + crop.shape[1]
        cy0, cy1, cx0, cx1 = max(y0, 0), min(y1, h), max(x0, 0), min(x1, w)
        if cy0 >= cy1 or cx0 >= cx1:
            return BoxedMask(None, np.zeros((0, 0), bool), self.size)
        window = crop[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
        if window.shape == crop.shape and crop[0].any() and crop[-1].any() and crop[:, 0].any() and crop[:, -1].any():
            return BoxedMask((y0, y1, x0, x1), crop, self.size)  # still tight
        return BoxedMask.from_window(window, cy0, cx0, self.size)

    def runs(self) -> list[int]:
        """COCO uncompressed RLE counts of the full mask: lengths of alternating runs of 0s and 1s in
        column-major order, starting with 0s (a 0-length run when the first pixel is set).

        A new list each call, from the runs counted once per mask (the KITTI-MOTS and YouTube-VIS
        writers both encode every mask)."""
        return list(self._runs)

    @cached_property
    def _runs(self) -> tuple[int, ...]:
        h, w = self.size
        if self.box is None:
            return (h * w,)
        y0, y1, x0, x1 = self.box
        padded = np.zeros((x1 - x0, y1 - y0 + 2), np.int8)
        padded[:, 1:-1] = self.crop.T
        cols, rows = np.nonzero(np.diff(padded, axis=1))  # starts and ends of runs of 1s, column by column
        change = (cols + x0).astype(np.int64) * h + rows + y0
        # A run ending at the bottom of one column and one starting at the top of the next are one run.
        joined = np.flatnonzero(change[1:] == change[:-1])
        change = np.delete(change, np.concatenate([joined, joined + 1]))
        end = [h * w] if not len(change) or change[-1] < h * w else []  # no 0-length run at the end
        return tuple(np.diff(np.concatenate([[0], change, end])).tolist())

    def within(self, win: tuple[slice, slice]) -> np.ndarray:
        """The mask's pixels over the frame window ``win`` (inside this mask's box)."""
        y0, x0 = self.box[0], self.box[2]
        return self.crop[win[0].start - y0 : win[0].stop - y0, win[1].start - x0 : win[1].stop - x0]

    def full(self) -> np.ndarray:
        """The ``[H, W]`` bool mask."""
        out = np.zeros(self.size, bool)
        if self.box is not None:
            out[self.box[0] : self.box[1], self.box[2] : self.box[3]] = self.crop
        return out


def intersection(a: BoxedMask, b: BoxedMask, valid: np.ndarray | None = None) -> int:
    """Pixels in both masks (and in ``valid`` ``[H, W]``, when given)."""
    if a.box is None or b.box is None:
        return 0
    win = overlap(a.box, b.box)
    if win is None:
        return 0
    both = a.within(win) & b.within(win)
    if valid is not None:
        both &= valid[win]
    return int(np.count_nonzero(both))


def iou_matrix(a: Sequence[BoxedMask], b: Sequence[BoxedMask]) -> np.ndarray:
    """``[N, M]`` float64 pairwise IoU of two lists of masks; 0 where the union is empty."""
    out = np.zeros((len(a), len(b)))
    for i, j in zip(*np.nonzero(boxes_overlap(box_array(a), box_array(b)))):
        p, q = a[i], b[j]
        inter = intersection(p, q)
        if inter:
            out[i, j] = inter / (p.area + q.area - inter)
    return out


def remove_overlaps(masks: Sequence[BoxedMask], priority: np.ndarray) -> list[BoxedMask]:
    """Make masks pairwise disjoint: a contested pixel goes to the mask of highest priority.

    Args:
        masks: ``N`` masks of one frame.
        priority: ``[N]``; higher wins (ties: the earlier mask).

    Returns:
        ``N`` disjoint masks, in the order given (a mask that lost every pixel is empty).
    """
    out = list(masks)
    if len(masks) < 2:
        return out
    order = np.lexsort((np.arange(len(masks)), -np.asarray(priority, dtype=np.float64)))
    taken = np.zeros(masks[0].size, dtype=bool)
    for i in order:
        m = masks[i]
        if m.box is None:
            continue
        win = (slice(m.box[0], m.box[1]), slice(m.box[2], m.box[3]))
        free = m.crop & ~taken[win]
        if np.count_nonzero(free) != m.area:
            out[i] = BoxedMask.from_window(free, m.box[0], m.box[2], m.size)
        taken[win] |= free
    return out
