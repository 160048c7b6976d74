"""What a training run is made of that needs no torch: the loss terms, the objective's settings and
the choices the command line offers (DepthNet architectures, object warps, balances).

Kept apart from :mod:`insta_dm.model` so that ``insta-dm --help`` and the configuration
(:mod:`insta_dm.config`) load without torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = [
    "ARCHS",
    "BALANCES",
    "INSTANCE_REGIONS",
    "MAX_SCALES",
    "OBJECT_HEIGHTS",
    "OBJECT_WARPS",
    "TERMS",
    "LossWeights",
    "ObjectiveConfig",
]

#: DepthNet architectures (:func:`insta_dm.models.build_depth_net`).
ARCHS = ("resnet18", "dispresnet")

#: How object regions are synthesised: the paper's forward projection, or inverse warping.
OBJECT_WARPS = ("forward", "inverse")

#: Where a forward-projected object reconstructs its destination view (:class:`ObjectiveConfig`).
INSTANCE_REGIONS = ("destination", "warped")

#: Where the height prior ``p_h`` of ``L_h`` comes from (:class:`ObjectiveConfig`).
OBJECT_HEIGHTS = ("fitted", "learned")

#: Most scales the loss can be computed at (DepthNet's disparity heads at strides 1 to 8).
MAX_SCALES = 4

#: The loss terms, in the order the paper lists them, then ``L_m`` (not the paper's).
TERMS = ("photometric", "geometric", "smoothness", "translation", "height", "stillness")

#: How the terms are reduced (:class:`ObjectiveConfig`): as the paper writes them, or as the
#: authors' released code (on which the paper's loss weights were tuned) computes them.
BALANCES = ("paper", "authors")


@dataclass(frozen=True)
class LossWeights:
    """``lambda_p, lambda_g, lambda_s, lambda_t, lambda_h``: the paper's 2.0 / 1.0 / 0.1 / 0.1 / 0.02;
    ``lambda_m`` of the stillness prior ``L_m`` (:func:`insta_dm.losses.stillness_loss`), not the
    paper's (its 0 is the paper's objective): 1.0, chosen by the ablation (docs/BENCHMARKS.md), where
    without it two training seeds of three let the objects' motions take the parked cars' parallax
    and trained a flat background."""

    photometric: float = 2.0
    geometric: float = 1.0
    smoothness: float = 0.1
    translation: float = 0.1
    height: float = 0.02
    stillness: float = 1.0

    def __post_init__(self) -> None:
        for name in TERMS:
            if not getattr(self, name) >= 0:
                raise ValueError(f"loss weight {name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class ObjectiveConfig:
    """How the loss is computed.

    Attributes:
        weights: the loss weights.
        instances: use the instance masks (False: the whole image is background, the ablation's
            baseline; Obj-PoseNet and the object terms are then unused).
        object_warp: ``"forward"`` (the paper: objects inverse-warped from the ego-motion
            forward-projected view) or ``"inverse"`` (objects inverse-warped from the source with ego
            and object motion chained: the ablation's "inverse" row).
        instance_region: where an object forward-projected (``object_warp="forward"``)
            reconstructs the destination: ``"warped"`` (default, the paper's letter), wherever its
            mask in the intermediate view, warped by the destination depth and its motion, lands
            (re-binarised); ``"destination"``, there and on its own mask in the destination only
            (the authors' code applies an object's motion on its target mask alone). With
            ``"warped"`` the background beside an object, moved by the object's motion, can land
            on the object's intermediate view, and the object claims it: at the true depth and
            motions of a rendered scene that was 44% of ``L_p``. Trained, ``"warped"`` was still
            the better on every seed of the ablation (docs/BENCHMARKS.md): what an object claims
            outside its mask is also what tells a wrong depth or motion of it from the right one.
            Inverse-warped objects are always kept on their destination mask.
        upscale: forward projection's depth pre-upsampling factor alpha.
        gamma: SSIM share of the photometric error.
        height_prior: initial ``p_h`` in the network's depth unit (0.02, the official code's), for
            ``object_height="learned"``.
        object_height: where ``L_h``'s one object height ``p_h`` comes from. ``"fitted"``
            (default, chosen by the ablation: docs/BENCHMARKS.md): each step's best fit to the
            depths (:func:`insta_dm.losses.fitted_height_prior`, no gradient), so that ``L_h`` asks
            the instances to agree on one height whatever the depth's scale; ``"learned"``: the
            paper's learnable parameter (from ``height_prior``, at a tenth of the learning rate).
            From scratch the depth's scale settles where the first steps put it, and there the
            height that fits the objects was 0.002-0.005 while a learned ``p_h`` stayed near its
            0.02: ``L_h`` pulled every object towards 5-10x its depth.
        balance: ``"paper"`` (default, chosen by the ablation: docs/BENCHMARKS.md) or ``"authors"``.
            ``"paper"``: ``L_p`` and ``L_g`` the masked means over the four directed views,
            ``1 - SSIM``, squared smoothness (the paper's text); ``"authors"``: the released code's
            reduction, ``L_p`` and ``L_g`` the sums of the four directed views' means,
            ``(1 - SSIM) / 2`` and the L1 clamped to 1, on images normalised to [-1, 1] as the
            released code feeds them, and L1 smoothness (its edges from those images) summed over
            the three frames (``L_t``, ``L_h`` and ``L_m`` are the same in both). Both smooth the
            depth divided by its mean over the image (the authors' practice, not in the paper's
            equation: without it, shrinking the depth alone lowers the term).
        auto_mask: the authors' auto-mask (their ``--with-auto-mask``): a pixel counts only where
            the synthesised view matches the target better (mean L1) than the unwarped source does,
            which drops what moves with the camera and textureless regions. Off by default: from
            scratch, with it the baseline stayed at a near-still camera on one training seed in
            three whatever else was changed, and without it on none (every run of the ablation's
            three-seed table left it); where training does take off it is much better on cars that move with the
            camera (docs/BENCHMARKS.md, the ablation).
        forward_mask: the authors' forward-warp validity mask: a pixel counts only where the
            source, forward-projected by ego-motion, reaches it (drops disocclusions and pixels
            entering the view).
        min_reprojection: monodepth2's per-pixel minimum over the target's two sources: a target
            pixel counts, in ``L_p`` and ``L_g``, only in the view from the neighbour that
            reconstructs it better (photometric error), so what one neighbour does not see (an
            occlusion, the view's edge) is taken from the other; the neighbours' own views (from
            the target) are kept whole. Neither the paper nor the authors' code does this.
        scales: how many of DepthNet's scales the loss is computed at: 1 (the paper and the
            authors' code) or up to 4, monodepth2's multi-scale training: the disparities at strides
            2, 4 and 8, each upsampled to the input's size, are scored like the finest one with the
            same motions, and every term is the mean over scales. ResNet-18 DepthNet only.
    """

    weights: LossWeights = field(default_factory=LossWeights)
    instances: bool = True
    object_warp: str = "forward"
    instance_region: str = "warped"
    upscale: int = 2
    gamma: float = 0.85
    height_prior: float = 0.02
    object_height: str = "fitted"
    balance: str = "paper"
    auto_mask: bool = False
    forward_mask: bool = True
    min_reprojection: bool = False
    scales: int = 1

    def __post_init__(self) -> None:
        if self.object_warp not in OBJECT_WARPS:
            raise ValueError(f"object_warp: expected one of {OBJECT_WARPS}, got {self.object_warp!r}")
        if self.instance_region not in INSTANCE_REGIONS:
            raise ValueError(f"instance_region: expected one of {INSTANCE_REGIONS}, got {self.instance_region!r}")
        if self.object_height not in OBJECT_HEIGHTS:
            raise ValueError(f"object_height: expected one of {OBJECT_HEIGHTS}, got {self.object_height!r}")
        if self.balance not in BALANCES:
            raise ValueError(f"objective: expected one of {BALANCES}, got {self.balance!r}")
        if not (isinstance(self.scales, int) and 1 <= self.scales <= MAX_SCALES):
            raise ValueError(f"scales: expected an integer from 1 to {MAX_SCALES}, got {self.scales!r}")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"gamma: expected a value in [0, 1], got {self.gamma}")
