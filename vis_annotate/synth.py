"""Synthetic moving-rectangle videos with known ground truth, and noisy detections of them.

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

Presets (scene / detection noise):

========== ============================================ ===============================================
preset     scene                                        detections
========== ============================================ ===============================================
clean      pan 1-4 px/f, cars 2-10 px/f, pedestrians    none dropped or altered: every detectable object
           1-4 px/f, 3-6 objects at start (40% of them  once, exact mask, car label, score from its
           placed to leave), 0.1 new/f, 2 crossing      visible share; encodings 1/3 each
           pairs
noisy      as clean                                     8% missed (runs of 1.5 frames on average),
                                                        half the masks dilated/eroded by 1 px, 0.3
                                                        false blobs/frame (life 2 frames, half of a
                                                        moving class, score 0.3-0.7), score noise
                                                        0.05, 10% car -> truck, shuffled order;
                                                        encodings 50% RLE string, 30% RLE list, 20%
                                                        polygons
fast       pan 2-8 px/f, cars 8-25 px/f, pedestrians    as noisy but 5% missed
           5-15 px/f, otherwise as noisy
crowded    8-12 objects at start, 0.3 new/f, 4          as noisy
           crossing pairs, otherwise as noisy
========== ============================================ ===============================================

All presets: cars 30-90 px tall with aspect 1.8-2.6 (60-200 px wide), pedestrians 30-80 px tall with
aspect 0.22-0.35 (8-20 px wide), 40% pedestrians, 15% of cars parked (they move with the
background only), random acceleration 0.15 px/f^2, scale change -0.4%..+0.8% per frame, bottom
edges in the lower 55% of the frame, sensor noise 2 grey levels, ground truth from 10 px,
detections from 25 px and 15% visible.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from vis_annotate import rle
from vis_annotate.classes import COCO_NAMES
from vis_annotate.instances import Detections, TrackedInstances
from vis_annotate.writers.mots import write_mots

__all__ = [
    "SynthConfig",
    "CLEAN",
    "NOISY",
    "FAST",
    "CROWDED",
    "PRESETS",
    "SynthSequence",
    "SynthInfo",
    "render_sequence",
    "generate",
    "sequence_name",
    "STATIC_COCO_NAMES",
]

PERSON, BICYCLE, CAR, TRUCK = 1, 2, 3, 8
#: COCO ids (not moving classes) that some false blobs carry; an importer should drop them.
STATIC_COCO_NAMES: dict[int, str] = {10: "traffic light", 11: "fire hydrant", 13: "stop sign", 15: "bench"}
_FALSE_MOVING_IDS = (PERSON, BICYCLE, CAR, TRUCK)
_REFERENCE_HEIGHT = 256
_MAX_OBJECTS = 999  # KITTI-MOTS track ids are 1..999
_ENCODINGS = ("rle", "rle_list", "polygon")
# Noisy frames barely compress: Huffman-only PNG is faster and smaller than the default deflate.
_PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]

Range = tuple[float, float]


@dataclass(frozen=True)
class SynthConfig:
    """Scene and detection-noise parameters of a synthetic dataset (see the module docstring).

    Ranges are ``(low, high)`` and sampled uniformly. Lengths and speeds are pixels (per frame) at a
    frame height of 256 px and scale with the height; areas are pixels.

    Attributes:
        pan_speed: horizontal camera speed at the first frame, px/frame (direction random).
        pan_jitter: std of the per-frame change of the camera velocity, px/frame^2.
        pan_vertical: largest vertical camera speed, px/frame.
        initial_objects: number of objects at frame 0 (integers, inclusive).
        leaving_fraction: share of the objects at frame 0 placed so that they leave the frame
            (in the image, pan included) between 20% and 90% of the sequence.
        spawn_rate: mean number of objects entering per frame (Poisson).
        crossings: pairs per sequence set up to cross (far and near lane, opposite directions)
            at a random frame in the middle half of the sequence; in half of them a pedestrian
            is hidden behind a car for about 2-8 frames (longer where ``car_speed`` caps it).
        person_fraction: share of pedestrians among the objects (the rest are cars).
        parked_fraction: share of cars that stand still in the world.
        car_height, car_aspect, car_width: car box height, width / height, and the width clip.
        person_height, person_aspect, person_width: the same for pedestrians.
        car_speed, person_speed: speed in the world (on top of the pan), px/frame.
        accel: std of the random per-frame velocity change, px/frame^2.
        growth: per-frame log scale rate (positive: the object approaches and grows).
        lanes: range of object bottom edges as fractions of the height; lower is nearer.
        pixel_noise: std of the Gaussian sensor noise, grey levels.
        gt_min_area: smallest visible area kept in the ground truth, px.
        det_min_area: smallest visible area a detector finds, px (>= ``gt_min_area``).
        det_min_visible: smallest visible share of the full box a detector finds.
        miss_rate: long-run share of detectable objects that are not detected.
        miss_run: mean length of a run of consecutive misses of one object, frames (>= 1).
        boundary_rate: share of detected masks dilated or eroded by 1 px (50/50).
        false_rate: mean number of new false blobs per frame (Poisson).
        false_life: mean number of frames a false blob lasts (it sticks to the background).
        false_moving: share of false blobs labelled with a moving class.
        false_score: score range of false blobs.
        score_noise: std of the noise on the scores of true detections.
        flip_rate: share of car detections labelled truck.
        shuffle: shuffle the detections of a frame (else true ones far to near, then false).
        encodings: weights of the segmentation encodings written to ``detections.json``:
            compressed RLE, uncompressed RLE, polygons (masks with holes fall back to RLE).
    """

    pan_speed: Range = (1.0, 4.0)
    pan_jitter: float = 0.25
    pan_vertical: float = 0.4
    initial_objects: tuple[int, int] = (3, 6)
    leaving_fraction: float = 0.4
    spawn_rate: float = 0.1
    crossings: int = 2
    person_fraction: float = 0.4
    parked_fraction: float = 0.15
    car_height: Range = (30.0, 90.0)
    car_aspect: Range = (1.8, 2.6)
    car_width: Range = (60.0, 200.0)
    person_height: Range = (30.0, 80.0)
    person_aspect: Range = (0.22, 0.35)
    person_width: Range = (8.0, 20.0)
    car_speed: Range = (2.0, 10.0)
    person_speed: Range = (1.0, 4.0)
    accel: float = 0.15
    growth: Range = (-0.004, 0.008)
    lanes: Range = (0.45, 1.0)
    pixel_noise: float = 2.0
    gt_min_area: int = 10
    det_min_area: int = 25
    det_min_visible: float = 0.15
    miss_rate: float = 0.08
    miss_run: float = 1.5
    boundary_rate: float = 0.5
    false_rate: float = 0.3
    false_life: float = 2.0
    false_moving: float = 0.5
    false_score: Range = (0.3, 0.7)
    score_noise: float = 0.05
    flip_rate: float = 0.1
    shuffle: bool = True
    encodings: tuple[float, float, float] = (0.5, 0.3, 0.2)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # JSON gives lists: store tuples
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))
        self._validate()

    def _validate(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple) and f.name != "encodings":
                if len(value) != 2 or not value[0] <= value[1]:
                    raise ValueError(f"{f.name} must be a (low, high) range with low <= high, got {value}")
        shares = (
            "leaving_fraction",
            "person_fraction",
            "parked_fraction",
            "det_min_visible",
            "boundary_rate",
            "false_moving",
            "flip_rate",
        )
        for name in shares:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.miss_run < 1.0:
            raise ValueError(f"miss_run must be >= 1 frame, got {self.miss_run}")
        if not 0.0 <= self.miss_rate <= self.miss_run / (1.0 + self.miss_run):
            raise ValueError(
                f"miss_rate must be in [0, miss_run / (1 + miss_run)] = "
                f"[0, {self.miss_run / (1 + self.miss_run):.3f}], got {self.miss_rate}"
            )
        if self.det_min_area < self.gt_min_area:
            raise ValueError(f"det_min_area ({self.det_min_area}) must be >= gt_min_area ({self.gt_min_area})")
        if self.false_life < 1.0:
            raise ValueError(f"false_life must be >= 1 frame, got {self.false_life}")
        if len(self.encodings) != 3 or min(self.encodings) < 0 or sum(self.encodings) <= 0:
            raise ValueError(f"encodings must be 3 non-negative weights, not all 0, got {self.encodings}")
        for name in (
            "spawn_rate",
            "false_rate",
            "accel",
            "pan_jitter",
            "pan_vertical",
            "pixel_noise",
            "score_noise",
            "crossings",
            "gt_min_area",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


NOISY = SynthConfig()
CLEAN = dataclasses.replace(
    NOISY,
    miss_rate=0.0,
    boundary_rate=0.0,
    false_rate=0.0,
    score_noise=0.0,
    flip_rate=0.0,
    shuffle=False,
    encodings=(1.0, 1.0, 1.0),
)
FAST = dataclasses.replace(NOISY, pan_speed=(2.0, 8.0), car_speed=(8.0, 25.0), person_speed=(5.0, 15.0), miss_rate=0.05)
CROWDED = dataclasses.replace(NOISY, initial_objects=(8, 12), spawn_rate=0.3, crossings=4)
PRESETS: dict[str, SynthConfig] = {"clean": CLEAN, "noisy": NOISY, "fast": FAST, "crowded": CROWDED}


@dataclass(frozen=True)
class SynthSequence:
    """One rendered sequence: frames, ground truth and detections, ``T`` frames of ``H x W``.

    Attributes:
        name: sequence name, ``seq0000``...
        images: ``T`` RGB frames ``[H, W, 3]`` uint8.
        gt: ``T`` ground truths: visible masks (pairwise disjoint), track ids 1.. by first
            appearance, COCO category ids (car 3, person 1), scores 1.
        detections: ``T`` detections (masks may overlap), in the order written to the file.
        detection_tracks: ``T`` arrays ``[N]`` int64: the ground-truth track behind each
            detection, 0 for a false blob.
        boxes: ``T`` dicts track id -> full (amodal, not clipped to the frame) box
            ``(x0, y0, x1, y1)``, end-exclusive, of every track that has appeared and not left.
        draw_order: track id -> drawing rank; a higher rank is nearer and occludes a lower one.
        camera: ``[T, 2]`` int64 ``(x, y)`` of each frame's top-left corner on the background;
            the background moves by ``-(camera[t + 1] - camera[t])`` px from frame t to t + 1.
    """

    name: str
    images: list[np.ndarray]
    gt: list[TrackedInstances]
    detections: list[Detections]
    detection_tracks: list[np.ndarray]
    boxes: list[dict[int, tuple[int, int, int, int]]]
    draw_order: dict[int, int]
    camera: np.ndarray


@dataclass(frozen=True)
class SynthInfo:
    """What :func:`generate` wrote (the same as ``OUT/synth.json``).

    Attributes:
        root: the output folder.
        preset: name of the preset the config started from.
        seed: base seed.
        sequences: sequence names.
        frames, height, width: frames per sequence and frame size.
        config: the config used (preset plus overrides).
        stats: counts over all sequences: ``tracks``, ``gt_masks``, ``detections``,
            ``false_detections``.
    """

    root: Path
    preset: str
    seed: int
    sequences: tuple[str, ...]
    frames: int
    height: int
    width: int
    config: SynthConfig
    stats: dict[str, int] = field(default_factory=dict)


def sequence_name(index: int) -> str:
    """Name of the ``index``-th sequence: ``seq0000``, ``seq0001``, ..."""
    return f"seq{index:04d}"


# --------------------------------------------------------------------------- textures


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float) -> np.ndarray:
    """Gaussian-smoothed white noise of unit std, float32 of ``shape`` (``[h, w]`` or ``[h, w, c]``)."""
    noise = cv2.GaussianBlur(rng.standard_normal(shape, dtype=np.float32), (0, 0), sigma)
    return noise / max(float(noise.std()), 1e-6)


def _background(rng: np.random.Generator, height: int, width: int, s: float) -> np.ndarray:
    """Textured background ``[height, width, 3]`` uint8: noise at four scales plus rectangles.

    ``s`` scales the coarse structure (1 for a 256-px-high frame).
    """
    base = np.linspace(rng.uniform(90, 170, 3), rng.uniform(60, 140, 3), height, dtype=np.float32)
    img = np.repeat(base[:, None, :], width, axis=1)
    for sigma, amplitude in ((1.0, 14.0), (3.0, 20.0), (9.0, 26.0), (27.0, 32.0)):
        colour = rng.normal(1.0, 0.25, 3).astype(np.float32) * amplitude
        img += _smooth_noise(rng, (height, width), max(1.0, sigma * s))[:, :, None] * colour
    for _ in range(int(height * width / (2500 * s * s))):  # facades, windows, poles: several scales
        h, w = (max(1, int(v * s)) for v in np.exp(rng.uniform(np.log(3), np.log(60), 2)))
        y, x = int(rng.integers(0, height)), int(rng.integers(0, width))
        img[y : y + h, x : x + w] += rng.uniform(-45, 45, 3).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _texture(rng: np.random.Generator, category: int, h: int, w: int) -> np.ndarray:
    """Texture ``[h, w, 3]`` uint8 of a car (body, windows, wheels) or a pedestrian (head, torso, legs)."""
    img = np.empty((h, w, 3), np.float32)
    if category == CAR:
        img[:] = rng.uniform(30, 225, 3)
        img[int(0.1 * h) : int(0.45 * h), int(0.15 * w) : int(0.85 * w)] *= 0.45
        for x0, x1 in ((0.08, 0.3), (0.7, 0.92)):
            img[int(0.78 * h) :, int(x0 * w) : int(x1 * w)] = rng.uniform(15, 45)
    else:
        img[:] = rng.uniform(20, 220, 3)  # legs
        img[: int(0.58 * h)] = rng.uniform(20, 235, 3)  # torso
        img[: max(1, int(0.15 * h))] = rng.uniform([150, 100, 70], [235, 190, 160])  # head
    img += _smooth_noise(rng, (h, w, 3), 1.0) * 12 + _smooth_noise(rng, (h, w, 3), 3.0) * 15
    return np.clip(img, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class _Object:
    """An object of the scene, with its image boxes over the whole sequence.

    Attributes:
        category: COCO category id (car 3, person 1).
        lane: bottom edge in the lane range, 0 far .. 1 near; nearer objects are drawn later.
        size: ``(h, w)`` of the box at scale 1; its texture has this size.
        boxes: ``[T, 4]`` int ``(x0, y0, x1, y1)`` in image pixels, end-exclusive, not clipped.
        alive: ``[T]`` bool, the frames the object is in the scene (one run).
    """

    category: int
    lane: float
    size: tuple[int, int]
    boxes: np.ndarray
    alive: np.ndarray

    def box(self, t: int) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = self.boxes[t]
        return int(x0), int(y0), int(x1), int(y1)


@dataclass(frozen=True)
class _Scene:
    """Frame size, the scale of the config's lengths, and the camera path."""

    frames: int
    height: int
    width: int
    s: float  # height / 256
    camera: np.ndarray  # [T, 2] int (x, y) of the frame's top-left corner on the background


