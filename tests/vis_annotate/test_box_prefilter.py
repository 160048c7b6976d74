"""The tracker's box pre-filter: it skips only pairs whose mask score is 0, so results are unchanged."""

from __future__ import annotations

import numpy as np
import pytest

import vis_annotate.masks
import vis_annotate.track.matching
from vis_annotate.flow import DISFlow
from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.masks import BoxedMask, box_array, boxes_overlap, overlap
from vis_annotate.synth import render_sequence
from vis_annotate.track import MaskTracker


def pairwise(a: list[BoxedMask], b: list[BoxedMask], grow: np.ndarray) -> np.ndarray:
    """The test one pair at a time: box of ``a[i]`` grown by ``grow[i]`` against the box of ``b[j]``."""
    out = np.zeros((len(a), len(b)), bool)
    for i, (p, g) in enumerate(zip(a, grow)):
        for j, q in enumerate(b):
            if p.box is not None and q.box is not None:
                y0, y1, x0, x1 = p.box
                out[i, j] = overlap((y0 - g, y1 + g, x0 - g, x1 + g), q.box) is not None
    return out


def test_boxes_overlap_matches_the_pairwise_test():
    rng = np.random.default_rng(0)
    masks = []
    for _ in range(40):
        m = np.zeros((40, 60), bool)
        if rng.random() > 0.2:  # the others are empty
            y, x = rng.integers(0, 36), rng.integers(0, 56)
            m[y : y + rng.integers(1, 8), x : x + rng.integers(1, 8)] = True
        masks.append(BoxedMask.of(m))
    a, b = masks[:15], masks[15:]
    for grow in (np.zeros(len(a), np.int64), rng.integers(0, 4, len(a))):
        expected = pairwise(a, b, grow)
        assert expected.any() and not expected.all()
        np.testing.assert_array_equal(boxes_overlap(box_array(a), box_array(b), grow), expected)
    np.testing.assert_array_equal(boxes_overlap(box_array(a), box_array(b), 3), pairwise(a, b, [3] * len(a)))


def test_touching_boxes_do_not_overlap_until_grown():
    size = (10, 10)
    left, right = np.zeros(size, bool), np.zeros(size, bool)
    left[2:5, 0:3], right[2:5, 3:6] = True, True  # half-open boxes: x 0..3 and 3..6 share no pixel
    a, b = box_array([BoxedMask.of(left)]), box_array([BoxedMask.of(right)])
    assert not boxes_overlap(a, b, 0)[0, 0] and boxes_overlap(a, b, 1)[0, 0]


AFFINITY = MaskTracker._affinity


def track(seq, flows, monkeypatch):
    """The tracked sequence, review list and every frame's affinity matrix."""
    affinities = []

    def recorded(self, *args):
        affinity, flow_iou = AFFINITY(self, *args)
        affinities.append(affinity)
        return affinity, flow_iou

    monkeypatch.setattr(MaskTracker, "_affinity", recorded)
    tracker = MaskTracker()
    tracker.update(seq.detections[0])
    for dets, (f, b) in zip(seq.detections[1:], flows):
        tracker.update(dets, f, b, non_occluded(b, f))
    return tracker.finish(), tracker.review(), affinities


@pytest.mark.parametrize("preset", ["noisy", "crowded"])
def test_results_are_those_of_scoring_every_pair(preset, monkeypatch):
    seq = render_sequence(preset, frames=14, height=128, width=416, seed=2)
    flows = DISFlow("medium").pairs(seq.images[:-1], seq.images[1:])
    tracked, review, affinities = track(seq, flows, monkeypatch)

    # Without the pre-filter: every pair of present masks scored.
    def present(a, b, grow=0):
        return (a[:, 1] > a[:, 0])[:, None] & (b[:, 1] > b[:, 0])[None, :]

    for module in (vis_annotate.masks, vis_annotate.track.matching):
        monkeypatch.setattr(module, "boxes_overlap", present)
    unfiltered, unfiltered_review, unfiltered_affinities = track(seq, flows, monkeypatch)

    assert sum(a.size for a in affinities) > 50 * len(affinities)
    for a, b in zip(affinities, unfiltered_affinities, strict=True):
        np.testing.assert_array_equal(a, b)  # the same numbers, every 0 included
    assert tracked.tracks == unfiltered.tracks
    for frame, other in zip(tracked, unfiltered):
        np.testing.assert_array_equal(frame.masks, other.masks)
        np.testing.assert_array_equal(frame.track_ids, other.track_ids)
        np.testing.assert_array_equal(frame.category_ids, other.category_ids)
        np.testing.assert_array_equal(frame.scores, other.scores)
    assert review == unfiltered_review
