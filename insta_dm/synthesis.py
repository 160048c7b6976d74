"""Instance-aware view synthesis (the paper's "Instance-Aware View Synthesis and Projection Consistency").

For a directed pair of frames, source ``s`` (the paper's ``I_1``) and destination ``d`` (``I_2``,
the view being reconstructed), with matched instance masks ``M_s^k``, ``M_d^k``:

1. background mask of the pair ``M^0 = (1 - U_k M_s^k) (1 - U_k M_d^k)`` (:func:`background_mask`);
2. forward projection of the source by ego-motion with the source depth, ``I^fw``, ``M^fw``, ``D^fw``
   (:func:`forward_project`): the ego-motion-free intermediate view, Obj-PoseNet's input;
3. the background inverse-warped with the destination depth and ego-motion
   (:func:`synthesize_background`);
4. each instance inverse-warped from the intermediate view with the destination depth and its own
   6-DoF motion (:func:`synthesize_instances`; ``object_warp="inverse"`` instead warps it straight from
   the source with ego-motion and object motion chained, the ablation's "inverse" row);
5. the composed view ``I_hat = I^iw,0 + sum_k I^fw->iw,k``, its valid mask ``M_hat = M^0 + sum_k M^k`` and
   the depth inconsistency ``D_diff = D_diff^0 + sum_k D_diff^k`` (:func:`compose`), with one owner
   per pixel: where regions overlap the nearest surface wins, as a z-buffer would.

Poses name their direction: ``T_d_s`` maps source-camera points into the destination camera. An
object motion ``T_fw_d`` maps an object's points in the destination camera to where they were at the
source's time, still in destination-camera coordinates (the intermediate frame), so the source
camera sees them at ``T_s_d T_fw_d X_d``.

Departures from the paper's letter, each for a reason: the background mask is also multiplied by the
inverse warp's validity (pixels that leave the view or have no depth cannot be compared); an
instance's warped image is the intermediate view (not the masked one) sampled and then multiplied by
its re-binarised warped mask, which avoids darkened edges from bilinear mixing with the zeros outside
the mask; the paper's sums are taken with one owner per pixel (:func:`compose`): summed, two regions
on one pixel give about twice the image, and at the true geometry that alone was 16% of ``L_p``.
Pixels that no region reconstructs (holes: a mask's pixels that no warped instance reaches, pixels
leaving the view) are 0 in ``I_hat`` and ``M_hat``; the photometric error fills them from the target
before its SSIM (:func:`insta_dm.losses.photometric_error`), so no 3x3 window reads a hole.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from insta_dm.geometry import binarize_mask, forward_warp, inverse_warp, inverse_warp_at, inverse_warp_with_depth
from insta_dm.losses import depth_inconsistency
from insta_dm.settings import OBJECT_WARPS
from insta_dm.shapes import check_shape

__all__ = [
    "OBJECT_WARPS",
    "ForwardProjection",
    "Synthesis",
    "InstancePixels",
    "background_mask",
    "forward_project",
    "synthesize_background",
    "synthesize_instances",
    "compose",
]


def background_mask(masks_a: Tensor, masks_b: Tensor) -> Tensor:
    """``M^0 = (1 - U_k M_a^k) (1 - U_k M_b^k)``: pixels on no instance of either frame.

    Args:
        masks_a: ``[B, N, H, W]`` binary masks of one frame (``N`` may be 0).
        masks_b: ``[B, N, H, W]`` of the other frame.

    Returns:
        ``[B, 1, H, W]`` binary background mask.
    """
    dims = check_shape(masks_a, "B N H W", "masks_a")
    check_shape(masks_b, "B N H W", "masks_b", dims)
    if masks_a.shape[1] == 0:
        return masks_a.new_ones(masks_a.shape[0], 1, *masks_a.shape[2:])
    return (1 - masks_a.amax(1, keepdim=True)) * (1 - masks_b.amax(1, keepdim=True))


@dataclass(frozen=True)
class ForwardProjection:
    """The source seen from the destination camera after ego-motion only (no gradient).

    Attributes:
        image: ``[B, 3, H, W]``, 0 in holes.
        masks: ``[B, N, H, W]`` the source's instance masks, re-binarised.
        depth: ``[B, 1, H, W]`` destination-camera depth of the source's surfaces, 0 in holes.
        valid: ``[B, 1, H, W]`` 1 where a source point landed.
    """

    image: Tensor
    masks: Tensor
    depth: Tensor
    valid: Tensor


def forward_project(
    image: Tensor, masks: Tensor, depth: Tensor, T_d_s: Tensor, K: Tensor, *, upscale: int = 2
) -> ForwardProjection:
    """Forward-warp the source image and masks with the source depth (the paper's ``F_fw``).

    Run without gradient, as the official code does: the intermediate view is an input of
    Obj-PoseNet, and the instance terms train depth through the destination depth instead.

    Args:
        image: ``[B, 3, H, W]`` source image. masks: ``[B, N, H, W]`` its instance masks.
        depth: ``[B, 1, H, W]`` source depth.
        T_d_s: ``[B, 4, 4]`` source camera to destination camera (ego-motion).
        K: ``[B, 3, 3]`` intrinsics.
        upscale: the depth's pre-upsampling factor alpha (fewer holes).

    Returns:
        The :class:`ForwardProjection`.
    """
    with torch.no_grad():
        warped, warped_depth, valid = forward_warp(torch.cat([image, masks], 1), depth, T_d_s, K, upscale)
    return ForwardProjection(warped[:, :3], binarize_mask(warped[:, 3:]), warped_depth, valid)


@dataclass(frozen=True)
class Synthesis:
    """One region's (background or instances) contribution to the destination view.

    Attributes:
        image: ``[B, 3, H, W]`` (background) or ``[C, 3, H, W]`` (one row per instance), 0 outside ``mask``.
        mask: ``[B | C, 1, H, W]`` binary: where this region is reconstructed and valid.
        inconsistency: ``[B | C, 1, H, W]`` ``D_diff`` of the region, 0 outside ``mask``.
        depth: ``[B | C, 1, H, W]`` the depth of the surface each pixel was sampled from (the source
            side's depth, ``D_hat``), the z-buffer key where regions overlap (None: all equal).
    """

    image: Tensor
    mask: Tensor
    inconsistency: Tensor
    depth: Tensor | None = None


def synthesize_background(
    image: Tensor, depth: Tensor, dst_depth: Tensor, T_s_d: Tensor, K: Tensor, bg_mask: Tensor
) -> Synthesis:
    """``M^0 * F_iw(I_s, D_d, T_s_d, K)`` and its depth inconsistency ``D_diff^0``.

    Args:
        image: ``[B, 3, H, W]`` source image. depth: ``[B, 1, H, W]`` source depth.
        dst_depth: ``[B, 1, H, W]`` destination depth.
        T_s_d: ``[B, 4, 4]`` destination camera to source camera (ego-motion).
        K: ``[B, 3, 3]`` intrinsics.
        bg_mask: ``[B, 1, H, W]`` the pair's background mask (:func:`background_mask`).

    Returns:
        The background's :class:`Synthesis`.
    """
    warped, valid, computed = inverse_warp_with_depth(torch.cat([image, depth], 1), dst_depth, T_s_d, K)
    mask = bg_mask * valid
    sampled = warped[:, 3:]
    return Synthesis(warped[:, :3] * mask, mask, depth_inconsistency(sampled, computed) * mask, sampled.detach())


@dataclass(frozen=True)
class InstancePixels:
    """The instances' contribution to the destination views, kept at the pixels where it can be non-zero.

    Elsewhere an instance's warped image, mask and ``D_diff`` are 0 without gradient (its warped mask
    is), so only these pixels are computed: the work scales with the objects, not with the image.

    Attributes:
        view: ``[P]`` int64, the destination view (row of the background's batch) of each pixel.
        pixel: ``[P]`` int64, the pixel ``v W + u``. One view's pixel appears once per instance on it.
        image: ``[P, 3]`` the instance's colour, 0 where ``mask`` is 0.
        mask: ``[P]`` binary: whether the instance reconstructs the pixel.
        inconsistency: ``[P]`` ``D_diff`` of the instance, 0 where ``mask`` is 0.
        depth: ``[P]`` the depth of the surface sampled (``D_hat``), the z-buffer key (None: all equal).
    """

    view: Tensor
    pixel: Tensor
    image: Tensor
    mask: Tensor
    inconsistency: Tensor
    depth: Tensor | None = None

    @staticmethod
    def none(like: Tensor) -> InstancePixels:
        """No pixel (no instance), in ``like``'s dtype and on its device."""
        index = torch.zeros(0, dtype=torch.long, device=like.device)
        empty = like.new_zeros(0)
        return InstancePixels(index, index, like.new_zeros(0, 3), empty, empty, empty)


def synthesize_instances(
    *,
    source: Tensor,
    source_depth: Tensor,
    dst_depth: Tensor,
    K: Tensor,
    owner: Tensor,
    T_motion: Tensor,
    source_masks: Tensor | None = None,
    dst_masks: Tensor | None = None,
) -> InstancePixels:
    """Each instance inverse-warped into its destination view with its own motion.

    With ``source`` the forward-projected intermediate view, ``source_masks`` the instances' masks in
    it and ``T_motion = T_fw_d`` (an object's motion), this is the paper's
    ``F_iw(I^fw,k, D_d, P^k_{d->s}, K)``, kept where the warped mask (re-binarised) is 1; with
    ``source`` the source frame itself, ``T_motion = T_s_d T_fw_d`` and ``dst_masks`` the instances'
    masks in the destination, the ablation's inverse warping of objects, kept on those masks.

    Args:
        source: ``[B, 3, H, W]`` the image the instances of each view are sampled from.
        source_depth: ``[B, 1, H, W]`` its depth (for the geometric consistency).
        dst_depth: ``[B, 1, H, W]`` the destination depth.
        K: ``[B, 3, 3]`` intrinsics.
        owner: ``[C]`` int64, the view of each instance.
        T_motion: ``[C, 4, 4]`` destination camera to the source's camera, with the object's motion.
        source_masks: ``[C, 1, H, W]`` binary, each instance's mask in ``source`` (None: all of it).
        dst_masks: ``[C, 1, H, W]`` binary, where each instance may be in the destination (None: anywhere).

    Returns:
        The instances' :class:`InstancePixels`.
    """
    dims = check_shape(source, "B 3 H W", "source")
    check_shape(source_depth, "B 1 H W", "source_depth", dims)
    check_shape(dst_depth, "B 1 H W", "dst_depth", dims)
    check_shape(K, "B 3 3", "K", dims)
    dims = check_shape(T_motion, "C 4 4", "T_motion", dims)
    check_shape(owner, "C", "owner", dims)
    for name, masks in (("source_masks", source_masks), ("dst_masks", dst_masks)):
        if masks is not None:
            check_shape(masks, "C 1 H W", name, dims)
    C, (H, W) = len(owner), source.shape[-2:]
    keep = source.new_ones(C, 1, H, W, dtype=torch.bool)
    if source_masks is not None:
        with torch.no_grad():
            warped, _ = inverse_warp(source_masks, dst_depth[owner], T_motion, K[owner])
        keep &= warped >= 0.5  # re-binarised (0 where the warp is invalid)
    if dst_masks is not None:
        keep &= dst_masks > 0
    rows, pixels = keep.view(C, H * W).nonzero(as_tuple=True)
    stacked = torch.cat([source, source_depth], 1)
    warped, valid, computed = inverse_warp_at(
        stacked, dst_depth, T_motion, K[owner], view=owner, rows=rows, pixels=pixels
    )
    as_map = (warped[:, 3].view(1, 1, 1, -1), computed.view(1, 1, 1, -1))  # [P] as a [1, 1, 1, P] map
    inconsistency = depth_inconsistency(*as_map).view(-1) * valid
    return InstancePixels(owner[rows], pixels, warped[:, :3], valid, inconsistency, warped[:, 3].detach())


def _owners(background: Synthesis, instances: InstancePixels) -> tuple[Tensor, Tensor]:
    """Which candidate reconstructs each pixel: the nearest surface (smallest sampled depth) among the
    background and the instances that cover it; ties go to an instance before the background, and to
    the earlier instance. Returns ``(background_owns [B, 1, H, W], instance_owns [P])``, bool."""
    B, _, H, W = background.mask.shape
    n_bg, P = B * H * W, instances.mask.numel()
    inf = torch.finfo(torch.float32).max
    with torch.no_grad():
        bg_key = background.depth if background.depth is not None else torch.zeros_like(background.mask)
        inst_key = instances.depth if instances.depth is not None else torch.zeros_like(instances.mask)
        bg_key = torch.where(background.mask.reshape(-1) > 0, bg_key.reshape(-1).float(), inf)
        inst_key = torch.where(instances.mask > 0, inst_key.float(), inf)
        where = instances.view * (H * W) + instances.pixel  # [P] flat pixel of each instance point
        nearest = bg_key.scatter_reduce(0, where, inst_key, reduce="amin", include_self=True)
        # Candidate ids: instance points 0..P-1, then the background's pixels; the smallest id wins a tie.
        ids = torch.arange(P + n_bg, device=where.device)
        inst_wins = (inst_key == nearest[where]) & (instances.mask > 0)
        bg_wins = (bg_key == nearest) & (background.mask.reshape(-1) > 0)
        winner = torch.where(bg_wins, ids[P:], P + n_bg)
        winner = winner.scatter_reduce(0, where, torch.where(inst_wins, ids[:P], P + n_bg), reduce="amin")
        inst_owns = winner[where] == ids[:P]
        bg_owns = winner == ids[P:]
    return bg_owns.view(B, 1, H, W), inst_owns


def compose(background: Synthesis, instances: InstancePixels) -> Synthesis:
    """The full destination view: the background and every instance, one owner per pixel.

    Where several regions reconstruct a pixel (two warped instances, an instance spilling onto the
    background) the nearest surface wins, as a z-buffer would: the smallest depth each region
    sampled from its source (``Synthesis.depth``, ``InstancePixels.depth``; no gradient goes through
    the choice). Pixels that no region covers stay 0 with mask 0 (holes).

    Args:
        background: ``[B, ...]`` the background's synthesis.
        instances: the instances' pixels (there may be none).

    Returns:
        ``[B, ...]``: ``I_hat``, ``M_hat`` (binary) and ``D_diff``, each pixel from its owner alone;
        ``depth`` the owner's sampled depth (0 in holes).
    """
    B, _, H, W = background.image.shape
    bg_owns, inst_owns = _owners(background, instances)
    keep = inst_owns.to(instances.image.dtype)
    view, pixel = instances.view, instances.pixel
    channel = torch.arange(3, device=view.device)
    bg_weight = bg_owns.to(background.image.dtype)
    image = (background.image * bg_weight).reshape(B, 3, H * W)
    image = image.index_put((view[:, None], channel, pixel[:, None]), instances.image * keep[:, None], accumulate=True)
    bg_depth = background.depth if background.depth is not None else torch.zeros_like(background.mask)
    inst_depth = instances.depth if instances.depth is not None else torch.zeros_like(instances.mask)
    mask, inconsistency, depth = (
        (region * bg_weight).reshape(B, H * W).index_put((view, pixel), values * keep, accumulate=True).view(B, 1, H, W)
        for region, values in (
            (background.mask, instances.mask),
            (background.inconsistency, instances.inconsistency),
            (bg_depth.detach(), inst_depth.detach()),
        )
    )
    return Synthesis(image.view(B, 3, H, W), mask, inconsistency, depth)