def _camera_path(rng: np.random.Generator, cfg: SynthConfig, frames: int, s: float) -> np.ndarray:
    """``[T, 2]`` float camera positions (relative to the first frame) from a jittered pan velocity.

    The velocity drifts back towards its start (10% a frame), so long sequences keep their pan speed.
    """
    v0 = (
        np.array(
            [rng.uniform(*cfg.pan_speed) * rng.choice([-1.0, 1.0]), rng.uniform(-cfg.pan_vertical, cfg.pan_vertical)]
        )
        * s
    )
    v = np.empty((max(frames - 1, 0), 2))
    v_t = v0.copy()
    for t in range(len(v)):
        v[t] = v_t
        v_t = v_t + rng.normal(0.0, cfg.pan_jitter * s, 2) * (1.0, 1 / 3) + 0.1 * (v0 - v_t)
        v_t[1] = np.clip(v_t[1], -cfg.pan_vertical * s, cfg.pan_vertical * s)
    return np.concatenate([np.zeros((1, 2)), np.cumsum(v, axis=0)])


def _walk(rng: np.random.Generator, frames: int, t_ref: int, std: float) -> np.ndarray:
    """``[T]`` position offset of a random velocity walk (acceleration noise ``std``), 0 at ``t_ref``."""
    walk = np.cumsum(np.cumsum(rng.normal(0.0, std, frames)))
    return walk - walk[t_ref]


