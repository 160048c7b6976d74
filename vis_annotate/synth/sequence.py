"""What every synthetic sequence holds (:class:`RenderedSequence`), and the ground truth and detections
of one frame from its objects, shared by the 2D (:mod:`~vis_annotate.synth.rectangles.sequence`) and
3D (:mod:`~vis_annotate.synth.driving.sequence`) sequences."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from vis_annotate.instances import Detections, TrackedInstances
from vis_annotate.synth.detector import Detector
from vis_annotate.synth.settings import DetectionNoise

__all__ = [
    "AnnotatedObject",
    "RenderedSequence",
    "annotate_frame",
    "as_detections",
    "check_size",
    "sequence_name",
]


class AnnotatedObject(Protocol):
    """What :func:`annotate_frame` needs of an object: its class and its full box in each frame.

    Attributes:
        category: COCO category id.
        alive: ``[T]`` bool, the frames the object is in view (its full box may be hidden).
    """

    category: int
    alive: np.ndarray

    def box(self, t: int) -> tuple[int, int, int, int]:
        """Full (amodal) box ``(x0, y0, x1, y1)`` in frame ``t``, end-exclusive, not clipped to the frame."""


@dataclass(frozen=True)
class RenderedSequence:
    """What every synthetic sequence holds (the 2D
    :class:`~vis_annotate.synth.rectangles.sequence.SynthSequence` and the 3D
    :class:`~vis_annotate.synth.driving.sequence.DriveSequence`): ``T`` frames of ``H x W``, their
    ground truth and detections.

    Attributes:
        name: sequence name, ``seq0000``...
        images: ``T`` RGB frames ``[H, W, 3]`` uint8.
        gt: ``T`` ground truths: visible masks (pairwise disjoint), track ids 1.. by first
            appearance, COCO category ids (car 3, person 1), scores 1.
        detections: ``T`` detections (masks may overlap), in the order written to the file.
        detection_tracks: ``T`` arrays ``[N]`` int64: the ground-truth track behind each
            detection, 0 for a false blob.
        boxes: ``T`` dicts track id -> full (amodal, not clipped to the frame) box
            ``(x0, y0, x1, y1)``, end-exclusive, of every track in view (each kind of sequence
            says which those are).
    """

    name: str
    images: list[np.ndarray]
    gt: list[TrackedInstances]
    detections: list[Detections]
    detection_tracks: list[np.ndarray]
    boxes: list[dict[int, tuple[int, int, int, int]]]


def sequence_name(index: int) -> str:
    """Name of the ``index``-th sequence: ``seq0000``, ``seq0001``, ..."""
    return f"seq{index:04d}"


def check_size(frames: int, height: int, width: int) -> None:
    if frames < 1 or height < 16 or width < 16:
        raise ValueError(f"expected frames >= 1 and frames of at least 16x16 px, got {frames} of {height}x{width}")


def annotate_frame(
    noise: DetectionNoise,
    objects: list[AnnotatedObject],
    owner: np.ndarray,
    t: int,
    track_of: dict[int, int],
    detector: Detector,
) -> tuple[TrackedInstances, list[tuple[np.ndarray, int, float, int]], dict[int, tuple[int, int, int, int]]]:
    """Ground truth, detections and boxes of frame ``t`` from its ``[H, W]`` owner map.

    ``owner`` holds the index into ``objects`` of the object seen at each pixel, -1 for none.
    ``track_of`` (object index -> track id) gains the objects that appear for the first time.

    Returns:
        gt: the frame's ground truth, by track id.
        found: ``(mask, category, score, track id or 0)`` of each detection, in output order.
        boxes: track id -> full box of the tracks in the scene.
    """
    masks, ids, categories = [], [], []
    found: list[tuple[np.ndarray, int, float, int]] = []
    boxes: dict[int, tuple[int, int, int, int]] = {}
    for k, obj in enumerate(objects):
        if not obj.alive[t]:
            continue
        visible = owner == k
        area = int(visible.sum())
        if area >= noise.gt_min_area:
            track_of.setdefault(k, len(track_of) + 1)
            masks.append(visible)
            ids.append(track_of[k])
            categories.append(obj.category)
        if k not in track_of:
            continue
        x0, y0, x1, y1 = boxes[track_of[k]] = obj.box(t)
        fraction = area / ((x1 - x0) * (y1 - y0))
        if area >= noise.det_min_area and fraction >= noise.det_min_visible:
            hit = detector.true(k, visible, fraction, obj.category)
            if hit is not None:
                found.append((*hit, track_of[k]))
    found.extend((*blob, 0) for blob in detector.false(t))
    if noise.shuffle:
        found = [found[i] for i in detector.rng.permutation(len(found))]
    order = np.argsort(ids)
    gt = TrackedInstances(
        np.stack([masks[i] for i in order]) if masks else np.zeros((0, *owner.shape), bool),
        np.array(ids, np.int64)[order],
        np.array(categories, np.int64)[order],
        np.ones(len(ids), np.float32),
    )
    return gt, found, boxes


def as_detections(
    found: list[tuple[np.ndarray, int, float, int]], height: int, width: int
) -> tuple[Detections, np.ndarray]:
    """The ``found`` of :func:`annotate_frame` as :class:`Detections` and the ``[N]`` int64 track behind each."""
    masks = np.stack([f[0] for f in found]) if found else np.zeros((0, height, width), bool)
    detections = Detections(
        masks, np.array([f[1] for f in found], np.int64), np.array([f[2] for f in found], np.float32)
    )
    return detections, np.array([f[3] for f in found], np.int64)
