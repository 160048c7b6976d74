"""COCO run-length encoding of binary masks, via pycocotools (the reference implementation)."""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

__all__ = ["encode", "decode", "encode_uncompressed"]


def encode(mask: np.ndarray) -> dict:
    """Compressed RLE of a ``[H, W]`` binary mask: ``{"size": [H, W], "counts": str}``."""
    rle = mask_utils.encode(np.asfortranarray(mask, dtype=np.uint8))
    return {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}


def decode(rle: dict) -> np.ndarray:
    """``[H, W]`` bool mask of a compressed or uncompressed RLE dict."""
    if isinstance(rle["counts"], list):
        h, w = rle["size"]
        rle = mask_utils.frPyObjects(rle, h, w)
    return mask_utils.decode(rle).astype(bool)


def encode_uncompressed(mask: np.ndarray) -> dict:
    """Uncompressed RLE ``{"size": [H, W], "counts": [int, ...]}`` (column-major runs, 0-run first).

    This is the form TrackEval requires in YouTube-VIS ground truth.
    """
    flat = np.asarray(mask, dtype=bool).ravel(order="F")
    # Run boundaries: positions where the value changes, plus both ends.
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        runs = [0] + runs
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": runs}