def _size(
    rng: np.random.Generator, cfg: SynthConfig, category: int, lane: float, s: float, max_height: float = np.inf
) -> tuple[int, int]:
    """``(h, w)`` in pixels of a new object whose bottom is at ``lane`` (0 far .. 1 near).

    Nearer objects are bigger; ``max_height`` (pixels) caps the height, not below the config's range.
    """
    if category == CAR:
        heights, aspects, widths = cfg.car_height, cfg.car_aspect, cfg.car_width
    else:
        heights, aspects, widths = cfg.person_height, cfg.person_aspect, cfg.person_width
    near = float(np.clip(lane + rng.normal(0.0, 0.25), 0.0, 1.0))
    h = max(min(heights[0] + near * (heights[1] - heights[0]), max_height / s), heights[0])
    w = float(np.clip(h * rng.uniform(*aspects), *widths))
    return max(1, round(h * s)), max(1, round(w * s))


def _velocity(rng: np.random.Generator, cfg: SynthConfig, category: int, s: float) -> float:
    """Signed world speed of a new object, px/frame (0 for a parked car)."""
    if category == CAR:
        speed = 0.0 if rng.random() < cfg.parked_fraction else rng.uniform(*cfg.car_speed) * s
    else:
        speed = rng.uniform(*cfg.person_speed) * s
    return speed * rng.choice([-1.0, 1.0])


