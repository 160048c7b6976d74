"""Boxed masks and the scores the tracker uses, against full-frame numpy and pycocotools."""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

from vis_annotate.masks import BoxedMask, bbox, box_array, boxes_overlap, iou_matrix, remove_overlaps
from vis_annotate.track.matching import DetectionIndex

H, W = 30, 40


def rect(y0, y1, x0, x1):
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def boxed(*masks):
    return [BoxedMask.of(m) for m in masks]


def random_masks(n, fill, seed):
    """``n`` random blobs, each inside a random box (so boxes differ and often overlap)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        y0, x0 = rng.integers(0, H - 5), rng.integers(0, W - 5)
        y1, x1 = rng.integers(y0 + 1, H + 1), rng.integers(x0 + 1, W + 1)
        m = np.zeros((H, W), bool)
        m[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) < fill
        out.append(m)
    return out


class TestBoxedMask:
    def test_round_trip_tight_box_area_and_centroid(self):
        m = rect(3, 9, 5, 8)
        m[3, 5] = False
        b = BoxedMask.of(m)
        assert b.box == (3, 9, 5, 8) == bbox(m) and b.crop.shape == (6, 3)
        np.testing.assert_array_equal(b.full(), m)
        assert b.area == 17
        ys, xs = np.nonzero(m)
        np.testing.assert_allclose(b.centroid(), [xs.mean(), ys.mean()])

    def test_empty(self):
        b = BoxedMask.of(np.zeros((H, W), bool))
        assert b.box is None and b.area == 0 and not b.full().any()
        assert np.isnan(b.centroid()).all()
        assert b.shifted(3, 3).box is None

    def test_shift_rounds_and_cuts_at_the_border_with_a_tight_box(self):
        m = rect(2, 5, 3, 7)
        np.testing.assert_array_equal(BoxedMask.of(m).shifted(1.4, -1.6).full(), rect(0, 3, 4, 8))
        assert BoxedMask.of(m).shifted(W, 0).box is None
        cut = BoxedMask.of(m).shifted(-5, 0)
        assert cut.box == (2, 5, 0, 2) and cut.area == 3 * 2
        # A U shape cut at its open side keeps a tight box.
        u = rect(10, 20, 10, 20) & ~rect(10, 17, 13, 17)
        left = BoxedMask.of(u).shifted(0, -13)
        np.testing.assert_array_equal(left.full(), np.roll(u, -13, axis=0) & rect(0, 7, 0, W))
        assert left.box == bbox(left.full())


def test_resized_stretches_about_the_box_centre_and_cuts_at_the_border():
    m = BoxedMask.of(rect(10, 20, 10, 16))
    grown = m.resized(20, 12)
    np.testing.assert_array_equal(grown.full(), rect(5, 25, 7, 19))
    np.testing.assert_array_equal(m.resized(4, 2).full(), rect(13, 17, 12, 14))
    # A disc stays a disc: its area scales by the square of the factor.
    yy, xx = np.mgrid[0:H, 0:W]
    disc = BoxedMask.of((yy - 15) ** 2 + (xx - 20) ** 2 <= 36)
    assert abs(disc.resized(26, 26).area / disc.area - 4.0) < 0.15
    # Grown past the frame: cut there, the box still tight.
    cut = BoxedMask.of(rect(0, 6, 30, 40)).resized(12, 20)
    np.testing.assert_array_equal(cut.full(), rect(0, 9, 25, 40))
    assert cut.box == bbox(cut.full())
    assert m.resized(0, 5).box is None


def test_iou_matrix_matches_pycocotools():
    a, b = random_masks(3, 0.6, 0), random_masks(4, 0.5, 1)
    ref = mask_utils.iou(
        [mask_utils.encode(np.asfortranarray(m.astype(np.uint8))) for m in a],
        [mask_utils.encode(np.asfortranarray(m.astype(np.uint8))) for m in b],
        [0] * 4,
    )
    np.testing.assert_allclose(iou_matrix(boxed(*a), boxed(*b)), ref)
    assert iou_matrix([], boxed(*b)).shape == (0, 4)


def test_boxes_overlap_is_the_grown_boxes_intersecting():
    rng = np.random.default_rng(5)
    masks = [BoxedMask.of(m) for m in random_masks(12, 0.15, 6)] + [BoxedMask.of(np.zeros((H, W), bool))]
    boxes = box_array(masks)
    margin = rng.integers(0, 4, len(masks))
    got = boxes_overlap(boxes, boxes, margin)
    for i, a in enumerate(masks):
        for j, b in enumerate(masks):
            grown = (
                None
                if a.box is None
                else (a.box[0] - margin[i], a.box[1] + margin[i], a.box[2] - margin[i], a.box[3] + margin[i])
            )
            expected = (
                grown is not None
                and b.box is not None
                and max(grown[0], b.box[0]) < min(grown[1], b.box[1])
                and max(grown[2], b.box[2]) < min(grown[3], b.box[3])
            )
            assert got[i, j] == expected, (i, j)
    # Masks that share a pixel always have overlapping boxes.
    assert (boxes_overlap(boxes, boxes) >= (iou_matrix(masks, masks) > 0)).all()


def test_occlusion_aware_iou_is_plain_iou_without_neighbours():
    pred, det = rect(5, 15, 5, 15), rect(7, 17, 5, 15)
    index = DetectionIndex(boxed(det, rect(20, 25, 30, 38)), (H, W))
    np.testing.assert_allclose(index.iou(boxed(pred))[0, 0], iou_matrix(boxed(pred), boxed(det))[0, 0])
    assert index.iou(boxed(pred))[0, 1] == 0.0


def test_prediction_hidden_by_another_detection_still_matches_its_visible_part():
    pred = rect(5, 25, 10, 20)  # the whole object where it is expected
    occluder = rect(0, 30, 14, 30)  # a nearer object covering its right part
    visible = rect(5, 25, 10, 14)
    index = DetectionIndex(boxed(visible, occluder), (H, W))
    assert index.iou(boxed(pred))[0, 0] == 1.0
    assert iou_matrix(boxed(pred), boxed(visible))[0, 0] == 0.4


def test_occlusion_aware_iou_matches_its_formula_on_random_masks():
    dets = remove_overlaps(boxed(*random_masks(4, 0.7, 2)), np.arange(4.0))
    preds = random_masks(5, 0.6, 3)
    valid = np.random.default_rng(4).random((H, W)) < 0.8
    union = np.any([d.full() for d in dets], axis=0)
    got = DetectionIndex(dets, (H, W)).iou(boxed(*preds), valid)
    for i, p in enumerate(preds):
        for j, d in enumerate(dets):
            inter = (p & d.full() & valid).sum()
            expected = inter / ((p & ~union & valid).sum() + (d.full() & valid).sum()) if inter else 0.0
            assert got[i, j] == expected, (i, j)


def test_iou_on_valid_pixels_only():
    pred, det = rect(0, 10, 0, 10), rect(0, 10, 5, 15)
    valid = np.zeros((H, W), bool)
    valid[:, 5:10] = True
    assert DetectionIndex(boxed(det), (H, W)).iou(boxed(pred), valid)[0, 0] == 1.0


def test_aligned_iou_recovers_small_offsets_within_the_radius():
    det = rect(10, 20, 10, 14)  # a thin object
    pred = BoxedMask.of(det).shifted(2, -1)
    index = DetectionIndex(boxed(det), (H, W))
    assert index.aligned_iou([pred], 0)[0, 0] == 2 * 9 / (4 * 10 + 4 * 10 - 2 * 9)
    assert index.aligned_iou([pred], 2)[0, 0] == 1.0
    assert index.aligned_iou([BoxedMask.of(det).shifted(4, 0)], [2])[0, 0] == 2 * 10 / (4 * 10 + 4 * 10 - 2 * 10)
    assert index.aligned_iou([pred], 2, np.zeros((1, 1), bool))[0, 0] == 0.0
    assert index.iou([pred], None, np.zeros((1, 1), bool))[0, 0] == 0.0 < index.iou([pred])[0, 0]


def test_touching_detections_and_border():
    index = DetectionIndex(
        boxed(rect(5, 10, 5, 10), rect(5, 10, 11, 15), rect(20, 25, 30, 40), rect(20, 25, 5, 8), rect(27, 29, 20, 24)),
        (H, W),
    )
    assert index.touches_others(0) and index.touches_others(1)  # 1-px gap
    assert index.touches_others(2)  # right border
    assert not index.touches_others(3)
    assert not index.touches_others(4)  # a pixel from the bottom border is not on it
    np.testing.assert_allclose(index.centroids[0], [7.0, 7.0])


def test_remove_overlaps_gives_pixels_to_the_higher_priority():
    a, b = rect(0, 10, 0, 10), rect(5, 15, 5, 15)
    out = remove_overlaps(boxed(a, b), np.array([0.5, 0.9]))
    np.testing.assert_array_equal(out[1].full(), b)
    np.testing.assert_array_equal(out[0].full(), a & ~b)
    assert out[0].box == bbox(a & ~b)
    covered = remove_overlaps(boxed(rect(6, 9, 6, 9), b), np.array([0.5, 0.9]))
    assert covered[0].box is None and covered[0].area == 0
    ties = remove_overlaps(boxed(a, b), np.array([1.0, 1.0]))
    np.testing.assert_array_equal(ties[1].full(), b & ~a)  # equal priority: the earlier mask wins


def test_runs_are_the_coco_uncompressed_rle_of_the_full_mask():
    rng = np.random.default_rng(5)
    cases = [np.ones((H, W), bool), np.zeros((H, W), bool), rect(0, H, 3, 9), rect(0, 1, 0, 1)]
    cases += [rect(H - 1, H, W - 1, W)]
    cases += [rng.random((H, W)) < p for p in (0.05, 0.5, 0.95)]
    for m in cases:
        runs = BoxedMask.of(m).runs()
        assert sum(runs) == H * W and all(r > 0 for r in runs[1:])
        # pycocotools turns the runs into the same compressed string as it encodes the mask into.
        compressed = mask_utils.frPyObjects({"size": [H, W], "counts": runs}, H, W)
        assert compressed["counts"] == mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))["counts"]
        np.testing.assert_array_equal(mask_utils.decode(compressed).astype(bool), m)
