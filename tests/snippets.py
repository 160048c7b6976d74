"""Hand-built inputs for the objective's tests: training batches of random frames with rectangular
instances, and rigid motions."""

from __future__ import annotations

import math

import torch

from insta_dm.geometry import pose_vec_to_mat


def yaw_about(point: torch.Tensor, degrees: float) -> torch.Tensor:
    """``[1, 4, 4]`` float64 a yaw about ``point`` ``[3]`` (camera coordinates): ``X -> R (X - c) + c``."""
    R = pose_vec_to_mat(torch.tensor([[0, 0, 0, 0, math.radians(degrees), 0]], dtype=torch.float64))[0, :3, :3]
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3], T[:3, 3] = R, point.to(torch.float64) - R @ point.to(torch.float64)
    return T[None]


def snippet_batch(
    h: int, w: int, boxes: list[tuple[int, int, int, int]], *, seed: int = 0, focal: float = 60.0
) -> dict[str, torch.Tensor]:
    """One snippet (a target and its two neighbours, uniform noise from ``seed``) of ``h x w``.

    Args:
        boxes: ``(y0, y1, x0, x1)`` of each instance, one mask slot each, at the same place in every
            frame and in both pairs.
        focal: ``f_x = f_y`` in pixels; the principal point is the image's centre.

    Returns:
        The batch :meth:`insta_dm.model.InstaDM.forward` takes: ``tgt [1, 3, h, w]``, ``refs [1, 2,
        3, h, w]``, ``K [1, 3, 3]``, ``tgt_masks``/``ref_masks [1, 2, N, h, w]``.
    """
    g = torch.Generator().manual_seed(seed)
    tgt = torch.rand(1, 3, h, w, generator=g)
    refs = torch.rand(1, 2, 3, h, w, generator=g)
    masks = torch.zeros(1, 2, len(boxes), h, w)
    for k, (y0, y1, x0, x1) in enumerate(boxes):
        masks[:, :, k, y0:y1, x0:x1] = 1
    K = torch.tensor([[[focal, 0, (w - 1) / 2], [0, focal, (h - 1) / 2], [0, 0, 1]]])
    return {"tgt": tgt, "refs": refs, "K": K, "tgt_masks": masks, "ref_masks": masks.clone()}