def _new_object(
    rng: np.random.Generator,
    cfg: SynthConfig,
    scene: _Scene,
    category: int,
    lane: float,
    size: tuple[int, int],
    t_ref: int,
    x_image: float,
    velocity: float,
    start: int,
) -> _Object | None:
    """An object whose box centre is at image column ``x_image`` at frame ``t_ref``.

    Its life is its first run of frames in view from ``start`` on; None when it is never in view.
    """
    T, cam = scene.frames, scene.camera
    t = np.arange(T) - t_ref
    x = cam[t_ref, 0] + x_image + velocity * t + _walk(rng, T, t_ref, cfg.accel * scene.s)
    y_image = (cfg.lanes[0] + lane * (cfg.lanes[1] - cfg.lanes[0])) * scene.height
    y = cam[t_ref, 1] + y_image + _walk(rng, T, t_ref, cfg.accel * scene.s / 5)
    scale = np.exp(np.clip(rng.uniform(*cfg.growth) * t, np.log(0.5), np.log(2.0)))
    h = np.maximum(1, np.round(size[0] * scale)).astype(int)
    w = np.maximum(1, np.round(size[1] * scale)).astype(int)
    x0 = np.round(x - w / 2).astype(int) - cam[:, 0]
    y1 = np.round(y).astype(int) - cam[:, 1]
    boxes = np.stack([x0, y1 - h, x0 + w, y1], axis=1)
    in_view = (x0 + w > 0) & (x0 < scene.width) & (y1 > 0) & (y1 - h < scene.height) & (t >= start - t_ref)
    if not in_view.any():
        return None
    first = int(np.argmax(in_view))
    gone = np.flatnonzero(~in_view[first:])
    alive = np.zeros(T, bool)
    alive[first : first + int(gone[0]) if gone.size else T] = True
    return _Object(category, lane, size, boxes, alive)


