"""One synthetic sequence rendered in memory: frames, visible ground truth, noisy detections."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from vis_annotate.instances import Detections, TrackedInstances
from vis_annotate.synth.detector import Detector
from vis_annotate.synth.rectangles.presets import NOISY, REFERENCE_HEIGHT, DetectionNoise, SynthConfig, as_config
from vis_annotate.synth.rectangles.scene import (
    Scene,
    background_texture,
    camera_path,
    make_objects,
    object_texture,
    render_frame,
)

__all__ = [
    "AnnotatedObject",
    "RenderedSequence",
    "SynthSequence",
    "annotate_frame",
    "as_detections",
    "check_size",
    "render_sequence",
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
    """What every synthetic sequence holds (the 2D :class:`SynthSequence` and the 3D
    :class:`~vis_annotate.synth.driving.sequence.DriveSequence`): ``T`` frames of ``H x W``, their ground
    truth and detections.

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


@dataclass(frozen=True)
class SynthSequence(RenderedSequence):
    """One rendered 2D sequence: the fields of :class:`RenderedSequence`, whose ``boxes`` hold every
    track that has appeared and not left, and how it was drawn.

    Attributes:
        draw_order: track id -> drawing rank; a higher rank is nearer and occludes a lower one.
        camera: ``[T, 2]`` int64 ``(x, y)`` of each frame's top-left corner on the background;
            the background moves by ``-(camera[t + 1] - camera[t])`` px from frame t to t + 1.
    """

    draw_order: dict[int, int]
    camera: np.ndarray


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


def render_sequence(
    config: SynthConfig | str = NOISY,
    *,
    frames: int = 40,
    height: int = 256,
    width: int = 832,
    seed: int = 0,
    index: int = 0,
) -> SynthSequence:
    """Render one synthetic sequence in memory.

    Args:
        config: a :class:`SynthConfig` or a preset name (``clean``, ``noisy``, ``fast``, ``crowded``).
        frames: number of frames ``T`` (>= 1).
        height, width: frame size ``H x W`` (each >= 16).
        seed: base seed; with ``index`` it picks the random streams.
        index: sequence index (names it and keys its random streams).

    Returns:
        The frames, ground truth and detections (see :class:`SynthSequence`).
    """
    cfg = as_config(config)
    check_size(frames, height, width)
    layout_rng, pixel_rng = np.random.default_rng([seed, index, 0]), np.random.default_rng([seed, index, 3])
    s = height / REFERENCE_HEIGHT
    camera = np.round(camera_path(layout_rng, cfg, frames, s)).astype(np.int64)
    camera -= camera.min(axis=0) - 2  # a 2-px margin to the background's edges
    scene = Scene(frames, height, width, s, camera)
    objects = make_objects(layout_rng, cfg, scene)
    bg_height, bg_width = int(camera[:, 1].max()) + height + 4, int(camera[:, 0].max()) + width + 4
    background = background_texture(pixel_rng, bg_height, bg_width, s)
    textures = [object_texture(pixel_rng, obj.category, *obj.size) for obj in objects]
    noise = cfg.noise
    detector = Detector(np.random.default_rng([seed, index, 1]), noise, scene)

    track_of: dict[int, int] = {}  # object index -> track id
    images, gts, detections, detection_tracks, boxes = [], [], [], [], []
    for t in range(frames):
        image, owner = render_frame(background, scene, objects, textures, t, pixel_rng, cfg.pixel_noise)
        gt, found, frame_boxes = annotate_frame(noise, objects, owner, t, track_of, detector)
        images.append(image)
        gts.append(gt)
        dets, tracks = as_detections(found, height, width)
        detections.append(dets)
        detection_tracks.append(tracks)
        boxes.append(frame_boxes)
    return SynthSequence(
        name=sequence_name(index),
        images=images,
        gt=gts,
        detections=detections,
        detection_tracks=detection_tracks,
        boxes=boxes,
        draw_order={tid: k for k, tid in track_of.items()},
        camera=camera,
    )
