"""One 2D sequence rendered in memory: frames, visible ground truth, noisy detections."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vis_annotate.synth.detector import Detector
from vis_annotate.synth.rectangles.presets import NOISY, SynthConfig, as_config
from vis_annotate.synth.rectangles.scene import (
    Scene,
    background_texture,
    camera_path,
    make_objects,
    object_texture,
    render_frame,
)
from vis_annotate.synth.sequence import RenderedSequence, annotate_frame, as_detections, check_size, sequence_name
from vis_annotate.synth.settings import REFERENCE_HEIGHT

__all__ = ["SynthSequence", "render_sequence"]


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