def _random_object(rng: np.random.Generator, cfg: SynthConfig, scene: _Scene, t: int) -> _Object | None:
    """A random object born at frame ``t``.

    At frame 0 it is anywhere, or (``leaving_fraction``) placed to leave the frame during the
    sequence; later it enters from the side it comes from (or appears inside when it barely moves
    in the image).
    """
    category = PERSON if rng.random() < cfg.person_fraction else CAR
    lane = rng.random()
    size = _size(rng, cfg, category, lane, scene.s)
    velocity = _velocity(rng, cfg, category, scene.s)
    pan = (scene.camera[min(t + 1, scene.frames - 1), 0] - scene.camera[max(t - 1, 0), 0]) / 2
    image_velocity = velocity - pan
    leaving = t == 0 and rng.random() < cfg.leaving_fraction and abs(image_velocity) >= 0.5
    if leaving:  # placed so that it has just left at a random frame
        gone_at = rng.uniform(0.2, 0.9) * (scene.frames - 1)
        x_image = (scene.width + size[1] / 2 if image_velocity > 0 else -size[1] / 2) - image_velocity * gone_at
    elif t == 0:
        x_image = rng.uniform(-0.1, 1.1) * scene.width
    elif abs(image_velocity) < 0.5:  # (nearly) still in the image: appears inside
        x_image = rng.uniform(0.1, 0.9) * scene.width
    else:  # just outside, on the side it enters from
        x_image = -size[1] / 2 if image_velocity > 0 else scene.width + size[1] / 2
    return _new_object(rng, cfg, scene, category, lane, size, t, x_image, velocity, start=t)


def _crossing_pair(rng: np.random.Generator, cfg: SynthConfig, scene: _Scene) -> list[_Object | None]:
    """A far and a near object in overlapping lanes that cross each other.

    They move in opposite directions and meet in the middle half of the frame in the middle half
    of the sequence. Half of the pairs are a pedestrian behind a car, no taller than the part of the car in front
    of it, with speeds (within their ranges) that hide it for about 2-8 frames.
    """
    t_meet = int(rng.uniform(0.25, 0.75) * (scene.frames - 1))
    x_meet = rng.uniform(0.25, 0.75) * scene.width
    hidden = rng.random() < 0.5
    if hidden:
        far_category, near_category = PERSON, CAR
    else:
        far_category, near_category = (PERSON if rng.random() < cfg.person_fraction else CAR for _ in "fn")
    near_lane = rng.uniform(0.4, 1.0)
    near_size = _size(rng, cfg, near_category, near_lane, scene.s)
    lift = rng.uniform(0.1, 0.4) * near_size[0]  # the far bottom edge is this much higher, px
    far_lane = max(near_lane - lift / max((cfg.lanes[1] - cfg.lanes[0]) * scene.height, 1.0), 0.0)
    far_size = _size(rng, cfg, far_category, far_lane, scene.s, near_size[0] - lift - 1 if hidden else np.inf)
    near_speed = max(abs(_velocity(rng, cfg, near_category, scene.s)), scene.s)
    far_speed = max(abs(_velocity(rng, cfg, far_category, scene.s)), scene.s)
    if hidden:
        frames_hidden = rng.uniform(2.0, 8.0)
        wanted = (near_size[1] - far_size[1]) / frames_hidden - far_speed
        near_speed = float(np.clip(wanted, cfg.car_speed[0] * scene.s, cfg.car_speed[1] * scene.s))
    direction = rng.choice([-1.0, 1.0])
    return [
        _new_object(rng, cfg, scene, far_category, far_lane, far_size, t_meet, x_meet, -direction * far_speed, 0),
        _new_object(rng, cfg, scene, near_category, near_lane, near_size, t_meet, x_meet, direction * near_speed, 0),
    ]


def _make_objects(rng: np.random.Generator, cfg: SynthConfig, scene: _Scene) -> list[_Object]:
    """All objects of a sequence, far to near (the drawing order)."""
    objects = [
        _random_object(rng, cfg, scene, 0)
        for _ in range(int(rng.integers(cfg.initial_objects[0], cfg.initial_objects[1] + 1)))
    ]
    for _ in range(cfg.crossings):
        objects += _crossing_pair(rng, cfg, scene)
    for t in range(1, scene.frames):
        objects += [_random_object(rng, cfg, scene, t) for _ in range(int(rng.poisson(cfg.spawn_rate)))]
    objects = [obj for obj in objects if obj is not None][:_MAX_OBJECTS]
    return sorted(objects, key=lambda o: o.lane)


