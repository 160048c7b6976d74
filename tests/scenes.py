"""Hand-built scenes of moving rectangles with exact flows, for tracker tests.

Each object is a rectangle moving at constant velocity; a nearer object (larger ``z`` is nearer)
hides a farther one. Flows are exact: a pixel moves with the object visible there, or with the
camera pan on the background.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.instances import Detections, TrackedInstances
from vis_annotate.track import TrackerConfig, track_sequence


@dataclass(frozen=True)
class Box:
    category: int  # COCO id
    x: float  # left edge at frame 0
    y: float
    w: int
    h: int
    vx: float = 0.0
    vy: float = 0.0
    z: int = 0  # larger is nearer
    first: int = 0
    last: int = 10**9


@dataclass
class Scene:
    frames: int
    boxes: list[Box]
    height: int = 64
    width: int = 96
    pan: tuple[float, float] = (0.0, 0.0)

    def full_mask(self, i: int, t: int) -> np.ndarray:
        b = self.boxes[i]
        m = np.zeros((self.height, self.width), bool)
        if not b.first <= t <= b.last:
            return m
        x0 = int(round(b.x + (b.vx + self.pan[0]) * t))
        y0 = int(round(b.y + (b.vy + self.pan[1]) * t))
        m[max(0, y0) : max(0, y0 + b.h), max(0, x0) : max(0, x0 + b.w)] = True
        return m

    def visible(self, t: int) -> list[np.ndarray]:
        """Visible masks of every box at frame t (nearer boxes hide farther ones)."""
        masks = [self.full_mask(i, t) for i in range(len(self.boxes))]
        out = []
        for i, m in enumerate(masks):
            hidden = np.zeros_like(m)
            for j, other in enumerate(masks):
                if self.boxes[j].z > self.boxes[i].z:
                    hidden |= other
            out.append(m & ~hidden)
        return out

    def _flow(self, t: int, sign: float) -> np.ndarray:
        f = np.empty((self.height, self.width, 2), np.float32)
        f[..., 0], f[..., 1] = sign * self.pan[0], sign * self.pan[1]
        for i, m in enumerate(self.visible(t)):
            b = self.boxes[i]
            f[m] = sign * np.array([b.vx + self.pan[0], b.vy + self.pan[1]])
        return f

    def flows(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(flow t->t+1, flow t+1->t, non-occluded pixels of t+1) for the pair (t, t+1)."""
        f, b = self._flow(t, 1.0), self._flow(t + 1, -1.0)
        return f, b, non_occluded(b, f)

    def detections(self, t: int, drop: set[int] = frozenset(), min_area: int = 1) -> Detections:
        """Detections of the visible boxes at frame t, without the boxes in ``drop``."""
        masks, cats = [], []
        for i, m in enumerate(self.visible(t)):
            if i in drop or m.sum() < min_area:
                continue
            masks.append(m)
            cats.append(self.boxes[i].category)
        if not masks:
            return Detections.empty(self.height, self.width)
        return Detections(np.stack(masks), np.array(cats, np.int64), np.full(len(masks), 0.9, np.float32))


def id_of(tracked: TrackedInstances, mask: np.ndarray, min_iou: float = 0.5) -> int | None:
    """Track id of the tracked mask that overlaps ``mask`` best (IoU >= min_iou), else None."""
    best, best_id = 0.0, None
    for m, tid in zip(tracked.masks, tracked.track_ids):
        inter = (m & mask).sum()
        union = (m | mask).sum()
        iou = inter / union if union else 0.0
        if iou > best:
            best, best_id = iou, int(tid)
    return best_id if best >= min_iou else None


def cars_trade_places(paints: tuple[tuple[int, int, int], tuple[int, int, int]], config: TrackerConfig) -> bool:
    """Whether the tracker swaps the ids of two cars of ``paints`` that trade places in one frame.

    A 20 x 12 px car of the first paint above one of the second, in a 120 x 320 frame; a frame
    later they have traded places and the flow saw neither move: each track's old place fits the
    other car exactly, and its shape moved 12 px fits its own, so the motion cues fit either.

    Args:
        paints: the two cars' RGB colours.
        config: the tracker's settings.
    """
    h, w, car = 120, 320, 3

    def frame(first_rows: slice, second_rows: slice) -> tuple[Detections, np.ndarray]:
        masks = np.zeros((2, h, w), bool)
        masks[0, first_rows, 100:120] = masks[1, second_rows, 100:120] = True
        image = np.full((h, w, 3), 30, np.uint8)
        image[masks[0]], image[masks[1]] = paints
        return Detections(masks, np.full(2, car, np.int64), np.full(2, 0.9, np.float32)), image

    (d0, i0), (d1, i1) = frame(slice(50, 62), slice(62, 74)), frame(slice(62, 74), slice(50, 62))
    zero = np.zeros((h, w, 2), np.float32)
    tracked = track_sequence([d0, d1], [(zero, zero, None)], config, images=[i0, i1])

    def id_at(t: int, mask: np.ndarray) -> int:
        return next(int(k) for m, k in zip(tracked[t].masks, tracked[t].track_ids) if (m & mask).sum())

    return id_at(0, d0.masks[0]) != id_at(1, d1.masks[0])
