"""Mask operations the tracker scores with."""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

from vis_annotate.masks import DetectionIndex, areas, bbox, iou_matrix, remove_overlaps, shift_mask

H, W = 30, 40


def rect(y0, y1, x0, x1):
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_iou_matrix_matches_pycocotools():
    rng = np.random.default_rng(0)
    a = rng.random((3, H, W)) > 0.6
    b = rng.random((4, H, W)) > 0.5
    ref = mask_utils.iou(
        [mask_utils.encode(np.asfortranarray(m.astype(np.uint8))) for m in a],
        [mask_utils.encode(np.asfortranarray(m.astype(np.uint8))) for m in b],
        [0] * 4,
    )
    np.testing.assert_allclose(iou_matrix(a, b), ref)
    assert iou_matrix(a[:0], b).shape == (0, 4)


def test_occlusion_aware_iou_is_plain_iou_without_neighbours():
    pred, det = rect(5, 15, 5, 15), rect(7, 17, 5, 15)
    index = DetectionIndex(np.stack([det, rect(20, 25, 30, 38)]))
    np.testing.assert_allclose(index.iou(pred[None])[0, 0], iou_matrix(pred[None], det[None])[0, 0])


def test_prediction_hidden_by_another_detection_still_matches_its_visible_part():
    pred = rect(5, 25, 10, 20)  # the whole object where it is expected
    occluder = rect(0, 30, 14, 30)  # a nearer object covering its right part
    visible = rect(5, 25, 10, 14)
    index = DetectionIndex(np.stack([visible, occluder]))
    assert index.iou(pred[None])[0, 0] == 1.0
    assert iou_matrix(pred[None], visible[None])[0, 0] == 0.4


def test_iou_on_valid_pixels_only():
    pred, det = rect(0, 10, 0, 10), rect(0, 10, 5, 15)
    valid = np.zeros((H, W), bool)
    valid[:, 5:10] = True
    assert DetectionIndex(det[None]).iou(pred[None], valid)[0, 0] == 1.0


def test_aligned_iou_recovers_small_offsets_within_the_radius():
    det = rect(10, 20, 10, 14)  # a thin object
    pred = shift_mask(det, 2, -1)
    index = DetectionIndex(det[None])
    assert index.aligned_iou(pred[None], 0)[0, 0] < 0.5
    assert index.aligned_iou(pred[None], 2)[0, 0] == 1.0
    assert index.aligned_iou(shift_mask(det, 4, 0)[None], [2])[0, 0] < 1.0


def test_touching_detections_and_border():
    index = DetectionIndex(
        np.stack([rect(5, 10, 5, 10), rect(5, 10, 11, 15), rect(20, 25, 30, 40), rect(20, 25, 5, 8)])
    )
    assert index.touches_others(0) and index.touches_others(1)  # 1-px gap
    assert index.touches_others(2)  # right border
    assert not index.touches_others(3)


def test_remove_overlaps_gives_pixels_to_the_higher_priority():
    a, b = rect(0, 10, 0, 10), rect(5, 15, 5, 15)
    out = remove_overlaps(np.stack([a, b]), np.array([0.5, 0.9]))
    assert out.sum(0).max() == 1
    np.testing.assert_array_equal(out[1], b)
    np.testing.assert_array_equal(out[0], a & ~b)


def test_shift_bbox_and_areas():
    m = rect(2, 5, 3, 7)
    assert bbox(m) == (2, 5, 3, 7) and bbox(np.zeros((H, W), bool)) is None
    np.testing.assert_array_equal(shift_mask(m, 1.4, -1.6), rect(0, 3, 4, 8))
    assert shift_mask(m, W, 0).sum() == 0
    assert shift_mask(m, -5, 0).sum() == 3 * 2  # clipped at the left border
    assert areas(np.stack([m, m[::-1]])).tolist() == [12, 12]
