"""The Insta-DM objective: DepthNet, Ego-PoseNet and Obj-PoseNet on a snippet, and the paper's loss.

:class:`InstaDM` holds the three networks and the learnable height prior ``p_h``; its ``forward``
runs one training step's worth of computation on a batch of snippets (a target frame and its two
neighbours, see :class:`insta_dm.data.VISDataset`) and returns the weighted loss with every term.
Both directions of both pairs are used (target from each neighbour and each neighbour from the
target), batched as four directed views so every network runs once per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from insta_dm.geometry import compose_poses, inverse_warp, invert_pose, pose_vec_to_mat
from insta_dm.losses import (
    edge_aware_smoothness,
    fitted_height_prior,
    height_prior_loss,
    masked_mean,
    moved_source_centroid,
    object_displacement,
    photometric_error,
    stillness_loss,
    translation_prior,
    translation_prior_loss,
)
from insta_dm.settings import BALANCES, TERMS, LossWeights, ObjectiveConfig
from insta_dm.shapes import check_shape
from insta_dm.synthesis import (
    ForwardProjection,
    InstancePixels,
    Synthesis,
    background_mask,
    compose,
    forward_project,
    synthesize_background,
    synthesize_instances,
)

__all__ = ["LossWeights", "ObjectiveConfig", "StepOutput", "InstaDM", "TERMS", "BALANCES"]


@dataclass
class StepOutput:
    """What one step computed.

    Attributes:
        loss: ``[]`` the weighted total.
        terms: each unweighted term (:data:`TERMS`) and diagnostics (``valid_fraction``,
            ``instances``, ``height_prior``), all ``[]`` tensors, detached.
        visuals: tensors for logging, detached: ``depth [B, 1, H, W]`` of the targets,
            ``synthesized [B, 3, H, W]`` and ``valid [B, 1, H, W]`` of the target from its previous
            frame, ``masks [B, N, H, W]`` of the target (pair 0).
    """

    loss: Tensor
    terms: dict[str, Tensor]
    visuals: dict[str, Tensor]


def _views(batch: dict[str, Tensor], instances: bool) -> dict[str, Tensor]:
    """The four directed views of a batch: ``(s, d) = (ref0, tgt), (tgt, ref0), (ref1, tgt), (tgt, ref1)``.

    Returns ``src``/``dst`` images, masks and frame indices (0 = target, 1, 2 = the references),
    and ``K``, each with ``4B`` rows (view-major).
    """
    tgt, refs, K = batch["tgt"], batch["refs"], batch["K"]
    dims = check_shape(tgt, "B 3 H W", "tgt")
    check_shape(refs, "B 2 3 H W", "refs", dims)
    check_shape(K, "B 3 3", "K", dims)
    tgt_masks, ref_masks = batch["tgt_masks"], batch["ref_masks"]
    dims = check_shape(tgt_masks, "B 2 N H W", "tgt_masks", dims)
    check_shape(ref_masks, "B 2 N H W", "ref_masks", dims)
    if not instances:
        tgt_masks, ref_masks = tgt_masks[:, :, :0], ref_masks[:, :, :0]
    src, dst, src_masks, dst_masks, src_frame, dst_frame = [], [], [], [], [], []
    for j in range(2):
        for s, d, ms, md, fs, fd in (
            (refs[:, j], tgt, ref_masks[:, j], tgt_masks[:, j], j + 1, 0),
            (tgt, refs[:, j], tgt_masks[:, j], ref_masks[:, j], 0, j + 1),
        ):
            src.append(s)
            dst.append(d)
            src_masks.append(ms)
            dst_masks.append(md)
            src_frame.append(fs)
            dst_frame.append(fd)
    B = tgt.shape[0]
    frames = torch.arange(B, device=tgt.device)
    return {
        "src": torch.cat(src),
        "dst": torch.cat(dst),
        "src_masks": torch.cat(src_masks),
        "dst_masks": torch.cat(dst_masks),
        # row of each view's frame in the [3B] depth batch (target, ref0, ref1 blocks)
        "src_index": torch.cat([frames + f * B for f in src_frame]),
        "dst_index": torch.cat([frames + f * B for f in dst_frame]),
        "K": K.repeat(4, 1, 1),
    }


@dataclass
class _ObjectMotions:
    """The instances Obj-PoseNet moved: ``owner [C]`` (view), ``slot [C]`` (mask slot) and ``T_d_fw
    [C, 4, 4]``, each instance's motion from its ego-compensated view to the destination."""

    owner: Tensor
    slot: Tensor
    T_d_fw: Tensor

    @staticmethod
    def none(like: Tensor) -> _ObjectMotions:
        empty = torch.zeros(0, dtype=torch.long, device=like.device)
        return _ObjectMotions(empty, empty, like.new_zeros(0, 4, 4))


