"""Forward-backward flow consistency: which pixels of a frame are visible in the next.

With ``f`` the flow from frame 1 to frame 2 and ``b`` the flow back, ``b_w(x) = b(x + f(x))`` is
the backward flow sampled where ``x`` lands. For a pixel seen in both frames ``f + b_w ~ 0``.

Two rules:

- ``instadm`` (default, what the official Insta-DM loader uses to mask the IoU):
  non-occluded where ``|f + b_w| < max(0.05 |f|, 3 px)``. Its 3-px floor tolerates the errors of
  a fast CPU flow such as DIS on small motions.
- ``unflow`` (Meister et al., AAAI 2018): occluded where
  ``|f + b_w|^2 > alpha1 (|f|^2 + |b_w|^2) + alpha2`` with alpha1 = 0.01, alpha2 = 0.5.
  (UnFlow's released code uses the unwarped ``b`` in the magnitude term; we follow the paper.)

Pixels whose ``x + f(x)`` leaves the image are occluded under both rules.
"""

from __future__ import annotations

import numpy as np

from vis_annotate.flow.methods import flow_targets, sample_at

__all__ = ["OCCLUSION_RULES", "non_occluded"]

#: The version of this stage's code, part of every sequence's digest: bump it by hand when a change
#: makes the stage's output differ, so that sequences made before are annotated again on resume.
CODE_VERSION = 1

OCCLUSION_RULES = ("instadm", "unflow")


def non_occluded(
    flow: np.ndarray,
    flow_back: np.ndarray,
    rule: str = "instadm",
    *,
    alpha1: float = 0.01,
    alpha2: float = 0.5,
) -> np.ndarray:
    """Mask of the first frame's pixels that are consistently visible in the second.

    Args:
        flow: ``[H, W, 2]`` flow from frame 1 to frame 2 (pixels).
        flow_back: ``[H, W, 2]`` flow from frame 2 to frame 1.
        rule: ``instadm`` or ``unflow``.
        alpha1, alpha2: UnFlow's constants (``unflow`` rule only).

    Returns:
        ``[H, W]`` bool, True where the pixel is not occluded. Swap the arguments to get the mask
        of frame 2.
    """
    if rule not in OCCLUSION_RULES:
        raise ValueError(f"unknown occlusion rule {rule!r}: expected one of {OCCLUSION_RULES}")
    if flow.shape != flow_back.shape or flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"expected two [H, W, 2] flows, got {flow.shape} and {flow_back.shape}")
    h, w = flow.shape[:2]
    xs, ys = flow_targets(flow)  # where each pixel lands: the remap's positions and the inside test's
    b_w = sample_at(flow_back, xs, ys)
    inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    f_sq = _squared_norm(flow)
    if rule == "instadm":
        # |f + b_w| < max(0.05 |f|, 3)  <=>  |f + b_w|^2 < max(0.0025 |f|^2, 9)
        diff_sq = _squared_norm(np.add(flow, b_w, out=b_w))  # in b_w's memory: not needed after
        consistent = diff_sq < np.maximum(0.0025 * f_sq, 9.0)
    else:
        diff_sq = _squared_norm(flow + b_w)
        consistent = diff_sq <= alpha1 * (f_sq + b_w[..., 0] ** 2 + b_w[..., 1] ** 2) + alpha2
    return consistent & inside


def _squared_norm(v: np.ndarray) -> np.ndarray:
    """``v[..., 0] ** 2 + v[..., 1] ** 2`` of ``[H, W, 2]`` float32, one temporary fewer."""
    out = np.square(v[..., 0])
    out += np.square(v[..., 1])
    return out
