"""Every setting of the segment stage, in one place (as :mod:`vis_annotate.track.config` for the
tracker): :class:`SegmentConfig` names each setting, gives its default and its help text, and says
which settings each segmenter uses (:attr:`SegmentConfig.METHOD_FIELDS`).
:class:`~vis_annotate.config.RunConfig` takes these fields as its own (flat, as ``run.json`` and
the digests store them), and ``vis-annotate run`` offers each one. This module imports nothing
heavy, so ``--help`` stays fast.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

from vis_annotate.flow.config import stage_setting

__all__ = ["SegmentConfig", "segment_fields"]


@dataclass(frozen=True, kw_only=True)
class SegmentConfig:
    """Settings of the segment stage (:func:`vis_annotate.models.segment.build_segmenter`), checked
    when made.

    Attributes:
        segmenter: ``coco-json`` (detections imported from a COCO JSON file) or ``maskrcnn``.
        detections: the COCO JSON file of ``coco-json``.
        min_score: detections scored below are dropped.
        segmenter_model: Mask R-CNN ResNet-50 FPN ``v1`` or ``v2``.
        segmenter_weights: a Mask R-CNN ``state_dict`` file; None: the torchvision cache.
    """

    segmenter: str = stage_setting("coco-json", "instance segmenter", choices=("coco-json", "maskrcnn"), each=True)
    detections: str | None = stage_setting(None, "COCO JSON of detections (segmenter coco-json)", path=True)
    min_score: float = stage_setting(0.5, "drop detections scored below")
    segmenter_model: str = stage_setting("v2", "Mask R-CNN ResNet-50 FPN", choices=("v1", "v2"))
    segmenter_weights: str | None = stage_setting(None, "Mask R-CNN state_dict file", path=True)

    #: The settings each segmenter uses (besides the method, ``min_score`` and the classes).
    METHOD_FIELDS: ClassVar[dict[str, tuple[str, ...]]] = {
        "coco-json": ("detections",),
        "maskrcnn": ("segmenter_model", "segmenter_weights"),
    }

    def __post_init__(self) -> None:
        for f in segment_fields():
            value = getattr(self, f.name)
            if f.metadata["choices"] and value not in f.metadata["choices"]:
                raise ValueError(f"--{f.name.replace('_', '-')} must be one of {f.metadata['choices']}, got {value!r}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"--min-score must be in [0, 1], got {self.min_score}")


def segment_fields() -> list[dataclasses.Field]:
    """The fields of :class:`SegmentConfig`."""
    return list(dataclasses.fields(SegmentConfig))
