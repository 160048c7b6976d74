"""The upper bound of bench/sweep_tracker.py's ``oracle-filled``: the oracle's detections, and each
true track's visible mask in the frames between (and ``extend`` past) its detected frames."""

from __future__ import annotations

import sys

import numpy as np
from conftest import REPO

from vis_annotate.instances import TrackedInstances
from vis_annotate.masks import BoxedMask

sys.path.insert(0, str(REPO / "bench"))
import sweep_tracker  # noqa: E402

CAR = 3
H, W = 20, 40


def box(y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_gaps_and_ends_get_the_true_masks_below_the_detections():
    # Truth: track 1 moves right 2 px a frame, track 2 stands still; both visible in frames 0-4.
    truth1 = [box(2, 8, 2 + 2 * t, 8 + 2 * t) for t in range(5)]
    truth2 = [box(10, 16, 12, 20) for _ in range(5)]
    ids, categories, scores = np.array([1, 2]), np.array([CAR, CAR]), np.ones(2, np.float32)
    gt = [TrackedInstances(np.stack([truth1[t], truth2[t]]), ids, categories, scores) for t in range(5)]
    # The oracle: track 1 detected in frames 0 and 3, track 2 in frame 2 only; at frame 3 track 1's
    # detection is too large and covers part of track 2.
    detected = {(0, 1): truth1[0], (3, 1): box(2, 12, 8, 16), (2, 2): truth2[2]}
    frames = [
        [(BoxedMask.of(m), track, CAR, 0.9) for (s, track), m in detected.items() if s == t] for t in range(5)
    ]

    def written(extend: int) -> dict[tuple[int, int], np.ndarray]:
        out = {}
        for t, frame in enumerate(sweep_tracker._filled(frames, gt, extend)):
            for mask, track, category, _ in frame:
                assert category == CAR
                full = np.zeros((H, W), bool)
                y0, y1, x0, x1 = mask.box
                full[y0:y1, x0:x1] = mask.crop
                out[t, track] = full
        return out

    inside = written(0)
    assert sorted(inside) == [(0, 1), (1, 1), (2, 1), (2, 2), (3, 1)]  # track 2: one frame, no gap
    for t in (1, 2):
        np.testing.assert_array_equal(inside[t, 1], truth1[t])  # the truth where it was missed
    np.testing.assert_array_equal(inside[3, 1], detected[3, 1])  # the detections as they are

    ends = written(1)
    assert sorted(ends) == sorted([*inside, (4, 1), (1, 2), (3, 2)])  # frame -1 is not in the sequence
    np.testing.assert_array_equal(ends[4, 1], truth1[4])
    # Below the detection where they overlap: track 2's truth without track 1's detected pixels.
    np.testing.assert_array_equal(ends[3, 2], truth2[3] & ~detected[3, 1])
