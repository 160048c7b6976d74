"""Synthetic videos with known ground truth, and noisy detections of them: 2D moving rectangles
and 3D driving scenes.

The layout says which scene a module draws:

- ``rectangles/``, the 2D videos: :mod:`~.rectangles.presets` (settings, presets),
  :mod:`~.rectangles.scene` (background, camera, objects, rendering), :mod:`~.rectangles.sequence`
  (one sequence in memory).
- ``driving/``, the 3D street: :mod:`~.driving.presets` (settings, presets), :mod:`~.driving.road`
  (centreline, cross-section, paths), :mod:`~.driving.street` (layout and traffic),
  :mod:`~.driving.world` (ray caster), :mod:`~.driving.textures` (filtered lookup, painting
  helpers) with the tiles of :mod:`~.driving.street_textures` (road, lots, facades, poles, sky)
  and :mod:`~.driving.traffic_textures` (cars, pedestrians), :mod:`~.driving.sequence` (one
  sequence in memory: frames, depth, poses, object motion).
- here, what both use: :mod:`~.settings` (class ids, range checks, the detection noise),
  :mod:`~.detector` (the noisy detector), :mod:`~.sequence` (what a rendered sequence holds, one
  frame's ground truth and detections), :mod:`~.files` (datasets on disk, both kinds).

The 3D driving scenes (:func:`render_drive`, presets ``driving``, ``driving-clean``,
``driving-dense``, ``driving-static``) are ray cast from planes and boxes: a textured street with
lane markings, parking strips and sidewalks, buildings with windows, poles, and traffic that moves
on its own (cars ahead at the camera's speed or not, oncoming, crossing, turning, parked;
pedestrians walking, standing, crossing), with the depth of every pixel, the camera poses and every
object's 6-DoF pose per frame. Their files add ``OUT/gt/depth``, ``OUT/gt/poses`` and
``OUT/gt/objects`` (:mod:`~vis_annotate.synth.files`).

The rest of this docstring describes the 2D videos.

A sequence is a panning camera over a textured background (noise at four scales plus rectangles,
larger than the frame so that panning reveals new content), with cars (wide rectangles) and
pedestrians (thin tall rectangles) that carry their own textures, move at near-constant speed with
random acceleration on top of the pan, grow or shrink slowly, enter and leave the frame (some
objects spawn mid-sequence), cross each other in different lanes and occlude each other. Each
object has a fixed depth: its lane (bottom edge); lower is nearer, drawn later, and bigger. Some
crossing pairs hide a pedestrian completely behind a car for a few frames. From the rendered
frames we derive:

- the ground truth: the *visible* mask of every object (after occlusion by nearer objects, so the
  masks of a frame never overlap), with COCO category ids (car 3, person 1) and track ids 1..
  numbered by first appearance; an object is in a frame's ground truth while its visible area is
  at least ``gt_min_area`` px (10: a hidden object's last few pixels are still ground truth, single
  stray pixels are not), and keeps its track id when it comes back after a full occlusion;
- per-frame detections, as a segmenter would give them: the visible masks with missed detections
  (in runs), 1-px boundary errors, label flips (car -> truck), noisy scores, false blobs and
  shuffled order. An object is not detected when its visible area is under ``det_min_area`` px or
  under ``det_min_visible`` of its full box (truncation and occlusion both count). A true
  detection scores ``0.6 + 0.3 * sqrt(visible share)`` plus noise, clipped to at most 0.99.

:func:`render_sequence` returns one sequence in memory; :func:`generate` writes a dataset::

    OUT/input/<seq>/000000.png ...  RGB frames; <seq> = seq0000, seq0001, ...
    OUT/input/<seq>/cam.txt         3x3 intrinsics (KITTI-like: fx = fy = 0.58 W, centred)
    OUT/detections.json             COCO dataset-style detections (RLE strings, RLE lists, polygons)
    OUT/gt/<seq>.txt                KITTI-MOTS ground truth (car 1, pedestrian 2 after the class map)
    OUT/synth.json                  preset, seed, sizes, the full config and counts

Lengths and speeds in :class:`SynthConfig` are pixels (per frame) of a 256-px-high frame and
scale with ``height / 256``; areas (``*_min_area``) are plain pixels. Everything is drawn from
``numpy.random.Generator`` streams keyed by ``(seed, sequence index)``: one for the layout
(camera, objects), one for pixels (textures, sensor noise), one for the detection noise and one
for the encodings. So presets with the same scene fields (``CLEAN`` and ``NOISY``) give
identical frames and ground truth, and the layout does not depend on the frame size.

The presets and their noise: :mod:`vis_annotate.synth.rectangles.presets`.
"""

from vis_annotate.synth.driving.presets import DRIVING, DRIVING_PRESETS, DrivingConfig
from vis_annotate.synth.driving.sequence import DriveSequence, ObjectTruth, object_motions, render_drive
from vis_annotate.synth.files import SynthInfo, generate
from vis_annotate.synth.rectangles.presets import CLEAN, CROWDED, FAST, NOISY, PRESETS, SynthConfig
from vis_annotate.synth.rectangles.sequence import SynthSequence, render_sequence
from vis_annotate.synth.sequence import RenderedSequence, sequence_name
from vis_annotate.synth.settings import CAR, PERSON, STATIC_COCO_NAMES, TRUCK, DetectionNoise

__all__ = [
    "DetectionNoise",
    "DrivingConfig",
    "DRIVING",
    "DRIVING_PRESETS",
    "DriveSequence",
    "ObjectTruth",
    "object_motions",
    "render_drive",
    "SynthConfig",
    "CLEAN",
    "NOISY",
    "FAST",
    "CROWDED",
    "PRESETS",
    "RenderedSequence",
    "SynthSequence",
    "SynthInfo",
    "render_sequence",
    "generate",
    "sequence_name",
    "STATIC_COCO_NAMES",
    "CAR",
    "PERSON",
    "TRUCK",
]
