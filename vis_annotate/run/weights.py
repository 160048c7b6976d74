"""The weights files a run's model stages load (Mask R-CNN, RAFT), found without building a model:
what is missing (:func:`missing_weights`, named before any work) and what each file holds
(:func:`weights_hashes`, part of what a sequence is made from)."""

from __future__ import annotations

from typing import Any

from vis_annotate.config import RunConfig

__all__ = ["missing_weights", "weights_hashes"]


def _needed_weights(cfg: RunConfig) -> list[tuple[str, str | None, Any, str, str]]:
    """``(stage, weights option's value, torchvision entry, model name, option)`` of each model stage."""
    needed = []
    if cfg.segmenter == "maskrcnn":
        from torchvision.models import detection

        entries = {
            "v1": detection.MaskRCNN_ResNet50_FPN_Weights.COCO_V1,
            "v2": detection.MaskRCNN_ResNet50_FPN_V2_Weights.COCO_V1,
        }
        if cfg.segmenter_model in entries:
            entry = entries[cfg.segmenter_model]
            needed.append(("segment", cfg.segmenter_weights, entry, "Mask R-CNN", "--segmenter-weights"))
    if cfg.flow == "raft":
        from torchvision.models import optical_flow

        enum = optical_flow.Raft_Large_Weights if cfg.raft_model == "raft_large" else optical_flow.Raft_Small_Weights
        entry = enum.__members__.get(cfg.raft_weights_name or "DEFAULT", enum.DEFAULT)
        needed.append(("flow", cfg.raft_weights, entry, "RAFT", "--raft-weights"))
    return needed


def missing_weights(cfg: RunConfig) -> list[str]:
    """What each model stage of ``cfg`` needs and does not find: one message per missing weights
    file (where to put it, or the option that names one), without building any model."""
    from vis_annotate.models.weights import weights_path

    missing = []
    for _, weights, entry, what, option in _needed_weights(cfg):
        try:
            weights_path(weights, entry, what=what, option=option)
        except FileNotFoundError as e:
            missing.append(str(e).replace("; weights are never downloaded", ""))
    return missing


def weights_hashes(cfg: RunConfig, stage: str | None = None) -> list[str | None]:
    """The SHA-256 of each weights file the model stages load (``stage``: ``"segment"`` or
    ``"flow"`` only; hashed once per process), None for one that is missing (:func:`check_setup`
    names it): part of what a sequence is made from, so that weights rewritten in place are noticed,
    and the same file on another machine (its own torch hub cache) is the same input."""
    from vis_annotate.models.weights import file_sha256, weights_path

    hashes = []
    for name, weights, entry, what, option in _needed_weights(cfg):
        if stage in (None, name):
            try:
                hashes.append(file_sha256(weights_path(weights, entry, what=what, option=option)))
            except FileNotFoundError:
                hashes.append(None)
    return hashes
