"""Matching a frame's detections to the tracks: the box pre-filter and the occlusion-aware scores
(:class:`DetectionIndex`), the one-to-one assignment (:func:`match`), the detections' canonical
order and their duplicate suppression.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from vis_annotate.masks import BoxedMask, box_array, boxes_overlap, intersection, iou_matrix, overlap

__all__ = ["DetectionIndex", "match", "canonical_order", "suppress_duplicates"]


def match(
    affinity: np.ndarray, tau: float, tie_break: np.ndarray | None = None, score: np.ndarray | None = None
) -> tuple[list[int], list[int]]:
    """One-to-one (row, column) pairs with affinity above ``tau``, by an optimal assignment.

    The assignment maximises the total score of the pairs it makes, a row or column left unpaired
    scoring nothing: it never puts a track on a poorer detection to free its own for another
    track, as making as many pairs as it could first did (a track lost for frames took another
    track's detection, which then took its neighbour's), and unlike a greedy pass over sorted pairs
    it finds the best total. With two candidates this is the paper's mutual-best rule.

    Args:
        affinity: ``[N, M]``.
        tau: pairs need ``affinity > tau``.
        tie_break: ``[N]``, a tiny bonus per row for exact ties (higher wins).
        score: ``[N, M]``, what the assignment maximises over the admissible pairs (default the
            affinity, >= 0): which pairs are admissible is still the affinity's to say.

    Returns:
        Matched row indices and column indices, in the same order.
    """
    admissible = affinity > tau
    if not admissible.any():
        return [], []
    score = affinity if score is None else score
    if tie_break is not None:  # shifted to >= 0: a bonus never makes a pair worth less than none
        score = score + 1e-6 * (tie_break - tie_break.min())[:, None]
    # The floor makes an admissible pair of score 0 (colours that share no bin) worth making.
    rows, cols = linear_sum_assignment(np.where(admissible, score + 1e-9, 0.0), maximize=True)
    keep = admissible[rows, cols]
    return rows[keep].tolist(), cols[keep].tolist()


def canonical_order(masks: Sequence[BoxedMask], category_ids: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """``[N]`` order of a frame's detections by a key of their content (area, then box, class,
    score), not by the order they arrived in."""
    a = np.array([m.area for m in masks], dtype=np.int64)
    y0 = np.array([m.box[0] if m.box else -1 for m in masks], dtype=np.int64)
    x0 = np.array([m.box[2] if m.box else -1 for m in masks], dtype=np.int64)
    return np.lexsort((-np.asarray(scores), np.asarray(category_ids), x0, y0, -a))


def suppress_duplicates(masks: Sequence[BoxedMask], scores: np.ndarray, iou: float) -> np.ndarray:
    """Sorted indices of the detections kept when those whose mask IoU with a higher-scored
    detection exceeds ``iou`` are dropped."""
    if len(masks) < 2:
        return np.arange(len(masks))
    order = np.argsort(-np.asarray(scores), kind="stable")
    ious = iou_matrix(masks, masks)
    keep: list[int] = []
    for i in order:
        if (ious[i, keep] <= iou).all():
            keep.append(int(i))
    return np.sort(keep)


@dataclass(frozen=True)
class _ShiftFrame:
    """A prediction's window for :meth:`DetectionIndex._best_shift`: its box grown by the radius.

    Attributes:
        wy, wx: the window's top-left corner in the frame (may lie outside it).
        shape: the window's ``(height, width)``.
        inside: ``(y0, y1, x0, x1)`` of the window inside the frame.
        crop: the prediction's crop as bits, ``width`` bits a row (:func:`_bits`).
        free: the window's pixels on no detection as bits (0 outside the frame).
    """

    wy: int
    wx: int
    shape: tuple[int, int]
    inside: tuple[int, int, int, int]
    crop: int
    free: int


#: The 8-neighbourhood (and the centre) in the order the hill-climb of ``_best_shift`` tries them.
_NEIGHBOURS = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1))


def _bits(mask: np.ndarray) -> int:
    """A bool array as an integer whose bit ``k`` is the ``k``-th element in C order."""
    return int.from_bytes(np.packbits(mask, axis=None, bitorder="little").tobytes(), "little")


class DetectionIndex:
    """The disjoint detections of one frame, indexed once for the scores of many predictions.

    Both scores leave out of a prediction's union with detection ``j`` the pixels that fall on
    *another* detection: they are hidden by (or belong to) that other object, so a partly occluded
    object still matches its visible part. With ``U`` the union of all detections,
    ``IoU_ij = |p_i & d_j| / (|p_i - U| + |d_j|)``, the plain IoU when ``p_i`` touches no other
    detection.

    Args:
        masks: ``M`` detections of one frame, pairwise disjoint.
        size: ``(H, W)`` of the frame.
    """

    #: Detections this close (pixels) are touching: a 1-px boundary error on both sides opens a gap of 2.
    TOUCH_GAP = 2

    def __init__(self, masks: Sequence[BoxedMask], size: tuple[int, int]):
        self.masks = list(masks)
        self.size = size
        self.boxes = box_array(self.masks)
        self.owner = np.full(size, -1, np.int32)  # detection index of each pixel, -1 none
        for j, m in enumerate(self.masks):
            if m.box is not None:
                win = (slice(m.box[0], m.box[1]), slice(m.box[2], m.box[3]))
                self.owner[win][m.crop] = j
        self.free = self.owner < 0

    def __len__(self) -> int:
        return len(self.masks)

    @cached_property
    def centroids(self) -> np.ndarray:
        """``[M, 2]`` centroids (x, y) of the detections."""
        return np.array([m.centroid() for m in self.masks]).reshape(len(self.masks), 2)

    def touches_others(self, j: int) -> bool:
        """Whether detection ``j`` touches the image border or comes within :attr:`TOUCH_GAP` pixels
        of another detection."""
        m = self.masks[j]
        if m.box is None:
            return False
        h, w = self.size
        y0, y1, x0, x1 = m.box
        if y0 == 0 or x0 == 0 or y1 == h or x1 == w:
            return True
        g = self.TOUCH_GAP
        win = (slice(max(y0 - g, 0), min(y1 + g, h)), slice(max(x0 - g, 0), min(x1 + g, w)))
        around = np.zeros((win[0].stop - win[0].start, win[1].stop - win[1].start), np.uint8)
        around[y0 - win[0].start : y1 - win[0].start, x0 - win[1].start : x1 - win[1].start] = m.crop
        grown = cv2.dilate(around, np.ones((2 * g + 1, 2 * g + 1), np.uint8)).astype(bool)
        near = self.owner[win][grown]
        return bool(((near >= 0) & (near != j)).any())

    def iou(
        self, pred: Sequence[BoxedMask], valid: np.ndarray | None = None, candidates: np.ndarray | None = None
    ) -> np.ndarray:
        """``[N, M]`` occlusion-aware IoU of ``N`` predictions, counted on ``valid`` ``[H, W]`` pixels.

        Args:
            pred: ``N`` predictions.
            valid: ``[H, W]`` bool, the pixels that count (default all).
            candidates: ``[N, M]`` bool, the pairs to score (default all); the others stay 0.
        """
        n, m = len(pred), len(self.masks)
        out = np.zeros((n, m))
        if n == 0 or m == 0:
            return out
        candidates = self._near(pred, 0, candidates)
        free = self.free if valid is None else self.free & valid
        det_area = [d.area if valid is None else intersection(d, d, valid) for d in self.masks]
        for i, p in enumerate(pred):
            outside = None
            for j in np.flatnonzero(candidates[i]):
                d = self.masks[j]
                inter = intersection(p, d, valid)
                if inter:
                    if outside is None:
                        box = (slice(p.box[0], p.box[1]), slice(p.box[2], p.box[3]))
                        outside = np.count_nonzero(p.crop & free[box])
                    out[i, j] = inter / (outside + det_area[j])
        return out

    def _shift_frame(self, p: BoxedMask, radius: int) -> _ShiftFrame:
        """What :meth:`_best_shift` needs of the prediction ``p`` for every detection it is aligned to."""
        r, (h, w) = radius, self.size
        y0, y1, x0, x1 = p.box
        # The window: the box grown by r, 0 outside the frame.
        wy, wx, shape = y0 - r, x0 - r, (y1 - y0 + 2 * r, x1 - x0 + 2 * r)
        inside = (max(wy, 0), min(wy + shape[0], h), max(wx, 0), min(wx + shape[1], w))
        free = np.zeros(shape, bool)
        free[inside[0] - wy : inside[1] - wy, inside[2] - wx : inside[3] - wx] = self.free[
            inside[0] : inside[1], inside[2] : inside[3]
        ]
        # The crop with the window's row length: shifted by dy rows and dx columns, it is that
        # many bits shifted by dy * width + dx (no row runs into the next: dx + r < 2r + 1).
        ch, cw = p.crop.shape
        rows = np.zeros((ch, shape[1]), bool)
        rows[:, :cw] = p.crop
        return _ShiftFrame(wy, wx, shape, inside, _bits(rows), _bits(free))

    def _best_shift(self, p: BoxedMask, j: int, radius: int, frame: _ShiftFrame | None = None) -> float:
        """The best IoU with detection ``j`` of the prediction ``p`` moved by an integer shift within
        ``radius``, found by hill-climbing from no shift over the 8-neighbourhood (IoU is unimodal
        in the shift for the compact shapes we move). Pixels moved out of the frame count for
        neither side.

        The masks are counted as bits of Python integers (AND and ``int.bit_count``, exact): a
        shift costs about a microsecond instead of the 5 of two numpy counts on the crop.
        ``frame``: :meth:`_shift_frame` of ``p`` and ``radius``, made here when None.
        """
        r = radius
        frame = frame or self._shift_frame(p, r)
        wy, wx, shape, inside = frame.wy, frame.wx, frame.shape, frame.inside
        det, d = np.zeros(shape, bool), self.masks[j]
        hit = overlap(inside, d.box)
        if hit is None:
            return 0.0
        det[hit[0].start - wy : hit[0].stop - wy, hit[1].start - wx : hit[1].stop - wx] = d.within(hit)
        det_bits, free_bits, crop_bits, width, area = _bits(det), frame.free, frame.crop, shape[1], d.area
        # The crop shifted by (dy, dx) is crop_bits << ((dy + r) * width + dx + r).
        at = crop_bits << (r * width + r)
        inter = (at & det_bits).bit_count()
        best = inter / ((at & free_bits).bit_count() + area) if inter else 0.0
        pos = (0, 0)
        seen = {pos}
        while True:
            step = None
            for oy, ox in _NEIGHBOURS:
                cand = cy, cx = pos[0] + oy, pos[1] + ox
                if cand in seen or not (-r <= cy <= r and -r <= cx <= r):
                    continue
                seen.add(cand)
                at = crop_bits << ((cy + r) * width + cx + r)
                inter = (at & det_bits).bit_count()
                if inter and (value := inter / ((at & free_bits).bit_count() + area)) > best:
                    best, step = value, cand
            if step is None:
                return best
            pos = step

    def aligned_iou_with(self, pred: Sequence[BoxedMask], radius: int, j: int) -> float:
        """The best occlusion-aware IoU with detection ``j`` of any of the predictions ``pred``, each
        aligned by up to ``radius`` pixels: ``aligned_iou(pred, radius, only j)[:, j].max()``,
        without scoring the other detections' pairs at all."""
        near = boxes_overlap(box_array(pred), self.boxes[j : j + 1], radius)[:, 0]
        return max((self._best_shift(p, j, radius) for p, ok in zip(pred, near) if ok), default=0.0)

    def aligned_iou(
        self, pred: Sequence[BoxedMask], radius: int | Sequence[int], candidates: np.ndarray | None = None
    ) -> np.ndarray:
        """``[N, M]`` occlusion-aware IoU, each prediction moved by the integer shift within
        ``radius`` pixels (in x and y) that fits each detection best: a predicted position is
        uncertain by a pixel or two, which decides the IoU of thin objects.

        Args:
            pred: ``N`` predictions.
            radius: largest shift tried, pixels: one for all predictions, or ``[N]``.
            candidates: ``[N, M]`` bool, the pairs to score (default all); the others stay 0.
        """
        n, m = len(pred), len(self.masks)
        out = np.zeros((n, m))
        if n == 0 or m == 0:
            return out
        radii = [radius] * n if isinstance(radius, int) else list(radius)
        frame, last = None, -1
        for i, j in zip(*np.nonzero(self._near(pred, radii, candidates))):  # row by row
            if i != last:
                frame, last = self._shift_frame(pred[i], radii[i]), i
            out[i, j] = self._best_shift(pred[i], j, radii[i], frame)
        return out

    def _near(self, pred: Sequence[BoxedMask], grow: int | Sequence[int], candidates: np.ndarray | None) -> np.ndarray:
        """``[N, M]`` bool: the ``candidates`` (default all) whose prediction's box, grown by
        ``grow``, overlaps the detection's box; every other pair scores 0, so its masks are not
        compared (with hundreds of detections a frame, almost every pair)."""
        near = boxes_overlap(box_array(pred), self.boxes, np.asarray(grow))
        return near if candidates is None else near & candidates
