"""What an object looks like, for telling neighbours apart and finding a lost track again: the
colour histogram of its mask.

A track lost for longer than its motion cues can bridge (a car hidden behind a parked car for a
second) comes back somewhere its motion does not put it precisely, often at another size; two
neighbouring far cars may fit each other's motion cues about as well as their own. An object's
colours do not change with its size or position, so a track keeps the colour histogram of its
whole views (:func:`colour_histogram`, averaged), and the assignment and the re-identification
compare it with a detection's (:func:`similarity`). No trained weights.

Why a histogram and not a descriptor with spatial layout: checked against the ground truth on the
synthetic driving scenes (docs/BENCHMARKS.md, "An appearance descriptor of the masked crop"), a
grid of mean colours over the mask's box (2x2 to 4x2 cells, RGB, Lab or luminance-normalised) and
gradient-orientation histograms of the crop resized to 16x16 told a far car's next view from its
nearest neighbour's no better than the 64-bin histogram (a partial view moves the box, and with
it every cell; and cars share one layout of glass above paint), and finer histograms (8 or 16
levels a channel) far better.
"""

from __future__ import annotations

import numpy as np

from vis_annotate.masks import BoxedMask

__all__ = ["colour_histogram", "similarity"]


def colour_histogram(image: np.ndarray, mask: BoxedMask, levels: int) -> np.ndarray | None:
    """``[levels**3]`` joint RGB histogram of the pixels of ``mask`` in ``image``, summing to 1.

    Args:
        image: ``[H, W, 3]`` uint8 frame (any channel order, the same for every frame).
        mask: the object's mask in that frame.
        levels: levels per channel (2..16; ``TrackerConfig.colour_levels``): a value ``v`` falls in
            level ``v * levels // 256``. 4 (64 joint bins) separates the paints of cars (white,
            grey, black, red, blue, ...) while a car of 50 pixels still fills its bins; finer
            bins split one paint's shading, but tell apart the greys, blacks and glass that 4
            levels put in one bin.

    Returns:
        The histogram, or None for an empty mask.
    """
    if mask.box is None:
        return None
    y0, y1, x0, x1 = mask.box
    px = (image[y0:y1, x0:x1][mask.crop].astype(np.intp) * levels) >> 8  # [P, 3] levels, 0..levels-1
    codes = (px[:, 0] * levels + px[:, 1]) * levels + px[:, 2]
    hist = np.bincount(codes, minlength=levels**3).astype(np.float64)
    return hist / hist.sum()


def similarity(a: np.ndarray, b: np.ndarray, support: np.ndarray | None = None) -> float:
    """Bhattacharyya coefficient of two histograms that sum to 1: 1 for the same colours, 0 for
    disjoint ones.

    Args:
        a, b: ``[B]`` histograms.
        support: the indices of ``b``'s non-zero bins (``np.flatnonzero(b)``), to sum over those
            only: the same value, at a cost that grows with the colours of ``b`` (a far car's few
            dozen pixels) rather than with the bins (4096 at 16 levels).
    """
    if support is None:
        return float(np.sqrt(a * b).sum())
    return float(np.sqrt(a[support] * b[support]).sum())