@dataclass
class _Scored:
    """One scale's unweighted ``terms`` (:data:`TERMS`), its composed ``view``, the loss ``mask``
    ``[V, 1, H, W]``, the object ``motions`` and the ``height_prior`` ``p_h`` it used."""

    terms: dict[str, Tensor]
    view: Synthesis
    mask: Tensor
    motions: _ObjectMotions
    height_prior: Tensor


class InstaDM(nn.Module):
    """DepthNet, Ego-PoseNet, Obj-PoseNet and the height prior ``p_h``, with the paper's loss.

    Args:
        depth_net: maps ``[B, 3, H, W]`` images in [0, 1] to disparity; must have
            ``depth(image) -> [B, 1, H, W]`` (positive depth), and for ``config.scales`` > 1 as many
            ``scales`` and ``depths(image)``, one such map a scale (:class:`insta_dm.models.DepthNet`).
        ego_pose_net: ``(first, second) -> [B, 6]``, the 6-vector of ``T_second_first``.
        obj_pose_net: the same interface, for objects (separate weights).
        config: how the loss is computed.
    """

    def __init__(self, depth_net: nn.Module, ego_pose_net: nn.Module, obj_pose_net: nn.Module, config: ObjectiveConfig):
        super().__init__()
        for name, net in (("depth_net", depth_net), ("ego_pose_net", ego_pose_net), ("obj_pose_net", obj_pose_net)):
            if not isinstance(net, nn.Module):
                raise TypeError(f"{name}: expected an nn.Module, got {type(net).__name__}")
        if not callable(getattr(depth_net, "depth", None)):
            raise TypeError("depth_net: expected a module with a depth(image) method")
        if config.scales > 1 and getattr(depth_net, "scales", 1) != config.scales:
            raise ValueError(
                f"depth_net: the objective scores {config.scales} scales but the network has "
                f"{getattr(depth_net, 'scales', 1)} (build it with scales={config.scales})"
            )
        self.depth_net = depth_net
        self.ego_pose_net = ego_pose_net
        self.obj_pose_net = obj_pose_net
        self.height_prior = nn.Parameter(torch.tensor(float(config.height_prior)))
        self.config = config

    def forward(self, batch: dict[str, Tensor], *, autocast: bool = False) -> StepOutput:
        """The loss of a batch of snippets.

        Args:
            batch: ``tgt [B, 3, H, W]``, ``refs [B, 2, 3, H, W]`` (frames t-1, t+1), ``K [B, 3, 3]``,
                ``tgt_masks``/``ref_masks [B, 2, N, H, W]`` (pair j's matched instances in the target
                and in ``refs[:, j]``, same slots, zero-padded).
            autocast: run the networks under CUDA autocast (mixed precision); geometry and losses
                stay in float32.

        Returns:
            The :class:`StepOutput`.
        """
        cfg = self.config
        v = _views(batch, cfg.instances)
        B = batch["tgt"].shape[0]
        with torch.autocast("cuda", enabled=autocast):
            frames = torch.cat([batch["tgt"], batch["refs"][:, 0], batch["refs"][:, 1]])
            depths = self._depths(frames)  # each [3B, 1, H, W]
            bg = background_mask(v["src_masks"], v["dst_masks"])
            # One Ego-PoseNet call per directed view gives both of the paper's P_{s->d} and P_{d->s}: the
            # motion and its exact inverse, so the forward and the inverse warps of a view agree.
            T_d_s = pose_vec_to_mat(self.ego_pose_net(v["src"] * bg, v["dst"] * bg).float())
        T_s_d = invert_pose(T_d_s)

        # Every scale is scored with the motions the finest scale's Obj-PoseNet call gave.
        motions: _ObjectMotions | None = None
        per_scale = []
        for depth in depths:
            scored = self._score(v, frames, depth, bg, T_d_s, T_s_d, motions, autocast)
            motions = scored.motions if motions is None else motions
            per_scale.append(scored)
        terms = {name: sum(s.terms[name] for s in per_scale) / len(per_scale) for name in TERMS}
        loss = sum(getattr(cfg.weights, name) * terms[name] for name in TERMS)
        finest = per_scale[0]
        diagnostics = {
            "valid_fraction": finest.mask.mean(),
            "instances": torch.as_tensor(float(finest.motions.owner.numel()) / (4 * B)),
            "height_prior": finest.height_prior,
        }
        visuals = {
            "depth": depths[0][:B],
            "synthesized": finest.view.image[:B],
            "valid": finest.mask[:B],
            "masks": batch["tgt_masks"][:, 0],
        }
        return StepOutput(
            loss=loss,
            terms={k: t.detach() for k, t in {**terms, **diagnostics}.items()},
            visuals={k: t.detach() for k, t in visuals.items()},
        )

    def _depths(self, frames: Tensor) -> list[Tensor]:
        """``[3B, 1, H, W]`` float32 depth of the frames at each scale the loss uses, finest first."""
        if self.config.scales == 1:
            return [self.depth_net.depth(frames).float()]
        return [d.float() for d in self.depth_net.depths(frames)]

    def _score(
        self,
        v: dict[str, Tensor],
        frames: Tensor,
        depth: Tensor,
        bg: Tensor,
        T_d_s: Tensor,
        T_s_d: Tensor,
        motions: _ObjectMotions | None,
        autocast: bool,
    ) -> _Scored:
        """The unweighted terms at one scale: the views synthesised with ``depth [3B, 1, H, W]`` and
        the ego-motions, and the object motions given (or estimated here when ``motions`` is None)."""
        cfg = self.config
        src_depth, dst_depth = depth[v["src_index"]], depth[v["dst_index"]]
        need_fw = cfg.forward_mask or (cfg.instances and cfg.object_warp == "forward")
        fw = forward_project(v["src"], v["src_masks"], src_depth, T_d_s, v["K"], upscale=cfg.upscale) if need_fw else None

        background = synthesize_background(v["src"], src_depth, dst_depth, T_s_d, v["K"], bg)
        instances, motions, priors = self._instances(v, src_depth, dst_depth, T_d_s, T_s_d, fw, motions, autocast)
        view = compose(background, instances)
        mask = self._loss_mask(view, v, fw)

        authors = cfg.balance == "authors"
        if authors:  # the released code scores images normalised to [-1, 1], its L1 clamped to 1
            error = photometric_error(
                2 * v["dst"] - 1, 2 * view.image - 1, gamma=cfg.gamma, valid=view.mask, halve_ssim=True, max_l1=1.0
            )
        else:
            error = photometric_error(v["dst"], view.image, gamma=cfg.gamma, valid=view.mask)
        if cfg.min_reprojection:
            mask = better_source(error, mask)
        weight = (1 - view.inconsistency) * mask
        reduce = _sum_of_view_means if authors else masked_mean
        smoothness = edge_aware_smoothness(depth, 2 * frames - 1 if authors else frames, squared=not authors)
        terms = {
            "photometric": reduce(error, weight, mask),
            "geometric": reduce(view.inconsistency, mask),
            # The authors sum the three frames' means: the frames are equal blocks of the batch.
            "smoothness": 3 * smoothness if authors else smoothness,
            **priors,
            "height": depth.new_zeros(()),
        }
        height = self.height_prior
        if cfg.instances and v["dst_masks"].shape[1]:
            fy = v["K"][:, 1, 1]
            if cfg.object_height == "fitted":
                height = fitted_height_prior(dst_depth, v["dst_masks"], fy)
            if height is not None:
                terms["height"] = height_prior_loss(dst_depth, v["dst_masks"], fy, height)
        return _Scored(terms, view, mask, motions, self.height_prior if height is None else height)

    def _loss_mask(self, view: Synthesis, v: dict[str, Tensor], fw: ForwardProjection | None) -> Tensor:
        """``[V, 1, H, W]`` the pixels the photometric and geometric terms count: the composed view's
        valid mask, times the authors' auto-mask and forward-warp validity where they are on."""
        mask = view.mask
        with torch.no_grad():
            if self.config.auto_mask:
                warped = (v["dst"] - view.image).abs().mean(1, keepdim=True)
                identity = (v["dst"] - v["src"]).abs().mean(1, keepdim=True)
                mask = mask * (warped < identity).to(mask.dtype)
            if self.config.forward_mask and fw is not None:
                mask = mask * fw.valid.to(mask.dtype)
        return mask

    def _instances(
        self,
        v: dict[str, Tensor],
        src_depth: Tensor,
        dst_depth: Tensor,
        T_d_s: Tensor,
        T_s_d: Tensor,
        fw: ForwardProjection | None,
        motions: _ObjectMotions | None,
        autocast: bool,
    ) -> tuple[InstancePixels, _ObjectMotions, dict[str, Tensor]]:
        """The instances' synthesis and the motion priors, with Obj-PoseNet run on every instance
        present in a view unless ``motions`` (another scale's) are given.

        Returns ``(instances, motions, {"translation": L_t [], "stillness": L_m []})``.
        """
        cfg = self.config
        n_views, N = v["dst_masks"].shape[:2]
        no_priors = dict.fromkeys(("translation", "stillness"), src_depth.new_zeros(()))
        if not cfg.instances or N == 0:
            return InstancePixels.none(src_depth), _ObjectMotions.none(src_depth), no_priors
        K = v["K"]
        if motions is None:
            motions = self._object_motions(v, dst_depth, T_s_d, fw, autocast)
        owner, slot = motions.owner, motions.slot
        if owner.numel() == 0:
            return InstancePixels.none(src_depth), motions, no_priors
        if cfg.object_warp == "forward":
            # The paper: the intermediate view (the source forward-projected by ego-motion) is
            # inverse-warped with the destination depth and the object's motion.
            assert fw is not None
            instances = synthesize_instances(
                source=fw.image,
                source_depth=fw.depth,
                dst_depth=dst_depth,
                K=K,
                owner=owner,
                T_motion=invert_pose(motions.T_d_fw),
                source_masks=fw.masks[owner, slot, None],
                dst_masks=v["dst_masks"][owner, slot, None] if cfg.instance_region == "destination" else None,
            )
        else:
            # The ablation's inverse warping: the object sampled from the source with both motions
            # chained, where the destination's mask says (not where a warp puts it).
            instances = synthesize_instances(
                source=v["src"],
                source_depth=src_depth,
                dst_depth=dst_depth,
                K=K,
                owner=owner,
                T_motion=compose_poses(T_s_d[owner], invert_pose(motions.T_d_fw)),
                # Only where the object's motion lands on the object in the source: the rest of its
                # destination mask (what the source did not see of it) is a hole, not another surface.
                source_masks=v["src_masks"][owner, slot, None],
                dst_masks=v["dst_masks"][owner, slot, None],
            )

        # Per view and slot (cheap reductions), then the present instances.
        prior, known = translation_prior(dst_depth, v["dst_masks"], src_depth, v["src_masks"], T_d_s, K)
        # The prior is a displacement of the object's points, so L_t compares it with the displacement
        # the predicted motion gives them (their centroid at the source's time, moved), not with the
        # pose's translation column, which a rotation about a point ahead makes large for no motion.
        centroid, seen = moved_source_centroid(src_depth, v["src_masks"], T_d_s, K)
        centroid, seen = centroid[owner, slot], seen[owner, slot]
        displacement = object_displacement(motions.T_d_fw, centroid)
        # Both priors: summed over the instances of a view, averaged over views.
        priors = {
            "translation": translation_prior_loss(displacement, prior[owner, slot], known[owner, slot]),
            "stillness": stillness_loss(displacement, centroid, seen),
        }
        return instances, motions, {name: p.sum() / n_views for name, p in priors.items()}

    def _object_motions(
        self, v: dict[str, Tensor], dst_depth: Tensor, T_s_d: Tensor, fw: ForwardProjection | None, autocast: bool
    ) -> _ObjectMotions:
        """Obj-PoseNet on every instance present in both frames of a view: its ``T_d_fw``, from the
        instance seen after ego-motion (forward-projected, the paper's ``"forward"``; or the source
        inverse-warped by ego-motion onto the destination's mask, ``"inverse"``) to the
        destination's instance. As for the ego-motion, the inverse is the other direction's motion."""
        in_dst = v["dst_masks"].amax((2, 3)) > 0  # [V, N]
        if self.config.object_warp == "forward":
            assert fw is not None
            owner, slot = (in_dst & (fw.masks.amax((2, 3)) > 0)).nonzero(as_tuple=True)
            moved = fw.image[owner] * fw.masks[owner, slot, None]
        else:
            owner, slot = (in_dst & (v["src_masks"].amax((2, 3)) > 0)).nonzero(as_tuple=True)
            moved = inverse_warp(v["src"][owner], dst_depth[owner], T_s_d[owner], v["K"][owner])[0]
            moved = moved * v["dst_masks"][owner, slot, None]
        if owner.numel() == 0:
            return _ObjectMotions(owner, slot, moved.new_zeros(0, 4, 4))
        target = v["dst"][owner] * v["dst_masks"][owner, slot, None]
        with torch.autocast("cuda", enabled=autocast):
            return _ObjectMotions(owner, slot, pose_vec_to_mat(self.obj_pose_net(moved, target).float()))


