"""Which shard of a run annotates which sequence: balanced by frame count, the same on every machine.

A run split into N shards (``--shard K/N``, a SLURM job array, a Kubernetes Indexed Job) has every
shard list the whole input and compute the same assignment, so no shard needs to hear from another.
Sequences go to shards by their number of frames, longest first, each to the least loaded shard
(ties: the lower shard index; equal lengths: name order). That is greedy list scheduling, whose
largest shard holds at most the mean load plus one sequence (the longest), whatever the lengths:
one long drive no longer makes its shard the last to finish when it shares it with others.

The weights come from the input alone, never from the output folder's state (which differs
between shards while they run): :func:`frame_weight`.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence as Items

import cv2

from vis_annotate.sources import Sequence
from vis_annotate.sources.sequence import ImageSequence
from vis_annotate.sources.video import VideoSequence

__all__ = ["assign", "frame_weight", "frame_weights"]


def _source_frames(sequence: Sequence) -> int | None:
    """Number of source frames, cheaply: image files are counted, a video's container is asked
    (no frame is decoded); None when the container does not say."""
    if isinstance(sequence, ImageSequence):
        return len(sequence.files)
    if isinstance(sequence, VideoSequence):
        capture = cv2.VideoCapture(str(sequence.path))
        try:
            count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else 0
        finally:
            capture.release()
        return count if count > 0 else None
    return None


def frame_weight(sequence: Sequence | None) -> int | None:
    """The frames a sequence will be annotated on, as far as the input tells without reading them:
    its source frames divided by ``every`` (before static frames are dropped, which needs every
    frame read). 0 for a sequence that cannot be listed (it fails at once); None when unknown."""
    if sequence is None:
        return 0
    count = _source_frames(sequence)
    return None if count is None else math.ceil(count / sequence.options.every)


def frame_weights(sequences: Items[Sequence | None]) -> list[int]:
    """:func:`frame_weight` of each sequence; an unknown one counts as the mean of the known
    (rounded up), or 1 when none is known."""
    weights = [frame_weight(s) for s in sequences]
    known = [w for w in weights if w is not None]
    fallback = max(1, math.ceil(sum(known) / len(known))) if known else 1
    return [fallback if w is None else w for w in weights]


def assign(weights: Items[int], count: int) -> list[int]:
    """The shard (0-based) of each item: longest first, each to the least loaded shard.

    Args:
        weights: each item's cost (frames), in a fixed order (the sorted sequence names); ties
            are broken by that order, so the result depends on the weights and their order only.
        count: number of shards N >= 1.

    Returns:
        ``shards[i]`` in ``[0, count)`` for item ``i``. With equal weights this is round robin
        (item i to shard i mod N), as a split by name would be.
    """
    if count < 1:
        raise ValueError(f"the number of shards must be at least 1, got {count}")
    shards = [0] * len(weights)
    loads = [(0, k) for k in range(count)]  # (load, shard): a heap, already ordered
    for i in sorted(range(len(weights)), key=lambda i: (-weights[i], i)):
        load, k = heapq.heappop(loads)
        shards[i] = k
        heapq.heappush(loads, (load + weights[i], k))
    return shards
