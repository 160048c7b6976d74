"""Depth metrics by the community's protocol (Eigen et al., as monodepth2 and SC-SfMLearner run it).

Per image: keep ground truth in ``(min_depth, max_depth)`` (and inside the Garg crop on the
Eigen split), scale the prediction by ``median(gt) / median(pred)`` over those pixels (monocular
models; off for metric ones), clip it to ``[min_depth, max_depth]`` *after* scaling, compute the
seven errors. Then average each error over the images. Images without a valid ground-truth pixel
are skipped and counted, so no average is ever NaN.

With instance masks, the same per-image scale is used to split ``abs_rel`` (and the other six)
into object pixels (the union of the instances) and background pixels, as the paper's ablation
table (Table 2) does.

Example (the checkpoint path of ``insta-dm evaluate depth`` does the same)::

    samples = ((stem, resize_to(pred, gt.shape), gt, mask) for stem, pred, gt, mask in frames)
    result = evaluate_depth(samples, crop="garg")
    result.metrics["abs_rel"], result.count, result.skipped
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import cv2
import numpy as np

from vis_annotate.errors import UserError

__all__ = [
    "MIN_DEPTH",
    "MAX_DEPTH",
    "GARG_CROP",
    "MAX_ASPECT_CHANGE",
    "METRICS",
    "REGIONS",
    "DepthSample",
    "DepthEvaluation",
    "garg_crop_mask",
    "depth_errors",
    "resize_to",
    "evaluate_depth",
]

#: Ground truth is kept strictly inside (MIN_DEPTH, MAX_DEPTH) metres; predictions are clipped to
#: [MIN_DEPTH, MAX_DEPTH] after median scaling.
MIN_DEPTH = 1e-3
MAX_DEPTH = 80.0
#: Garg et al.'s crop as fractions of the ground-truth size: (top, bottom) of the height,
#: (left, right) of the width; rows ``int(0.408 H):int(0.992 H)``, columns ``int(0.036 W):int(0.964 W)``.
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
#: :func:`resize_to` refuses a map whose aspect ratio is more than this factor off the target's.
MAX_ASPECT_CHANGE = 1.5
#: The seven metrics, in the order every table prints them.
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
#: The pixel groups of the bg/object split: outside and inside the union of the instance masks.
REGIONS = ("background", "objects")

Crop = Literal["garg", "none"]
Interpolation = Literal["bilinear", "nearest"]


class DepthSample(NamedTuple):
    """One image to evaluate (a plain ``(stem, pred, gt)`` or ``(stem, pred, gt, mask)`` tuple works too).

    Attributes:
        stem: the image's name, used in messages and in ``skipped``.
        pred: ``[H, W]`` predicted depth (any unit when median scaling, metres otherwise).
        gt: ``[H, W]`` ground-truth depth in metres; ``0`` (or anything outside the range) = none.
        mask: ``[H, W]`` bool, True on object pixels (the union of the instance masks), or None.
    """

    stem: str
    pred: np.ndarray
    gt: np.ndarray
    mask: np.ndarray | None = None


@dataclass
class DepthEvaluation:
    """The aggregate of :func:`evaluate_depth`.

    Attributes:
        metrics: the seven metrics (:data:`METRICS`), each the mean over the evaluated images.
        count: number of images evaluated.
        skipped: stems of the images without a valid ground-truth pixel (not in the means).
        scale_ratios: ``[count]`` the per-image median scale ``median(gt) / median(pred)``; all 1
            without median scaling.
        regions: per region of :data:`REGIONS`, the seven metrics over that region's pixels, each
            the mean over the images that have at least one valid pixel there; empty without masks.
        region_counts: per region, the number of images that have such pixels.
    """

    metrics: dict[str, float]
    count: int
    skipped: list[str] = field(default_factory=list)
    scale_ratios: np.ndarray = field(default_factory=lambda: np.zeros(0))
    regions: dict[str, dict[str, float]] = field(default_factory=dict)
    region_counts: dict[str, int] = field(default_factory=dict)

    @property
    def scale_median(self) -> float:
        """Median of the per-image scale ratios."""
        return float(np.median(self.scale_ratios))

    @property
    def scale_std(self) -> float:
        """Spread of the scale ratios relative to their median, ``std(ratios / median)``, as monodepth2 prints."""
        return float(np.std(self.scale_ratios / self.scale_median))


def garg_crop_mask(shape: tuple[int, int]) -> np.ndarray:
    """The Garg crop of an image of the given ground-truth size.

    Args:
        shape: ``(H, W)`` of the ground truth.

    Returns:
        ``[H, W]`` bool, True inside the crop (bounds truncated to integers, as the peers do).
    """
    height, width = shape
    top, bottom, left, right = (
        np.array(GARG_CROP) * np.array([height, height, width, width], dtype=np.float64)
    ).astype(np.int32)
    mask = np.zeros(shape, bool)
    mask[top:bottom, left:right] = True
    return mask


def depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """The seven errors of one image's valid pixels.

    ``sq_rel`` is the community's ``mean((gt - pred)^2 / gt)`` (not divided by ``gt^2``), kept for
    comparability with every published table; ``a1, a2, a3`` are the fractions of pixels with
    ``max(gt / pred, pred / gt) < 1.25, 1.25^2, 1.25^3``; ``rmse`` in the depths' unit.

    Args:
        gt: ``[N]`` ground-truth depths, all > 0.
        pred: ``[N]`` predicted depths, all > 0 (already scaled and clipped).

    Returns:
        The seven metrics of :data:`METRICS`.
    """
    gt, pred = gt.astype(np.float64), pred.astype(np.float64)
    ratio = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25**2)),
        "a3": float(np.mean(ratio < 1.25**3)),
    }


def resize_to(x: np.ndarray, shape: tuple[int, int], interpolation: Interpolation = "bilinear") -> np.ndarray:
    """Resize a prediction (bilinear, as the peers resize depth) or a mask (nearest) to the ground truth's size.

    Args:
        x: ``[h, w]`` depth map, or a mask (nonzero = True) with ``"nearest"``.
        shape: ``(H, W)`` of the ground truth.
        interpolation: ``"bilinear"`` for depth (``cv2.INTER_LINEAR``, float32 out), ``"nearest"``
            for masks (bool out).

    Returns:
        ``[H, W]`` array (``x`` itself when it already has that size).

    Raises:
        ValueError: ``x`` is not 2-D, or its aspect ratio is more than 1.5 times off the target's
            (a transposed map or another image, not a lower-resolution prediction).
    """
    if x.ndim != 2:
        raise UserError(f"expected a [H, W] array, got shape {list(x.shape)}")
    if x.shape == tuple(shape):
        return x
    height, width = shape
    aspect_change = (x.shape[1] / x.shape[0]) / (width / height)
    if not 1 / MAX_ASPECT_CHANGE < aspect_change < MAX_ASPECT_CHANGE:
        raise UserError(
            f"a {list(x.shape)} map cannot be resized to {[height, width]}: the aspect ratios differ "
            f"by more than {MAX_ASPECT_CHANGE}x"
        )
    if interpolation == "nearest":
        mask = (x != 0).astype(np.uint8)
        return cv2.resize(mask, (width, height), interpolation=cv2.INTER_NEAREST_EXACT).astype(bool)
    return cv2.resize(x.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR)


def _check_sample(sample: tuple) -> DepthSample:
    sample = DepthSample(*sample)
    stem, pred, gt, mask = sample
    if gt.ndim != 2:
        raise UserError(f"{stem}: ground truth must be [H, W], got shape {list(gt.shape)}")
    if pred.shape != gt.shape:
        raise UserError(
            f"{stem}: prediction {list(pred.shape)} and ground truth {list(gt.shape)} differ in shape "
            "(resize the prediction to the ground truth's size first)"
        )
    if mask is not None and mask.shape != gt.shape:
        raise UserError(f"{stem}: mask {list(mask.shape)} and ground truth {list(gt.shape)} differ in shape")
    return sample


def evaluate_depth(
    samples: Iterable[DepthSample | tuple],
    *,
    median_scaling: bool = True,
    crop: Crop = "none",
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
) -> DepthEvaluation:
    """Evaluate predicted depth maps against ground truth by the standard protocol (module docstring).

    Args:
        samples: ``(stem, pred [H, W], gt [H, W], mask [H, W] | None)`` per image, prediction
            already at the ground truth's size (:func:`resize_to`); consumed once, image by image.
        median_scaling: scale each prediction by ``median(gt) / median(pred)`` over the valid
            pixels (monocular models); off for metric depth.
        crop: ``"garg"`` (the Eigen split) or ``"none"``.
        min_depth: lower bound of valid ground truth (exclusive) and of the clipped prediction, metres.
        max_depth: upper bound of valid ground truth (exclusive) and of the clipped prediction, metres.

    Returns:
        The aggregate; each metric is the mean over images of the per-image metric. The regions
        (with masks) use the same per-image scale as "all" and are averaged over the images that
        have valid pixels in that region, so an image without objects does not count as 0 error.

    Raises:
        ValueError: shapes differ, the prediction is not finite or its median is not positive on
            the valid pixels (naming the image), or no image has a valid ground-truth pixel.
    """
    if crop not in ("garg", "none"):
        raise UserError(f"crop: expected 'garg' or 'none', got {crop!r}")
    if not 0 < min_depth < max_depth:
        raise UserError(f"expected 0 < min_depth < max_depth, got {min_depth} and {max_depth}")
    per_image: list[dict[str, float]] = []
    per_region: dict[str, list[dict[str, float]]] = {region: [] for region in REGIONS}
    ratios, skipped, with_masks = [], [], False
    for sample in samples:
        stem, pred, gt, mask = _check_sample(sample)
        valid = (gt > min_depth) & (gt < max_depth)
        if crop == "garg":
            valid &= garg_crop_mask(gt.shape)
        if not valid.any():
            skipped.append(stem)
            continue
        gt_valid = gt[valid].astype(np.float64)
        ratio, pred_valid = _scale_and_clip(
            stem, pred[valid].astype(np.float64), gt_valid, median_scaling, min_depth, max_depth
        )
        ratios.append(ratio)
        per_image.append(depth_errors(gt_valid, pred_valid))
        if mask is not None:
            with_masks = True
            objects = mask[valid].astype(bool)
            for region, pixels in zip(REGIONS, (~objects, objects)):
                if pixels.any():
                    per_region[region].append(depth_errors(gt_valid[pixels], pred_valid[pixels]))
    if not per_image:
        raise UserError(
            f"no image has ground truth in ({min_depth:g}, {max_depth:g}) m"
            + (" inside the Garg crop" if crop == "garg" else "")
            + f": nothing to evaluate ({len(skipped)} image(s) skipped)"
        )
    return DepthEvaluation(
        metrics=_mean(per_image),
        count=len(per_image),
        skipped=skipped,
        scale_ratios=np.array(ratios),
        regions={region: _mean(rows) for region, rows in per_region.items() if rows} if with_masks else {},
        region_counts={region: len(rows) for region, rows in per_region.items()} if with_masks else {},
    )


def _scale_and_clip(
    stem: str, pred: np.ndarray, gt: np.ndarray, median_scaling: bool, min_depth: float, max_depth: float
) -> tuple[float, np.ndarray]:
    """One image's scale ratio and its ``[N]`` valid predictions, scaled, then clipped."""
    if not np.isfinite(pred).all():
        raise UserError(f"{stem}: the prediction has NaN or infinite values where there is ground truth")
    ratio = 1.0
    if median_scaling:
        pred_median = np.median(pred)
        if pred_median <= 0:
            raise UserError(f"{stem}: the prediction's median over the valid pixels is {pred_median:g}, not > 0")
        ratio = float(np.median(gt) / pred_median)
    return ratio, np.clip(pred * ratio, min_depth, max_depth)


def _mean(rows: list[dict[str, float]]) -> dict[str, float]:
    return {name: float(np.mean([row[name] for row in rows])) for name in METRICS}