def better_source(error: Tensor, mask: Tensor) -> Tensor:
    """monodepth2's minimum reprojection as a mask: each target pixel kept in the one view (from the
    previous or from the next frame) whose photometric error there is smaller.

    Args:
        error: ``[V, 1, H, W]`` per-pixel photometric error of the four directed views (blocks of
            ``V / 4`` rows in :func:`_views`' order: previous -> target, target -> previous,
            next -> target, target -> next).
        mask: ``[V, 1, H, W]`` the pixels each view counts.

    Returns:
        ``[V, 1, H, W]`` the mask with each target pixel left in at most one of its two views (where
        only one counts it, that one); the views into the neighbours unchanged.
    """
    dims = check_shape(error, "V 1 H W", "error")
    check_shape(mask, "V 1 H W", "mask", dims)
    if dims["V"] % 4:
        raise ValueError(f"error: expected four directed views a snippet (V a multiple of 4), got V = {dims['V']}")
    with torch.no_grad():
        ranked = error.masked_fill(mask <= 0, float("inf")).chunk(4)
        prev_better = ranked[0] <= ranked[2]  # a pixel neither counts stays out of both
        from_prev, into_prev, from_next, into_next = mask.chunk(4)
        return torch.cat([from_prev * prev_better, into_prev, from_next * ~prev_better, into_next])


def _sum_of_view_means(value: Tensor, weight: Tensor, normalizer: Tensor | None = None) -> Tensor:
    """The authors' reduction: the masked mean of each of the four directed views (blocks of ``V / 4``
    rows, see :func:`_views`), summed."""
    normalizer = weight if normalizer is None else normalizer
    return sum(
        masked_mean(a, b, c) for a, b, c in zip(value.chunk(4), weight.chunk(4), normalizer.chunk(4))
    )
