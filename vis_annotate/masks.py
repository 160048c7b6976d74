"""Small operations on stacks of binary masks ``[N, H, W]``."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["BoxedMask", "DetectionIndex", "areas", "bbox", "iou_matrix", "shift_mask", "remove_overlaps"]


def areas(masks: np.ndarray) -> np.ndarray:
    """``[N]`` pixel counts of ``[N, H, W]`` masks."""
    return np.array([np.count_nonzero(m) for m in masks], dtype=np.int64)


def bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """``(y0, y1, x0, x1)`` (half-open) bounding box of a ``[H, W]`` mask, None when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask[rows[0] : rows[-1] + 1].any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


@dataclass(frozen=True)
class BoxedMask:
    """A ``[H, W]`` binary mask kept as its bounding box and the crop inside it: memory grows with
    the object, not the frame (a long sequence holds thousands of them).

    Attributes:
        box: ``(y0, y1, x0, x1)``, half-open, or None for an empty mask.
        crop: ``[y1 - y0, x1 - x0]`` bool.
        size: ``(H, W)`` of the full mask.
    """

    box: tuple[int, int, int, int] | None
    crop: np.ndarray
    size: tuple[int, int]

    @classmethod
    def of(cls, mask: np.ndarray) -> BoxedMask:
        box = bbox(mask)
        crop = mask[box[0] : box[1], box[2] : box[3]].copy() if box else np.zeros((0, 0), bool)
        return cls(box, crop, (mask.shape[0], mask.shape[1]))

    @property
    def area(self) -> int:
        return int(np.count_nonzero(self.crop))

    def full(self) -> np.ndarray:
        """The ``[H, W]`` bool mask."""
        out = np.zeros(self.size, bool)
        if self.box is not None:
            out[self.box[0] : self.box[1], self.box[2] : self.box[3]] = self.crop
        return out


def _pairs(boxes_a: list, boxes_b: list):
    """Index pairs whose boxes overlap, with the intersection as slices."""
    for i, a in enumerate(boxes_a):
        if a is None:
            continue
        for j, b in enumerate(boxes_b):
            if b is None:
                continue
            y0, y1, x0, x1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
            if y0 < y1 and x0 < x1:
                yield i, j, (slice(y0, y1), slice(x0, x1))


