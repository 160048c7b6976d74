"""What an object looks like, for finding a lost track again: the colour histogram of its mask.

A track lost for longer than its motion cues can bridge (a car hidden behind a parked car for a
second) comes back somewhere its motion does not put it precisely, often at another size. Its
colours do not change with its size or position, so a track keeps the colour histogram of its
whole views (:func:`colour_histogram`, averaged), and a new track near where the lost one was
expected is the lost one when their histograms agree (:func:`similarity`). No trained weights.
"""

from __future__ import annotations

import numpy as np

from vis_annotate.masks import BoxedMask

__all__ = ["BINS", "colour_histogram", "similarity"]

#: Levels per RGB channel: 4 (64 joint bins) separates the paints of cars (white, grey, black, red,
#: blue, ...) while a car of 50 pixels still fills its bins; finer bins split one paint's shading.
BINS = 4


def colour_histogram(image: np.ndarray, mask: BoxedMask) -> np.ndarray | None:
    """``[BINS**3]`` joint RGB histogram of the pixels of ``mask`` in ``image``, summing to 1.

    Args:
        image: ``[H, W, 3]`` uint8 frame (any channel order, the same for every frame).
        mask: the object's mask in that frame.

    Returns:
        The histogram, or None for an empty mask.
    """
    if mask.box is None:
        return None
    y0, y1, x0, x1 = mask.box
    pixels = image[y0:y1, x0:x1][mask.crop].astype(np.int64) * BINS // 256  # [P, 3] levels
    codes = (pixels[:, 0] * BINS + pixels[:, 1]) * BINS + pixels[:, 2]
    hist = np.bincount(codes, minlength=BINS**3).astype(np.float64)
    return hist / hist.sum()


def similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Bhattacharyya coefficient of two histograms that sum to 1: 1 for the same colours, 0 for
    disjoint ones."""
    return float(np.sqrt(a * b).sum())
