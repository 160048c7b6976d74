"""Depth metrics against numbers worked out by hand on tiny arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from insta_dm.metrics import METRICS, DepthSample, evaluate_depth, garg_crop_mask, resize_to


def approx(expected: dict[str, float]) -> dict[str, float]:
    return pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_seven_metrics_by_hand_range_and_clipping():
    # Valid: the first row (gt 10) and gt 50; 0 (none), 90 (> 80) and 80 (the bound is exclusive) are out.
    # Prediction 100 is clipped to 80 before the errors.
    gt = np.array([[10, 10, 10, 10], [0, 90, 80, 50]], np.float32)
    pred = np.array([[10, 13, 17, 25], [5, 5, 5, 100]], np.float32)
    result = evaluate_depth([("a", pred, gt)], median_scaling=False)
    # |d| / gt: 0, .3, .7, 1.5, 30/50;  d^2 / gt: 0, .9, 4.9, 22.5, 18;  d^2: 0, 9, 49, 225, 900
    # max ratio: 1, 1.3, 1.7, 2.5, 1.6 -> below 1.25: 1 of 5, below 1.5625: 2, below 1.953125: 4
    log_sq = math.log(1.3) ** 2 + math.log(1.7) ** 2 + math.log(2.5) ** 2 + math.log(1.6) ** 2
    assert result.metrics == approx(
        {
            "abs_rel": 3.1 / 5,
            "sq_rel": 46.3 / 5,
            "rmse": math.sqrt(1183 / 5),
            "rmse_log": math.sqrt(log_sq / 5),
            "a1": 0.2,
            "a2": 0.4,
            "a3": 0.8,
        }
    )
    assert list(result.metrics) == list(METRICS)
    assert result.count == 1 and result.skipped == []
    np.testing.assert_array_equal(result.scale_ratios, [1.0])


def test_median_scaling_before_the_errors():
    gt = np.array([[2, 4], [8, 0]], np.float32)
    pred = np.array([[1, 2], [2, 7]], np.float32)
    result = evaluate_depth([("a", pred, gt)])
    # median(gt) / median(pred) over the 3 valid pixels = 4 / 2; scaled prediction 2, 4, 4 against 2, 4, 8.
    assert result.metrics == approx(
        {
            "abs_rel": 0.5 / 3,
            "sq_rel": (16 / 8) / 3,
            "rmse": math.sqrt(16 / 3),
            "rmse_log": math.log(2) / math.sqrt(3),
            "a1": 2 / 3,
            "a2": 2 / 3,
            "a3": 2 / 3,
        }
    )
    np.testing.assert_allclose(result.scale_ratios, [2.0])


def test_predictions_are_clipped_after_scaling():
    gt = np.full((1, 3), 10.0)
    # Scaled by 10 / 100: 10, 10, 20 (abs_rel 1/3). Clipping to 80 first would make them all 10.
    result = evaluate_depth([("a", np.array([[100.0, 100.0, 200.0]]), gt)])
    assert result.metrics["abs_rel"] == pytest.approx(1 / 3)
    # Scaled by 75 / 1: 75, 75, 375 -> 80 against 70, 75, 79.
    result = evaluate_depth([("b", np.array([[1.0, 1.0, 5.0]]), np.array([[70.0, 75.0, 79.0]]))])
    assert result.metrics["abs_rel"] == pytest.approx((5 / 70 + 1 / 79) / 3)


def test_metrics_are_averaged_over_images_not_pixels():
    one = ("one", np.array([[15.0]]), np.array([[10.0]]))  # abs_rel 0.5 on 1 pixel
    three = ("three", np.full((1, 3), 10.0), np.full((1, 3), 10.0))  # 0 on 3 pixels
    result = evaluate_depth([one, three], median_scaling=False)
    assert result.metrics["abs_rel"] == pytest.approx(0.25)  # a pixel average would be 0.125
    assert result.metrics["a1"] == pytest.approx(0.5)


def test_scale_ratio_spread_is_relative_to_the_median():
    samples = [(str(s), np.full((2, 2), 1.0), np.full((2, 2), s)) for s in (2.0, 4.0, 6.0)]
    result = evaluate_depth(samples)
    assert result.metrics["abs_rel"] == pytest.approx(0.0)
    assert result.scale_median == pytest.approx(4.0)
    assert result.scale_std == pytest.approx(np.std([0.5, 1.0, 1.5]))


def test_images_without_ground_truth_are_skipped_and_counted():
    empty = ("empty", np.ones((2, 2)), np.zeros((2, 2)))
    far = ("far", np.ones((2, 2)), np.full((2, 2), 100.0))
    good = ("good", np.full((2, 2), 5.0), np.full((2, 2), 4.0))
    result = evaluate_depth([empty, good, far], median_scaling=False)
    assert result.count == 1 and result.skipped == ["empty", "far"]
    assert result.metrics["abs_rel"] == pytest.approx(0.25)
    assert all(np.isfinite(list(result.metrics.values())))
    with pytest.raises(ValueError, match=r"no image has ground truth.*2 image\(s\) skipped"):
        evaluate_depth([empty, far])


def test_garg_crop_fractions_of_the_ground_truth_size():
    # 0.40810811 * 375 = 153.04, 0.99189189 * 375 = 371.96, 0.03594771 * 1242 = 44.65, 0.96405229 * 1242 = 1197.35
    expected = np.zeros((375, 1242), bool)
    expected[153:371, 44:1197] = True
    np.testing.assert_array_equal(garg_crop_mask((375, 1242)), expected)


def test_garg_crop_leaves_out_pixels_outside_it():
    gt = np.full((375, 1242), 10.0)
    pred = np.full_like(gt, 10.0)
    pred[:153] = 20.0  # wrong only above the crop
    assert evaluate_depth([("a", pred, gt)], median_scaling=False, crop="garg").metrics["abs_rel"] == 0.0
    assert evaluate_depth([("a", pred, gt)], median_scaling=False).metrics["abs_rel"] > 0.0


def test_background_and_objects_split_with_the_image_scale():
    gt = np.full((2, 2), 10.0)
    # Median scaling by 10 / 5 = 2 makes the background exact and the object pixel 20 against 10.
    scaled = DepthSample("scaled", np.array([[5.0, 5.0], [5.0, 10.0]]), gt, np.array([[0, 0], [0, 1]], bool))
    # Another image: 2 background pixels off by 20 %, no object pixel.
    plain = DepthSample("plain", np.array([[4.0, 4.0], [5.0, 5.0]]), gt, np.zeros((2, 2), bool))
    result = evaluate_depth([scaled, plain])
    # plain: ratio 10 / 4.5, predictions 8.888.. and 11.111.. -> abs_rel 1/9 everywhere.
    assert result.metrics["abs_rel"] == pytest.approx((0.25 + 1 / 9) / 2)
    assert result.regions["objects"]["abs_rel"] == pytest.approx(1.0)  # averaged over the 1 image with objects
    assert result.regions["background"]["abs_rel"] == pytest.approx((0.0 + 1 / 9) / 2)
    assert result.region_counts == {"background": 2, "objects": 1}


def test_no_regions_without_masks():
    result = evaluate_depth([("a", np.ones((2, 2)), np.ones((2, 2)))])
    assert result.regions == {} and result.region_counts == {}


def test_bad_samples_name_the_image():
    with pytest.raises(ValueError, match=r"frame7: prediction \[2, 3\] and ground truth \[3, 2\] differ"):
        evaluate_depth([("frame7", np.ones((2, 3)), np.ones((3, 2)))])
    with pytest.raises(ValueError, match="frame8: the prediction has NaN"):
        evaluate_depth([("frame8", np.full((2, 2), np.nan), np.ones((2, 2)))])
    with pytest.raises(ValueError, match="frame9: the prediction's median"):
        evaluate_depth([("frame9", np.zeros((2, 2)), np.ones((2, 2)))])
    with pytest.raises(ValueError, match="crop"):
        evaluate_depth([], crop="eigen")


def test_resize_is_bilinear_on_pixel_centres():
    pred = np.tile(np.arange(4, dtype=np.float32), (2, 1))  # value = column
    # Target column x samples source column (x + 0.5) / 2 - 0.5, clamped at the borders.
    expected = [0.0, 0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.0]
    np.testing.assert_allclose(resize_to(pred, (4, 8)), np.tile(expected, (4, 1)))


def test_resize_masks_nearest_and_refuse_transposed_maps():
    mask = np.array([[0, 1], [0, 0]], np.uint16)
    np.testing.assert_array_equal(resize_to(mask, (4, 4), "nearest"), np.kron([[0, 1], [0, 0]], np.ones((2, 2))) > 0)
    with pytest.raises(ValueError, match=r"a \[832, 256\] map cannot be resized to \[375, 1242\]"):
        resize_to(np.ones((832, 256)), (375, 1242))
    assert resize_to(np.ones((256, 832)), (375, 1242)).shape == (375, 1242)