def _intersections(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[N, M]`` pixel counts of ``a[i] & b[j]``, computed on overlapping boxes only."""
    inter = np.zeros((len(a), len(b)))
    for i, j, win in _pairs([bbox(m) for m in a], [bbox(m) for m in b]):
        inter[i, j] = np.count_nonzero(a[i][win] & b[j][win])
    return inter


def iou_matrix(a: np.ndarray, b: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Pairwise IoU of two mask stacks, optionally counted on ``valid`` pixels only.

    Args:
        a: ``[N, H, W]`` bool.
        b: ``[M, H, W]`` bool.
        valid: ``[H, W]`` bool; pixels outside it count neither for intersection nor union.

    Returns:
        ``[N, M]`` float64; 0 where the union is empty.
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    if valid is not None:
        a, b = a & valid, b & valid
    inter = _intersections(a, b)
    union = areas(a)[:, None] + areas(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


class DetectionIndex:
    """The disjoint detections of one frame, indexed once for the scores of many predictions.

    Both scores leave out of a prediction's union with detection ``j`` the pixels that fall on
    *another* detection: they are hidden by (or belong to) that other object, so a partly occluded
    object still matches its visible part. With ``U`` the union of all detections,
    ``IoU_ij = |p_i & d_j| / (|p_i - U| + |d_j|)``, the plain IoU when ``p_i`` touches no other
    detection.

    Args:
        masks: ``[M, H, W]`` bool detections, pairwise disjoint.
    """

    def __init__(self, masks: np.ndarray):
        self.masks = masks
        self.boxes = [bbox(m) for m in masks]
        self.areas = areas(masks)
        self.owner = np.full(masks.shape[1:], -1, np.int32)  # detection index of each pixel, -1 none
        for j, (m, box) in enumerate(zip(masks, self.boxes)):
            if box is not None:
                win = (slice(box[0], box[1]), slice(box[2], box[3]))
                self.owner[win][m[win]] = j
        self.free = self.owner < 0

    def __len__(self) -> int:
        return len(self.masks)

    def touches_others(self, j: int) -> bool:
        """Whether detection ``j`` touches the image border or comes within 2 px of another
        detection (a 1-px boundary error on both sides opens a gap of 2)."""
        box = self.boxes[j]
        if box is None:
            return False
        h, w = self.owner.shape
        y0, y1, x0, x1 = box
        if y0 == 0 or x0 == 0 or y1 == h or x1 == w:
            return True
        win = (slice(max(y0 - 2, 0), y1 + 2), slice(max(x0 - 2, 0), x1 + 2))
        grown = cv2.dilate(self.masks[j][win].astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        around = self.owner[win][grown]
        return bool(((around >= 0) & (around != j)).any())

    def iou(self, pred: Sequence[np.ndarray], valid: np.ndarray | None = None) -> np.ndarray:
        """``[N, M]`` occlusion-aware IoU of ``N`` predictions ``[H, W]``, counted on ``valid`` pixels."""
        n, m = len(pred), len(self.masks)
        out = np.zeros((n, m))
        if n == 0 or m == 0:
            return out
        free = self.free if valid is None else self.free & valid
        det_area = self.areas if valid is None else areas(self.masks & valid)
        for i, p in enumerate(pred):
            box = bbox(p)
            if box is None:
                continue
            win = (slice(box[0], box[1]), slice(box[2], box[3]))
            outside = np.count_nonzero(p[win] & free[win])
            for _, j, both in _pairs([box], self.boxes):
                hit = p[both] & self.masks[j][both]
                if valid is not None:
                    hit &= valid[both]
                inter = np.count_nonzero(hit)
                if inter:
                    out[i, j] = inter / (outside + det_area[j])
        return out

    def _shifted_iou(self, crop: np.ndarray, box: tuple[int, int, int, int], j: int, dy: int, dx: int) -> float:
        """IoU with detection ``j`` of the prediction ``crop`` (its box ``box``) moved by (dx, dy)."""
        h, w = self.owner.shape
        y0, y1, x0, x1 = box
        ty0, ty1, tx0, tx1 = max(y0 + dy, 0), min(y1 + dy, h), max(x0 + dx, 0), min(x1 + dx, w)
        if ty0 >= ty1 or tx0 >= tx1:
            return 0.0
        sub = crop[ty0 - y0 - dy : ty1 - y0 - dy, tx0 - x0 - dx : tx1 - x0 - dx]
        win = (slice(ty0, ty1), slice(tx0, tx1))
        inter = np.count_nonzero(sub & self.masks[j][win])
        if not inter:
            return 0.0
        return inter / (np.count_nonzero(sub & self.free[win]) + self.areas[j])

    def _best_shift(self, crop: np.ndarray, box: tuple[int, int, int, int], j: int, radius: int) -> float:
        """The best :meth:`_shifted_iou` within ``radius``, found by hill-climbing from no shift over
        the 8-neighbourhood (IoU is unimodal in the shift for the compact shapes we move)."""
        pos, best = (0, 0), self._shifted_iou(crop, box, j, 0, 0)
        seen = {pos}
        while True:
            step = None
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    cand = (pos[0] + dy, pos[1] + dx)
                    if cand in seen or max(abs(cand[0]), abs(cand[1])) > radius:
                        continue
                    seen.add(cand)
                    value = self._shifted_iou(crop, box, j, *cand)
                    if value > best:
                        best, step = value, cand
            if step is None:
                return best
            pos = step

    def aligned_iou(
        self, pred: Sequence[np.ndarray], radius: int | Sequence[int], columns: Sequence[int] | None = None
    ) -> np.ndarray:
        """``[N, M]`` occlusion-aware IoU, each prediction moved by the integer shift within
        ``radius`` pixels (in x and y) that fits each detection best: a predicted position is
        uncertain by a pixel or two, which decides the IoU of thin objects.

        Args:
            pred: ``N`` bool predictions ``[H, W]``.
            radius: largest shift tried, pixels: one for all predictions, or ``[N]``.
            columns: the detections to score (default all); the others stay 0.
        """
        n, m = len(pred), len(self.masks)
        out = np.zeros((n, m))
        if n == 0 or m == 0:
            return out
        wanted = set(range(m) if columns is None else columns)
        radii = [radius] * n if isinstance(radius, int) else list(radius)
        for i, (p, radius) in enumerate(zip(pred, radii)):
            box = bbox(p)
            if box is None:
                continue
            y0, y1, x0, x1 = box
            crop = p[y0:y1, x0:x1]
            grown = (y0 - radius, y1 + radius, x0 - radius, x1 + radius)
            for _, j, _ in _pairs([grown], self.boxes):
                if j in wanted:
                    out[i, j] = self._best_shift(crop, box, j, radius)
        return out


def shift_mask(mask: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``[H, W]`` mask translated by (dx, dy) pixels (rounded), zero-filled at the borders."""
    h, w = mask.shape
    ix, iy = int(round(dx)), int(round(dy))
    out = np.zeros_like(mask)
    if abs(ix) >= w or abs(iy) >= h:
        return out
    src_y = slice(max(0, -iy), min(h, h - iy))
    dst_y = slice(max(0, iy), min(h, h + iy))
    src_x = slice(max(0, -ix), min(w, w - ix))
    dst_x = slice(max(0, ix), min(w, w + ix))
    out[dst_y, dst_x] = mask[src_y, src_x]
    return out


def remove_overlaps(masks: np.ndarray, priority: np.ndarray) -> np.ndarray:
    """Make masks pairwise disjoint: a contested pixel goes to the mask of highest priority.

    Args:
        masks: ``[N, H, W]`` bool.
        priority: ``[N]``; higher wins (ties: the earlier mask).

    Returns:
        ``[N, H, W]`` bool, disjoint.
    """
    order = np.lexsort((np.arange(len(masks)), -np.asarray(priority, dtype=np.float64)))
    out = np.zeros_like(masks, dtype=bool)
    taken = np.zeros(masks.shape[1:], dtype=bool)
    for i in order:
        box = bbox(masks[i])
        if box is None:
            continue
        win = (slice(box[0], box[1]), slice(box[2], box[3]))
        out[i][win] = masks[i][win] & ~taken[win]
        taken[win] |= out[i][win]
    return out