def _render(
    background: np.ndarray,
    scene: _Scene,
    objects: list[_Object],
    textures: list[np.ndarray],
    t: int,
    rng: np.random.Generator,
    noise: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``t`` and its owner map (``textures[k]``: ``[h, w, 3]`` uint8 of ``objects[k]``).

    Returns:
        image: ``[H, W, 3]`` uint8 RGB.
        owner: ``[H, W]`` int32, index into ``objects`` of the visible object, -1 for background.
    """
    H, W = scene.height, scene.width
    cx, cy = scene.camera[t]
    image = background[cy : cy + H, cx : cx + W].copy()
    owner = np.full((H, W), -1, np.int32)
    for k, (obj, texture) in enumerate(zip(objects, textures)):
        if not obj.alive[t]:
            continue
        x0, y0, x1, y1 = obj.box(t)
        if texture.shape[:2] != (y1 - y0, x1 - x0):
            texture = cv2.resize(texture, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        image[cy0:cy1, cx0:cx1] = texture[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
        owner[cy0:cy1, cx0:cx1] = k
    if noise > 0:
        noisy = rng.standard_normal(image.shape, dtype=np.float32)
        noisy *= noise
        noisy += image + np.float32(0.5)  # + 0.5: the cast below rounds
        image = np.clip(noisy, 0, 255, out=noisy).astype(np.uint8)
    return image, owner


# --------------------------------------------------------------------------- detections


@dataclass(frozen=True)
class _Blob:
    """A false detection stuck to the background: an ellipse or a box, alive until frame ``end``."""

    end: int
    centre: np.ndarray  # [2] (x, y) on the background
    half_size: np.ndarray  # [2] half width and half height, px
    ellipse: bool
    category: int

    def mask(self, scene: _Scene, t: int) -> np.ndarray:
        """``[H, W]`` bool mask in frame ``t``."""
        cx, cy = (int(v) for v in np.round(self.centre - scene.camera[t]))
        ax, ay = (int(v) for v in np.round(self.half_size))
        mask = np.zeros((scene.height, scene.width), np.uint8)
        if self.ellipse:
            cv2.ellipse(mask, (cx, cy), (ax, ay), 0, 0, 360, 1, -1)
        else:
            mask[max(cy - ay, 0) : max(cy + ay, 0), max(cx - ax, 0) : max(cx + ax, 0)] = 1
        return mask.astype(bool)


class _Detector:
    """Noisy detections of one sequence; keeps the per-object miss state and the false blobs.

    Misses follow a two-state Markov chain per object whose stationary miss share is
    ``miss_rate`` and whose runs of misses last ``miss_run`` frames on average.
    """

    def __init__(self, rng: np.random.Generator, cfg: SynthConfig, scene: _Scene):
        self.rng, self.cfg, self.scene = rng, cfg, scene
        self.p_miss_after_miss = 1.0 - 1.0 / cfg.miss_run
        self.p_miss_after_hit = cfg.miss_rate / (cfg.miss_run * (1.0 - cfg.miss_rate))
        self.missed: dict[int, bool] = {}
        self.blobs: list[_Blob] = []

    def true(
        self, key: int, visible: np.ndarray, fraction: float, category: int
    ) -> tuple[np.ndarray, int, float] | None:
        """``(mask, category, score)`` of a detectable object, or None when it is missed.

        Args:
            key: the object (for its miss state).
            visible: ``[H, W]`` bool visible mask.
            fraction: visible share of the object's full box.
            category: its COCO category id.
        """
        cfg, rng = self.cfg, self.rng
        if key not in self.missed:  # start in the stationary state
            self.missed[key] = rng.random() < cfg.miss_rate
        else:
            p = self.p_miss_after_miss if self.missed[key] else self.p_miss_after_hit
            self.missed[key] = rng.random() < p
        if self.missed[key]:
            return None
        mask = visible
        if rng.random() < cfg.boundary_rate:
            grow_or_shrink = cv2.dilate if rng.random() < 0.5 else cv2.erode
            mask = grow_or_shrink(visible.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            if not mask.any():
                return None
        if category == CAR and rng.random() < cfg.flip_rate:
            category = TRUCK
        score = 0.6 + 0.3 * np.sqrt(fraction)
        if cfg.score_noise:
            score += rng.normal(0.0, cfg.score_noise)
        return mask, category, round(float(np.clip(score, 0.05, 0.99)), 3)

    def false(self, t: int) -> Iterator[tuple[np.ndarray, int, float]]:
        """``(mask, category, score)`` of the false blobs of frame ``t`` (new ones start here)."""
        cfg, rng, scene = self.cfg, self.rng, self.scene
        for _ in range(int(rng.poisson(cfg.false_rate))):
            moving = rng.random() < cfg.false_moving
            self.blobs.append(
                _Blob(
                    end=t + int(rng.geometric(1.0 / cfg.false_life)),
                    centre=scene.camera[t] + rng.uniform([0, 0], [scene.width, scene.height]),
                    half_size=rng.uniform(4, 40, 2) * scene.s,
                    ellipse=bool(rng.random() < 0.5),
                    category=int(rng.choice(_FALSE_MOVING_IDS if moving else list(STATIC_COCO_NAMES))),
                )
            )
        self.blobs = [b for b in self.blobs if b.end > t]
        for blob in self.blobs:
            mask = blob.mask(scene, t)
            if mask.sum() >= cfg.det_min_area:
                yield mask, blob.category, round(float(rng.uniform(*cfg.false_score)), 3)


# --------------------------------------------------------------------------- sequences


def _as_config(config: SynthConfig | str) -> SynthConfig:
    if isinstance(config, SynthConfig):
        return config
    try:
        return PRESETS[config]
    except KeyError:
        raise ValueError(f"unknown preset {config!r}, expected one of {sorted(PRESETS)}") from None


def _check_size(frames: int, height: int, width: int) -> None:
    if frames < 1 or height < 16 or width < 16:
        raise ValueError(f"expected frames >= 1 and frames of at least 16x16 px, got {frames} of {height}x{width}")


def _annotate(
    cfg: SynthConfig,
    objects: list[_Object],
    owner: np.ndarray,
    t: int,
    track_of: dict[int, int],
    detector: _Detector,
) -> tuple[TrackedInstances, list[tuple[np.ndarray, int, float, int]], dict[int, tuple[int, int, int, int]]]:
    """Ground truth, detections and boxes of frame ``t`` from its ``[H, W]`` owner map.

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
        if area >= cfg.gt_min_area:
            track_of.setdefault(k, len(track_of) + 1)
            masks.append(visible)
            ids.append(track_of[k])
            categories.append(obj.category)
        if k not in track_of:
            continue
        x0, y0, x1, y1 = boxes[track_of[k]] = obj.box(t)
        fraction = area / ((x1 - x0) * (y1 - y0))
        if area >= cfg.det_min_area and fraction >= cfg.det_min_visible:
            hit = detector.true(k, visible, fraction, obj.category)
            if hit is not None:
                found.append((*hit, track_of[k]))
    found.extend((*blob, 0) for blob in detector.false(t))
    if cfg.shuffle:
        found = [found[i] for i in detector.rng.permutation(len(found))]
    order = np.argsort(ids)
    gt = TrackedInstances(
        np.stack([masks[i] for i in order]) if masks else np.zeros((0, *owner.shape), bool),
        np.array(ids, np.int64)[order],
        np.array(categories, np.int64)[order],
        np.ones(len(ids), np.float32),
    )
    return gt, found, boxes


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
    cfg = _as_config(config)
    _check_size(frames, height, width)
    layout_rng, pixel_rng = np.random.default_rng([seed, index, 0]), np.random.default_rng([seed, index, 3])
    s = height / _REFERENCE_HEIGHT
    camera = np.round(_camera_path(layout_rng, cfg, frames, s)).astype(np.int64)
    camera -= camera.min(axis=0) - 2  # a 2-px margin to the background's edges
    scene = _Scene(frames, height, width, s, camera)
    objects = _make_objects(layout_rng, cfg, scene)
    bg_height, bg_width = int(camera[:, 1].max()) + height + 4, int(camera[:, 0].max()) + width + 4
    background = _background(pixel_rng, bg_height, bg_width, s)
    textures = [_texture(pixel_rng, obj.category, *obj.size) for obj in objects]
    detector = _Detector(np.random.default_rng([seed, index, 1]), cfg, scene)

    track_of: dict[int, int] = {}  # object index -> track id
    images, gts, detections, detection_tracks, boxes = [], [], [], [], []
    for t in range(frames):
        image, owner = _render(background, scene, objects, textures, t, pixel_rng, cfg.pixel_noise)
        gt, found, frame_boxes = _annotate(cfg, objects, owner, t, track_of, detector)
        images.append(image)
        gts.append(gt)
        detections.append(
            Detections(
                np.stack([f[0] for f in found]) if found else np.zeros((0, height, width), bool),
                np.array([f[1] for f in found], np.int64),
                np.array([f[2] for f in found], np.float32),
            )
        )
        detection_tracks.append(np.array([f[3] for f in found], np.int64))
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


# --------------------------------------------------------------------------- files


def _polygons(mask: np.ndarray) -> list[list[float]] | None:
    """COCO polygons that rasterise (pycocotools) exactly to ``mask``, or None (holes, odd shapes).

    The outline is traced on the mask upsampled 2x, so its vertices sit on pixel corners.
    """
    up = np.repeat(np.repeat(mask.astype(np.uint8), 2, axis=0), 2, axis=1)
    contours, hierarchy = cv2.findContours(up, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours or (hierarchy[0][:, 3] >= 0).any():
        return None
    polygons = [((c.reshape(-1, 2) + 0.5) / 2).ravel().tolist() for c in contours]
    if any(len(p) < 6 for p in polygons):
        return None
    h, w = mask.shape
    drawn = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polygons, h, w)))
    return polygons if np.array_equal(drawn.astype(bool), mask) else None


