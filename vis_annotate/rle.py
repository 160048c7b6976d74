"""COCO run-length encoding of binary masks, via pycocotools (the reference implementation).

pycocotools trusts what it decodes: counts that do not add up to ``H * W`` decode to a mask padded
with zeros or filled from memory past the end, and negative counts overflow. :func:`decode`
checks the runs first (:func:`runs`), so a malformed RLE is a ValueError that says what is wrong.
"""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

__all__ = ["encode", "decode", "encode_uncompressed", "runs"]


def encode(mask: np.ndarray) -> dict:
    """Compressed RLE of a ``[H, W]`` binary mask: ``{"size": [H, W], "counts": str}``."""
    rle = mask_utils.encode(np.asfortranarray(mask, dtype=np.uint8))
    return {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}


def _size(rle: dict) -> tuple[int, int]:
    size = rle.get("size")
    if not isinstance(size, list | tuple) or len(size) != 2 or not all(_is_int(s) and s >= 0 for s in size):
        raise ValueError(f"RLE size must be [height, width] with two non-negative integers, got {size!r}")
    return int(size[0]), int(size[1])


def _is_int(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _compressed_runs(counts: bytes) -> list[int]:
    """The run lengths of COCO's compressed counts: each run a little-endian sequence of 5-bit
    groups stored as ``chr(48 + group)`` (bit 0x20 set: more groups follow; 0x10 of the last group:
    negative), and every run after the second stored relative to the one two before it."""
    values: list[int] = []
    value = shift = 0
    for byte in counts:
        group = byte - 48
        if not 0 <= group < 64:
            raise ValueError(f"compressed RLE counts hold the character {chr(byte)!r}, outside '0'..'o'")
        value |= (group & 0x1F) << shift
        shift += 5
        if group & 0x20:
            continue
        if group & 0x10:
            value -= 1 << shift
        if len(values) > 2:
            value += values[-2]
        values.append(value)
        value = shift = 0
    if shift:
        raise ValueError("compressed RLE counts end in the middle of a run")
    return values


def runs(rle: dict) -> tuple[tuple[int, int], list[int]]:
    """The size and the run lengths of a compressed or uncompressed RLE dict, checked.

    Returns:
        ``((H, W), runs)``: runs alternate 0s and 1s in column-major order, 0s first.

    Raises:
        ValueError: no ``size`` of two non-negative integers, counts that are not a string or a
            list of integers, a negative run, or runs that do not add up to ``H * W``.
    """
    if not isinstance(rle, dict) or "counts" not in rle:
        raise ValueError(f"an RLE is an object with 'size' and 'counts', got {str(rle)[:80]}")
    h, w = _size(rle)
    counts = rle["counts"]
    if isinstance(counts, str):
        try:
            counts = counts.encode("ascii")
        except UnicodeEncodeError:
            raise ValueError("compressed RLE counts must be ASCII characters '0'..'o'") from None
    if isinstance(counts, bytes):
        values = _compressed_runs(counts)
    elif isinstance(counts, list) and all(_is_int(c) for c in counts):
        values = [int(c) for c in counts]
    else:
        raise ValueError(f"RLE counts must be a string (compressed) or a list of integers, got {str(counts)[:80]}")
    if any(v < 0 for v in values):
        raise ValueError(f"RLE counts hold a negative run ({min(values)})")
    if sum(values) != h * w:
        raise ValueError(f"RLE runs add up to {sum(values)} pixels, but its size {h}x{w} has {h * w}")
    return (h, w), values


def decode(rle: dict) -> np.ndarray:
    """``[H, W]`` bool mask of a compressed or uncompressed RLE dict.

    Raises:
        ValueError: a malformed RLE (see :func:`runs`).
    """
    (h, w), values = runs(rle)
    counts = rle["counts"]
    if isinstance(counts, list):
        compressed = mask_utils.frPyObjects({"size": [h, w], "counts": values}, h, w)
    else:
        compressed = {"size": [h, w], "counts": counts.encode("ascii") if isinstance(counts, str) else counts}
    return mask_utils.decode(compressed).astype(bool)


def encode_uncompressed(mask: np.ndarray) -> dict:
    """Uncompressed RLE ``{"size": [H, W], "counts": [int, ...]}`` (column-major runs, 0-run first).

    This is the form TrackEval requires in YouTube-VIS ground truth.
    """
    flat = np.asarray(mask, dtype=bool).ravel(order="F")
    # Run boundaries: positions where the value changes, plus both ends.
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    lengths = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        lengths = [0] + lengths
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": lengths}
