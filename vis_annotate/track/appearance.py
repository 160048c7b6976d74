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
_SHIFT = 8 - (BINS - 1).bit_length()  # a uint8 value's level: its top bits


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
    levels = image[y0:y1, x0:x1][mask.crop] >> _SHIFT  # [P, 3] uint8 levels, 0..BINS-1
    codes = (levels[:, 0].astype(np.intp) * BINS + levels[:, 1]) * BINS + levels[:, 2]
    hist = np.bincount(codes, minlength=BINS**3).astype(np.float64)
    return hist / hist.sum()


def similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Bhattacharyya coefficient of two histograms that sum to 1: 1 for the same colours, 0 for
    disjoint ones."""
    return float(np.sqrt(a * b).sum())