def _segmentation(mask: np.ndarray, encoding: str) -> dict | list:
    """``mask`` ``[H, W]`` as a COCO segmentation of the given encoding (polygons may fall back)."""
    if encoding == "polygon":
        polygons = _polygons(mask)
        if polygons is not None:
            return polygons
    if encoding == "rle_list":
        return rle.encode_uncompressed(mask)
    return rle.encode(mask)


def _coco_annotations(
    seq: SynthSequence, cfg: SynthConfig, rng: np.random.Generator, image_ids: list[int], first_id: int
) -> list[dict]:
    """COCO annotations of a sequence's detections, numbered from ``first_id``, encodings drawn by ``rng``."""
    weights = np.asarray(cfg.encodings, float) / sum(cfg.encodings)
    annotations = []
    for image_id, dets in zip(image_ids, seq.detections):
        for mask, category, score in zip(dets.masks, dets.category_ids, dets.scores):
            x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
            annotations.append(
                {
                    "id": first_id + len(annotations),
                    "image_id": image_id,
                    "category_id": int(category),
                    "segmentation": _segmentation(mask, str(rng.choice(_ENCODINGS, p=weights))),
                    "area": int(mask.sum()),
                    "bbox": [x, y, w, h],
                    "score": float(score),
                    "iscrowd": 0,
                }
            )
    return annotations


