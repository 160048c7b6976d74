"""The loss terms of the paper ("Training loss"), and the stillness prior, as pure functions on tensors.

``L = lambda_p L_p + lambda_g L_g + lambda_s L_s + lambda_t L_t + lambda_h L_h + lambda_m L_m``:

* :func:`photometric_error`: ``(1 - gamma) |I - I_hat|_1 + gamma (1 - SSIM(I, I_hat))``, gamma = 0.85,
  weighted by ``V = (1 - D_diff) * M_hat`` into ``L_p`` with :func:`masked_mean`.
* :func:`depth_inconsistency`: ``D_diff = |D_hat - D_sc| / (D_hat + D_sc)``, into ``L_g`` (weighted by ``M_hat``).
* :func:`edge_aware_smoothness`: ``L_s``, squared as the paper writes it.
* :func:`translation_prior_loss`: ``L_t``, the norm difference plus a cosine term between the
  displacement the predicted motion gives the object's centroid (:func:`object_displacement`) and
  the mean 3D shift of the object's points (:func:`translation_prior`).
* :func:`stillness_loss`: ``L_m`` (not the paper's; ``--stillness-weight 0`` turns it off), each
  object's displacement over its distance, so that an object moves only where the images ask it to.
* :func:`height_prior_loss`: ``L_h``, an object's mean depth against ``f_y p_h / h``, over the image's
  detached mean depth.

The paper writes the pixel sums of ``L_p`` and ``L_g`` as sums; they are taken here as means over the
weight of the valid mask (the official code's ``mean_on_mask``), so that the loss weights do not depend
on the image size. Every division is guarded: an empty mask, a one-pixel mask or a batch without
instances gives a finite loss (zero where nothing is there to measure).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from insta_dm.geometry import backproject
from insta_dm.shapes import check_shape

__all__ = [
    "ssim",
    "edge_aware_smoothness",
    "photometric_error",
    "depth_inconsistency",
    "masked_mean",
    "mask_mean_point",
    "moved_source_centroid",
    "object_displacement",
    "translation_prior",
    "translation_prior_loss",
    "stillness_loss",
    "mask_pixel_height",
    "fitted_height_prior",
    "height_prior_loss",
]

_EPS = 1e-7


def ssim(x: Tensor, y: Tensor, *, c1: float = 0.01**2, c2: float = 0.03**2) -> Tensor:
    """Structural similarity over 3x3 windows (average pooling, reflection padding), as the peers use.

    Args:
        x: ``[B, C, H, W]`` image (``c1, c2`` are tuned for values in [0, 1]), ``H, W >= 2``.
        y: ``[B, C, H, W]`` image.
        c1: luminance stabiliser. c2: contrast stabiliser.

    Returns:
        ``[B, C, H, W]`` SSIM index in ``[-1, 1]`` (1 for identical images); the photometric
        loss uses ``(1 - ssim) / 2`` or ``1 - ssim``.
    """
    dims = check_shape(x, "B C H W", "x")
    check_shape(y, "B C H W", "y", dims)
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    cov = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * cov + c2)
    den = (mu_x * mu_x + mu_y * mu_y + c1) * (var_x + var_y + c2)
    return num / den


def edge_aware_smoothness(depth: Tensor, image: Tensor, *, squared: bool = True, normalize: bool = True) -> Tensor:
    """Edge-aware depth smoothness, ``mean (|d_x D| e^{-|d_x I|})^2 + mean (|d_y D| e^{-|d_y I|})^2``.

    The paper's term is squared (``squared=True``); the official code uses L1 (``squared=False``)
    on depth divided by its per-image mean (``normalize=True``, which removes the incentive to
    shrink depth). ``|d I|`` is averaged over channels; forward differences, no wrap-around.

    Args:
        depth: ``[B, 1, H, W]`` depth.
        image: ``[B, C, H, W]`` the matching image.
        squared: square the weighted gradients (paper) instead of L1 (official code).
        normalize: divide depth by its per-image mean first.

    Returns:
        ``[]`` scalar loss.
    """
    dims = check_shape(depth, "B 1 H W", "depth")
    check_shape(image, "B C H W", "image", dims)
    if normalize:
        depth = depth / depth.mean((2, 3), keepdim=True).clamp(min=_EPS)
    loss = depth.new_zeros(())
    for dim in (-1, -2):
        n = depth.shape[dim] - 1
        grad_d = (depth.narrow(dim, 1, n) - depth.narrow(dim, 0, n)).abs()
        grad_i = (image.narrow(dim, 1, n) - image.narrow(dim, 0, n)).abs().mean(1, keepdim=True)
        term = grad_d * torch.exp(-grad_i)
        loss = loss + (term * term if squared else term).mean()
    return loss


def photometric_error(
    target: Tensor,
    synthesized: Tensor,
    *,
    gamma: float = 0.85,
    valid: Tensor | None = None,
    halve_ssim: bool = False,
    max_l1: float | None = None,
) -> Tensor:
    """Per-pixel photometric error ``(1 - gamma) |I - I_hat|_1 + gamma (1 - SSIM(I, I_hat))``.

    Both terms are averaged over channels. ``1 - SSIM`` is in ``[0, 2]`` as the paper writes it;
    ``halve_ssim`` takes ``clamp((1 - SSIM) / 2, 0, 1)`` as the authors' code (and monodepth2) do.

    With ``valid``, the pixels the synthesis left empty (holes, pixels that left the view) are
    filled from the target (without gradient) before the SSIM, so a 3x3 window next to a hole
    compares what was synthesised, not a jump to 0; their own error is then 0, and the caller
    leaves them out of the mean anyway.

    Args:
        target: ``[B, C, H, W]`` the real view, values in [0, 1].
        synthesized: ``[B, C, H, W]`` the view synthesised from a neighbour.
        gamma: the SSIM share, 0.85 in the paper.
        valid: ``[B, 1, H, W]`` where ``synthesized`` holds a reconstruction (None: everywhere).
        halve_ssim: the authors' ``(1 - SSIM) / 2``.
        max_l1: each channel's absolute difference clamped to this (the authors' 1, on images in
            [-1, 1]); None: not clamped.

    Returns:
        ``[B, 1, H, W]`` error map.
    """
    dims = check_shape(target, "B C H W", "target")
    check_shape(synthesized, "B C H W", "synthesized", dims)
    if valid is not None:
        check_shape(valid, "B 1 H W", "valid", dims)
        synthesized = torch.where(valid > 0, synthesized, target.detach())
    l1 = (target - synthesized).abs()
    l1 = (l1 if max_l1 is None else l1.clamp(max=max_l1)).mean(1, keepdim=True)
    dissimilarity = 1 - ssim(target, synthesized)
    if halve_ssim:
        dissimilarity = (dissimilarity / 2).clamp(0, 1)
    return (1 - gamma) * l1 + gamma * dissimilarity.mean(1, keepdim=True)


def depth_inconsistency(projected: Tensor, computed: Tensor) -> Tensor:
    """SC-SfMLearner's normalised depth difference ``|D_hat - D_sc| / (D_hat + D_sc)``, in [0, 1].

    Args:
        projected: ``[B, 1, H, W]`` the neighbour's depth sampled at the target's projections
            (``D_hat``); ``<= 0`` where there is none.
        computed: ``[B, 1, H, W]`` the target's depth moved into the neighbour's camera (``D_sc``).

    Returns:
        ``[B, 1, H, W]``; 0 where either depth is not positive (mask those pixels out yourself).
    """
    dims = check_shape(projected, "B 1 H W", "projected")
    check_shape(computed, "B 1 H W", "computed", dims)
    valid = (projected > 0) & (computed > 0)
    diff = (projected - computed).abs() / (projected + computed).clamp(min=_EPS)
    return torch.where(valid, diff.clamp(max=1), torch.zeros_like(diff))


def masked_mean(value: Tensor, weight: Tensor, normalizer: Tensor | None = None) -> Tensor:
    """``sum(value * weight) / sum(normalizer)``, 0 when the normaliser is empty (no NaN).

    Args:
        value: a per-pixel map, e.g. ``[B, 1, H, W]``.
        weight: the same shape (or broadcastable): the per-pixel weight.
        normalizer: what the sum is divided by (default ``weight``).

    Returns:
        ``[]`` scalar.
    """
    normalizer = weight if normalizer is None else normalizer
    total = normalizer.sum()
    return (value * weight).sum() / total.clamp(min=_EPS) * (total > 0)


def mask_mean_point(depth: Tensor, masks: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """The mean 3D point of each mask's pixels (back-projected with their depth).

    Args:
        depth: ``[B, 1, H, W]`` depth; pixels with depth ``<= 0`` do not count.
        masks: ``[B, N, H, W]`` binary masks.
        K: ``[B, 3, 3]`` intrinsics.

    Returns:
        A tuple ``(points, valid)``: ``points [B, N, 3]`` the mean point in camera coordinates
        (0 for an empty mask) and ``valid [B, N]`` bool, whether the mask had a pixel with depth.
    """
    dims = check_shape(depth, "B 1 H W", "depth")
    check_shape(masks, "B N H W", "masks", dims)
    weight = masks.to(depth.dtype) * (depth > 0)
    count = weight.sum((2, 3))  # [B, N]
    points = backproject(depth, K)  # [B, 3, H, W]
    total = torch.einsum("bnhw,bchw->bnc", weight, points)
    return total / count.clamp(min=1)[..., None], count > 0


def moved_source_centroid(
    src_depth: Tensor, src_masks: Tensor, T_d_s: Tensor, K: Tensor
) -> tuple[Tensor, Tensor]:
    """Each object's mean source point moved into the destination camera by ego-motion: where the
    object was at the source's time, in destination-camera coordinates (the intermediate frame).

    Forward projection moves every source point by ``T_d_s``; the mean of the moved points is the
    moved mean point, so this needs no rasterisation.

    Args:
        src_depth: ``[B, 1, H, W]`` source depth. src_masks: ``[B, N, H, W]`` its instance masks.
        T_d_s: ``[B, 4, 4]`` source camera to destination camera (ego-motion).
        K: ``[B, 3, 3]`` intrinsics.

    Returns:
        A tuple ``(points [B, N, 3], valid [B, N])``, without gradient.
    """
    with torch.no_grad():
        src_mean, src_ok = mask_mean_point(src_depth, src_masks, K)
        T = T_d_s.to(src_mean.dtype)
        moved = src_mean @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    return moved, src_ok


def object_displacement(T_d_fw: Tensor, points: Tensor) -> Tensor:
    """How far an object motion moves the object's own points: ``T_d_fw p - p``.

    This, not the translation column of ``T_d_fw``, is what compares with the translation prior: a
    rigid motion's translation depends on where the rotation is taken about (a 5 degree yaw about
    a point 15 m ahead has ``|t| = 1.31`` m and moves that point not at all).

    Args:
        T_d_fw: ``[C, 4, 4]`` object motions, from the object's place at the source's time to the
            destination, in destination-camera coordinates.
        points: ``[C, 3]`` each object's centroid at the source's time (:func:`moved_source_centroid`).

    Returns:
        ``[C, 3]`` the displacement (gradient to the motion only).
    """
    check_shape(T_d_fw, "C 4 4", "T_d_fw")
    check_shape(points, "C 3", "points")
    p = points.detach().to(T_d_fw.dtype)
    return torch.einsum("cij,cj->ci", T_d_fw[:, :3, :3], p) + T_d_fw[:, :3, 3] - p


def translation_prior(
    dst_depth: Tensor, dst_masks: Tensor, src_depth: Tensor, src_masks: Tensor, T_d_s: Tensor, K: Tensor
) -> tuple[Tensor, Tensor]:
    """The paper's translation prior ``t_p``: each object's mean 3D point in the destination frame minus
    the mean of its source points forward-projected into the destination camera by ego-motion
    (:func:`moved_source_centroid`).

    Args:
        dst_depth: ``[B, 1, H, W]`` destination depth. dst_masks: ``[B, N, H, W]`` its instance masks.
        src_depth: ``[B, 1, H, W]`` source depth. src_masks: ``[B, N, H, W]`` the same instances in it.
        T_d_s: ``[B, 4, 4]`` source camera to destination camera (ego-motion).
        K: ``[B, 3, 3]`` intrinsics.

    Returns:
        A tuple ``(t_p, valid)``: ``t_p [B, N, 3]`` in destination-camera coordinates (no gradient:
        it is a prior) and ``valid [B, N]``, whether both masks had pixels with depth.
    """
    with torch.no_grad():
        dst_mean, dst_ok = mask_mean_point(dst_depth, dst_masks, K)
        moved, src_ok = moved_source_centroid(src_depth, src_masks, T_d_s, K)
    return dst_mean - moved, dst_ok & src_ok


def translation_prior_loss(translation: Tensor, prior: Tensor, valid: Tensor, *, eps: float = 1e-6) -> Tensor:
    """Per instance, ``| ||t|| - ||t_p|| | + (1 - cos(t, t_p))``: the paper's ``L_t`` before the sum over k.

    Args:
        translation: ``[..., 3]`` each object's predicted displacement (:func:`object_displacement`;
            for a pure translation, its translation).
        prior: ``[..., 3]`` the translation priors (:func:`translation_prior`).
        valid: ``[...]`` bool, the instances that have a prior.
        eps: norms below this make the cosine term 0 (no motion has no direction).

    Returns:
        ``[...]`` the loss of each instance, 0 where not ``valid``.
    """
    dims = check_shape(translation, "... 3", "translation")
    check_shape(prior, "... 3", "prior", dims)
    if prior.shape != translation.shape or valid.shape != translation.shape[:-1]:
        raise ValueError(
            f"prior, valid: expected shapes {list(translation.shape)} and {list(translation.shape[:-1])}, "
            f"got {list(prior.shape)} and {list(valid.shape)}"
        )
    norm_t, norm_p = translation.norm(dim=-1), prior.norm(dim=-1)
    defined = (norm_t > eps) & (norm_p > eps)
    cosine = (translation * prior).sum(-1) / (norm_t * norm_p).clamp(min=eps)
    angle = torch.where(defined, 1 - cosine, torch.zeros_like(cosine))
    return ((norm_t - norm_p).abs() + angle) * valid


def stillness_loss(displacement: Tensor, points: Tensor, valid: Tensor, *, eps: float = 1e-6) -> Tensor:
    """Per instance, ``||T p - p|| / ||p||``: how far the object's own motion moves its centroid, in
    units of its distance (so the term does not depend on the depth's scale).

    A sparsity prior on the object motions, in the spirit of the one Li et al. (CoRL 2020) put on
    their residual translation field: an object costs nothing only when it does not move, so a
    parked car's parallax is left to the camera's motion and the depth to explain rather than to a
    motion of its own.

    Args:
        displacement: ``[..., 3]`` each object's displacement (:func:`object_displacement`).
        points: ``[..., 3]`` the centroid it is measured at (the displacement's ``points``).
        valid: ``[...]`` bool, the instances whose centroid is known.

    Returns:
        ``[...]`` the loss of each instance (gradient to the displacement only), 0 where not ``valid``.
    """
    dims = check_shape(displacement, "... 3", "displacement")
    check_shape(points, "... 3", "points", dims)
    distance = points.detach().norm(dim=-1).clamp(min=eps)
    return displacement.norm(dim=-1) / distance * valid


def mask_pixel_height(masks: Tensor) -> Tensor:
    """Height of each mask in pixel rows, ``max row - min row + 1`` (1 for a one-row mask, 0 if empty).

    Args:
        masks: ``[B, N, H, W]`` binary masks.

    Returns:
        ``[B, N]`` float heights (no gradient).
    """
    check_shape(masks, "B N H W", "masks")
    rows = masks.amax(-1) > 0  # [B, N, H]
    index = torch.arange(masks.shape[-2], device=masks.device, dtype=masks.dtype)
    top = torch.where(rows, index, torch.full_like(index, float("inf"))).amin(-1)
    bottom = torch.where(rows, index, torch.full_like(index, -1.0)).amax(-1)
    return torch.where(rows.any(-1), bottom - top + 1, torch.zeros_like(top))


def fitted_height_prior(depth: Tensor, masks: Tensor, fy: Tensor) -> Tensor | None:
    """The ``p_h`` that makes :func:`height_prior_loss` of these depths smallest (no gradient).

    Each instance's term is ``(f_y / (h_k mean(D))) |D_k h_k / f_y - p_h|``, so the best ``p_h`` is the
    median of the heights ``D_k h_k / f_y`` the depths give the instances, weighted by
    ``f_y / (h_k mean(D))``: where a learned ``p_h`` would settle if it kept up with the depth's scale.

    Args:
        depth: ``[B, 1, H, W]`` predicted depth.
        masks: ``[B, N, H, W]`` binary instance masks (empty slots are ignored).
        fy: ``[B]`` vertical focal length in pixels.

    Returns:
        ``[]`` the fitted height in the depth's unit, or None without instances.
    """
    dims = check_shape(depth, "B 1 H W", "depth")
    check_shape(masks, "B N H W", "masks", dims)
    with torch.no_grad():
        area = masks.sum((2, 3))  # [B, N]
        present = area > 0
        if not present.any():
            return None
        h = mask_pixel_height(masks).clamp(min=1)
        object_depth = (masks * depth).sum((2, 3)) / area.clamp(min=1)
        heights = (object_depth * h / fy[:, None])[present]
        weights = (fy[:, None] / (h * depth.mean((1, 2, 3)).clamp(min=_EPS)[:, None]))[present]
        order = heights.argsort()
        cumulative = weights[order].cumsum(0)
        return heights[order][torch.searchsorted(cumulative, cumulative[-1] / 2)]


def height_prior_loss(depth: Tensor, masks: Tensor, fy: Tensor, height_prior: Tensor) -> Tensor:
    """``L_h = sum_k |mean(D over M_k) - f_y p_h / h_k| / mean(D)``, the mean depth detached.

    The object-height constraint of Struct2Depth as the paper uses it: ``p_h`` is one learnable
    height for all objects (its own, smaller learning rate is the trainer's business), ``h_k`` the
    pixel height of instance k (:func:`mask_pixel_height`, at least 1 so a one-row mask stays finite).

    Args:
        depth: ``[B, 1, H, W]`` predicted depth.
        masks: ``[B, N, H, W]`` binary instance masks (empty slots are ignored).
        fy: ``[B]`` vertical focal length in pixels.
        height_prior: ``[]`` the learnable ``p_h`` in the depth's unit.

    Returns:
        ``[]`` scalar, summed over instances and averaged over images; 0 without instances.
    """
    dims = check_shape(depth, "B 1 H W", "depth")
    check_shape(masks, "B N H W", "masks", dims)
    area = masks.sum((2, 3))  # [B, N]
    present = area > 0
    object_depth = (masks * depth).sum((2, 3)) / area.clamp(min=1)
    apparent = fy[:, None] * height_prior / mask_pixel_height(masks).clamp(min=1)
    mean_depth = depth.detach().mean((1, 2, 3)).clamp(min=_EPS)[:, None]
    per_instance = (object_depth - apparent).abs() / mean_depth * present
    return per_instance.sum(1).mean()
