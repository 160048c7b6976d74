"""The noisy detector of the synthetic videos: misses in runs, boundary errors, label flips, false
blobs stuck to the background."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from vis_annotate.synth.settings import CAR, FALSE_MOVING_IDS, STATIC_COCO_NAMES, TRUCK, DetectionNoise

__all__ = ["Blob", "BlobPlacement", "Detector"]


class BlobPlacement(Protocol):
    """Where false blobs sit: each one sticks to the background while the camera moves.

    Attributes:
        height, width: frame size, px.
        s: scale of the blob sizes (1 for a 256-px-high frame).
    """

    height: int
    width: int
    s: float

    def anchor(self, t: int, centre: np.ndarray, half_size: np.ndarray) -> Any:
        """Fix a blob born in frame ``t`` at image ``centre`` ``(x, y)`` with ``half_size`` (px) to the background."""

    def footprint(self, anchor: Any, t: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Image centre ``(x, y)`` and half size (px) of the anchored blob in frame ``t``; None when not in view."""


@dataclass(frozen=True)
class Blob:
    """A false detection stuck to the background: an ellipse or a box, alive until frame ``end``."""

    end: int
    anchor: Any  # from BlobPlacement.anchor
    ellipse: bool
    category: int

    def mask(self, placement: BlobPlacement, t: int) -> np.ndarray:
        """``[H, W]`` bool mask in frame ``t``."""
        mask = np.zeros((placement.height, placement.width), np.uint8)
        footprint = placement.footprint(self.anchor, t)
        if footprint is None:
            return mask.astype(bool)
        cx, cy = (int(v) for v in np.round(footprint[0]))
        ax, ay = (int(v) for v in np.round(footprint[1]))
        if self.ellipse:
            cv2.ellipse(mask, (cx, cy), (ax, ay), 0, 0, 360, 1, -1)
        else:
            mask[max(cy - ay, 0) : max(cy + ay, 0), max(cx - ax, 0) : max(cx + ax, 0)] = 1
        return mask.astype(bool)


class Detector:
    """Noisy detections of one sequence; keeps the per-object miss state and the false blobs.

    Misses follow a two-state Markov chain per object whose stationary miss share is
    ``miss_rate`` and whose runs of misses last ``miss_run`` frames on average.
    """

    def __init__(self, rng: np.random.Generator, cfg: DetectionNoise, placement: BlobPlacement):
        self.rng, self.cfg, self.placement = rng, cfg, placement
        self.p_miss_after_miss = 1.0 - 1.0 / cfg.miss_run
        self.p_miss_after_hit = cfg.miss_rate / (cfg.miss_run * (1.0 - cfg.miss_rate))
        self.missed: dict[int, bool] = {}
        self.blobs: list[Blob] = []

    def true(
        self, key: int, visible: np.ndarray, fraction: float, category: int
    ) -> tuple[np.ndarray, int, float] | None:
        """``(mask, category, score)`` of a detectable object, or None when it is missed.

        Args:
            key: the object (for its miss state).
            visible: ``[H, W]`` bool visible mask.
            fraction: visible share of the object's full box.
            category: its COCO category id.
        """
        cfg, rng = self.cfg, self.rng
        if key not in self.missed:  # start in the stationary state
            self.missed[key] = rng.random() < cfg.miss_rate
        else:
            p = self.p_miss_after_miss if self.missed[key] else self.p_miss_after_hit
            self.missed[key] = rng.random() < p
        if self.missed[key]:
            return None
        mask = visible
        if rng.random() < cfg.boundary_rate:
            grow_or_shrink = cv2.dilate if rng.random() < 0.5 else cv2.erode
            mask = grow_or_shrink(visible.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            if not mask.any():
                return None
        if category == CAR and rng.random() < cfg.flip_rate:
            category = TRUCK
        score = 0.6 + 0.3 * np.sqrt(fraction)
        if cfg.score_noise:
            score += rng.normal(0.0, cfg.score_noise)
        return mask, category, round(float(np.clip(score, 0.05, 0.99)), 3)

    def false(self, t: int) -> Iterator[tuple[np.ndarray, int, float]]:
        """``(mask, category, score)`` of the false blobs of frame ``t`` (new ones start here)."""
        cfg, rng, placement = self.cfg, self.rng, self.placement
        for _ in range(int(rng.poisson(cfg.false_rate))):
            moving = rng.random() < cfg.false_moving
            end = t + int(rng.geometric(1.0 / cfg.false_life))
            centre = rng.uniform([0, 0], [placement.width, placement.height])
            half_size = rng.uniform(4, 40, 2) * placement.s
            self.blobs.append(
                Blob(
                    end=end,
                    anchor=placement.anchor(t, centre, half_size),
                    ellipse=bool(rng.random() < 0.5),
                    category=int(rng.choice(FALSE_MOVING_IDS if moving else list(STATIC_COCO_NAMES))),
                )
            )
        self.blobs = [b for b in self.blobs if b.end > t]
        for blob in self.blobs:
            mask = blob.mask(placement, t)
            if mask.sum() >= cfg.det_min_area:
                yield mask, blob.category, round(float(rng.uniform(*cfg.false_score)), 3)