def _intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI-like ``[3, 3]`` K: fx = fy = 0.58 W (KITTI's 721 px at 1242 px), centred principal point."""
    f = 0.58 * width
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def _write_frames(folder: Path, seq: SynthSequence) -> list[str]:
    """Write the PNG frames and cam.txt of a sequence; returns the frame file names."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for t, image in enumerate(seq.images):
        names.append(f"{t:06d}.png")
        cv2.imwrite(str(folder / names[-1]), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), _PNG_FAST)
    h, w = seq.images[0].shape[:2]
    np.savetxt(folder / "cam.txt", _intrinsics(h, w), fmt="%.6f")
    return names


def _prepare(out: Path, overwrite: bool) -> None:
    """Create ``out``; remove (only with ``overwrite``) what an earlier :func:`generate` wrote there."""
    owned = [out / "input", out / "gt", out / "detections.json", out / "synth.json"]
    existing = [p for p in owned if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{out} already holds a synthetic dataset ({existing[0].name}); pass overwrite=True")
    for path in existing:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()
    out.mkdir(parents=True, exist_ok=True)


def generate(
    out: str | Path,
    *,
    preset: str = "noisy",
    sequences: int = 3,
    frames: int = 40,
    height: int = 256,
    width: int = 832,
    seed: int = 0,
    overwrite: bool = False,
    **overrides: Any,
) -> SynthInfo:
    """Write a synthetic dataset: frames, COCO-JSON detections, KITTI-MOTS ground truth.

    Args:
        out: output folder (layout in the module docstring).
        preset: starting config, one of ``clean``, ``noisy``, ``fast``, ``crowded``.
        sequences: number of sequences (``seq0000``...).
        frames: frames per sequence.
        height, width: frame size.
        seed: base seed; the same arguments give byte-identical files.
        overwrite: replace a synthetic dataset already in ``out`` (only the paths written here).
        **overrides: :class:`SynthConfig` fields replacing the preset's.

    Returns:
        What was written; also saved as ``OUT/synth.json``.

    Raises:
        ValueError: an unknown preset or config field, or an invalid value.
        FileExistsError: ``out`` already holds a dataset and ``overwrite`` is False.
    """
    known = {f.name for f in dataclasses.fields(SynthConfig)}
    if unknown := sorted(set(overrides) - known):
        raise ValueError(f"unknown SynthConfig fields {unknown}, expected some of {sorted(known)}")
    cfg = dataclasses.replace(_as_config(preset), **overrides)
    if sequences < 1:
        raise ValueError(f"expected at least 1 sequence, got {sequences}")
    _check_size(frames, height, width)
    out = Path(out)
    _prepare(out, overwrite)
    images, annotations, names = [], [], []
    stats = {"tracks": 0, "gt_masks": 0, "detections": 0, "false_detections": 0}
    for index in range(sequences):
        seq = render_sequence(cfg, frames=frames, height=height, width=width, seed=seed, index=index)
        names.append(seq.name)
        files = _write_frames(out / "input" / seq.name, seq)
        write_mots(out / "gt" / f"{seq.name}.txt", seq.gt)
        ids = list(range(len(images) + 1, len(images) + 1 + frames))
        images += [
            {"id": i, "file_name": f"{seq.name}/{f}", "height": height, "width": width} for i, f in zip(ids, files)
        ]
        rng = np.random.default_rng([seed, index, 2])
        annotations += _coco_annotations(seq, cfg, rng, ids, len(annotations) + 1)
        stats["tracks"] += len(seq.draw_order)
        stats["gt_masks"] += sum(len(g) for g in seq.gt)
        stats["detections"] += sum(len(d) for d in seq.detections)
        stats["false_detections"] += sum(int((d == 0).sum()) for d in seq.detection_tracks)
    categories = [{"id": i, "name": n} for i, n in sorted({**COCO_NAMES, **STATIC_COCO_NAMES}.items())]
    _write_json(out / "detections.json", {"images": images, "annotations": annotations, "categories": categories})
    info = SynthInfo(out, preset, seed, tuple(names), frames, height, width, cfg, stats)
    _write_json(
        out / "synth.json",
        {
            "preset": preset,
            "seed": seed,
            "sequences": sequences,
            "frames": frames,
            "height": height,
            "width": width,
            "names": names,
            "config": dataclasses.asdict(cfg),
            "stats": stats,
        },
        indent=2,
    )
    return info


def _write_json(path: Path, obj: Any, indent: int | None = None) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=indent, separators=None if indent else (",", ":")) + "\n")
    tmp.replace(path)
