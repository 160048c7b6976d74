"""Small operations on stacks of binary masks ``[N, H, W]``."""

from __future__ import annotations

import numpy as np

__all__ = ["areas", "bbox", "centroids", "iou_matrix", "occlusion_aware_iou", "aligned_iou", "shift_mask", "remove_overlaps"]


def areas(masks: np.ndarray) -> np.ndarray:
    """``[N]`` pixel counts of ``[N, H, W]`` masks."""
    return np.count_nonzero(masks.reshape(len(masks), -1), axis=1)


def centroids(masks: np.ndarray) -> np.ndarray:
    """``[N, 2]`` (x, y) centroids in pixels; NaN for empty masks."""
    out = np.full((len(masks), 2), np.nan)
    for i, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        if len(xs):
            out[i] = xs.mean(), ys.mean()
    return out


def bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """``(y0, y1, x0, x1)`` (half-open) bounding box of a ``[H, W]`` mask, None when empty."""
    rows, cols = mask.any(axis=1), mask.any(axis=0)
    if not rows.any():
        return None
    y0, x0 = int(rows.argmax()), int(cols.argmax())
    y1, x1 = len(rows) - int(rows[::-1].argmax()), len(cols) - int(cols[::-1].argmax())
    return y0, y1, x0, x1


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


def occlusion_aware_iou(pred: np.ndarray, dets: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """IoU of predicted masks with disjoint detections, not counting pixels other detections explain.

    A prediction's pixels that fall on *another* detection are left out of its union with detection
    ``j``: they are hidden by (or belong to) that other object. A partly occluded object then still
    matches its visible part. With ``U`` the union of all detections,
    ``IoU_ij = |p_i & d_j| / (|p_i - U| + |d_j|)``, which is the plain IoU when ``p_i`` touches no
    other detection.

    Args:
        pred: ``[N, H, W]`` bool predictions.
        dets: ``[M, H, W]`` bool detections, pairwise disjoint.
        valid: ``[H, W]`` bool; only these pixels count.

    Returns:
        ``[N, M]`` float64.
    """
    n, m = len(pred), len(dets)
    if n == 0 or m == 0:
        return np.zeros((n, m))
    if valid is not None:
        pred, dets = pred & valid, dets & valid
    union_all = dets.any(axis=0)
    inter = _intersections(pred, dets)
    outside = areas(pred & ~union_all).astype(np.float64)
    denom = outside[:, None] + areas(dets)[None, :]
    return np.where(denom > 0, inter / np.maximum(denom, 1), 0.0)


def aligned_iou(pred: np.ndarray, dets: np.ndarray, radius: int) -> np.ndarray:
    """:func:`occlusion_aware_iou`, each prediction moved by the integer shift within ``radius``
    pixels (in x and y) that fits each detection best: a prediction's position is uncertain by a
    pixel or two, which decides the IoU of thin objects.

    Args:
        pred: ``[N, H, W]`` bool predictions.
        dets: ``[M, H, W]`` bool detections, pairwise disjoint.
        radius: largest shift tried, pixels.

    Returns:
        ``[N, M]`` float64.
    """
    n, m = len(pred), len(dets)
    out = np.zeros((n, m))
    if n == 0 or m == 0:
        return out
    h, w = pred.shape[1:]
    free = ~dets.any(axis=0)  # pixels no detection claims
    det_area = areas(dets)
    det_boxes = [bbox(d) for d in dets]
    for i, p in enumerate(pred):
        box = bbox(p)
        if box is None:
            continue
        y0, y1, x0, x1 = box
        crop = p[y0:y1, x0:x1]
        grown = (y0 - radius, y1 + radius, x0 - radius, x1 + radius)
        for _, j, _ in _pairs([grown], det_boxes):
            best = 0.0
            for dy in range(-radius, radius + 1):
                for dx in range(-radius, radius + 1):
                    # The shifted crop, clipped to the image.
                    ty0, ty1, tx0, tx1 = max(y0 + dy, 0), min(y1 + dy, h), max(x0 + dx, 0), min(x1 + dx, w)
                    if ty0 >= ty1 or tx0 >= tx1:
                        continue
                    sub = crop[ty0 - y0 - dy : ty1 - y0 - dy, tx0 - x0 - dx : tx1 - x0 - dx]
                    win = (slice(ty0, ty1), slice(tx0, tx1))
                    inter = np.count_nonzero(sub & dets[j][win])
                    if inter:
                        outside = np.count_nonzero(sub & free[win])
                        best = max(best, inter / (outside + det_area[j]))
            out[i, j] = best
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
        out[i] = masks[i] & ~taken
        taken |= out[i]
    return out
