"""Depth as people look at it: colour-mapped disparity, and the trainer's sample panels."""

from __future__ import annotations

import cv2
import numpy as np
import torch

__all__ = ["colorize_disparity", "disparity_scale", "with_depth_bar", "sample_panels"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def disparity_scale(depth: np.ndarray) -> float:
    """The disparity drawn brightest: the 95th percentile of ``1 / depth``."""
    return max(float(np.percentile(1.0 / np.maximum(depth, 1e-6), 95)), 1e-6)


def colorize_disparity(depth: np.ndarray) -> np.ndarray:
    """``[H, W]`` depth -> ``[H, W, 3]`` uint8 RGB: disparity normalised by its 95th percentile, magma
    (near is bright), as the depth papers show it."""
    disparity = 1.0 / np.maximum(depth, 1e-6)
    grey = (np.clip(disparity / disparity_scale(depth), 0, 1) * 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_MAGMA), cv2.COLOR_BGR2RGB)


def with_depth_bar(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """``rgb`` (:func:`colorize_disparity` of ``depth``) with its colour bar drawn over the right
    edge: the magma scale from bright (near) at the top to dark (far) at the bottom, ticked with
    the depths of disparity 1, 1/2 and 1/4 of the brightest (in the depth's own unit). Same size."""
    out = rgb.copy()
    h, w = out.shape[:2]
    bar_w = max(6, w // 48)
    if h < 24 or w < 4 * bar_w:
        return out
    levels = np.linspace(255, 0, h).astype(np.uint8)[:, None].repeat(bar_w, 1)
    bar = cv2.cvtColor(cv2.applyColorMap(levels, cv2.COLORMAP_MAGMA), cv2.COLOR_BGR2RGB)
    out[:, w - bar_w :] = bar
    scale = disparity_scale(depth)
    font = max(0.3, min(h, w) / 800)
    for fraction in (1.0, 0.5, 0.25):
        y = int(round((1.0 - fraction) * (h - 1)))
        text = f"{1.0 / (fraction * scale):.3g}"
        (tw, th), _ = cv2.getTextSize(text, _FONT, font, 1)
        ty = min(max(y + th // 2, th + 1), h - 2)
        x = w - bar_w - tw - 3
        cv2.line(out, (w - bar_w - 2, y), (w - 1, y), (255, 255, 255), 1)
        cv2.putText(out, text, (x, ty), _FONT, font, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.putText(out, text, (x, ty), _FONT, font, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _rgb(image: torch.Tensor) -> np.ndarray:
    """``[3, H, W]`` in [0, 1] -> ``[H, W, 3]`` uint8."""
    return (image.permute(1, 2, 0).numpy() * 255).clip(0, 255).astype(np.uint8)


def sample_panels(tgt: torch.Tensor, visuals: dict[str, torch.Tensor], rows: int = 2) -> np.ndarray:
    """Up to ``rows`` samples, each ``target | disparity | synthesised target | valid mask`` (instances
    tinted on the mask; the disparity with its colour bar, :func:`with_depth_bar`), as one
    ``[rows * H, 4 * W, 3]`` uint8 RGB image.

    Args:
        tgt: ``[B, 3, H, W]`` target frames (CPU).
        visuals: :attr:`insta_dm.model.StepOutput.visuals` (CPU).
    """
    out = []
    for i in range(min(rows, tgt.shape[0])):
        valid = np.repeat((visuals["valid"][i, 0].numpy() * 255).astype(np.uint8)[..., None], 3, -1)
        masks = visuals["masks"][i]
        if masks.shape[0]:
            on = masks.amax(0).numpy() > 0
            valid[on] = (0.5 * valid[on] + np.array([127, 40, 0])).astype(np.uint8)
        d = visuals["depth"][i, 0].float().numpy()
        depth = with_depth_bar(colorize_disparity(d), d)
        out.append(np.concatenate([_rgb(tgt[i]), depth, _rgb(visuals["synthesized"][i]), valid], 1))
    return np.concatenate(out, 0)
