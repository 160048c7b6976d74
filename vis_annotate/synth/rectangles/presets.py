"""Scene and detection-noise settings of the synthetic videos, and the named presets.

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
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "DetectionNoise",
    "SynthConfig",
    "CLEAN",
    "NOISY",
    "FAST",
    "CROWDED",
    "PRESETS",
    "STATIC_COCO_NAMES",
    "as_config",
    "as_noise",
]

PERSON, BICYCLE, CAR, TRUCK = 1, 2, 3, 8
#: COCO ids (not moving classes) that some false blobs carry; an importer should drop them.
STATIC_COCO_NAMES: dict[int, str] = {10: "traffic light", 11: "fire hydrant", 13: "stop sign", 15: "bench"}
FALSE_MOVING_IDS = (PERSON, BICYCLE, CAR, TRUCK)
REFERENCE_HEIGHT = 256
MAX_OBJECTS = 999  # KITTI-MOTS track ids are 1..999

Range = tuple[float, float]


def store_tuples(config: object) -> None:
    """Store the list values of a frozen dataclass as tuples (JSON gives lists)."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, list):
            object.__setattr__(config, f.name, tuple(value))


def check_ranges(config: object, *, skip: tuple[str, ...] = ()) -> None:
    """Every tuple field of ``config`` (but ``skip``) must be a ``(low, high)`` range with low <= high."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, tuple) and f.name not in skip:
            if len(value) != 2 or not value[0] <= value[1]:
                raise ValueError(f"{f.name} must be a (low, high) range with low <= high, got {value}")


@dataclass(frozen=True)
class DetectionNoise:
    """What counts as ground truth, and how the simulated segmenter errs (2D and 3D scenes alike).

    Attributes:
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
        shuffle: shuffle the detections of a frame (else true ones in object order, then false).
        encodings: weights of the segmentation encodings written to ``detections.json``:
            compressed RLE, uncompressed RLE, polygons (masks with holes fall back to RLE).
    """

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
        store_tuples(self)
        check_ranges(self, skip=("encodings",))
        for name in ("det_min_visible", "boundary_rate", "false_moving", "flip_rate"):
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
        for name in ("false_rate", "score_noise", "gt_min_area"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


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
        noise: what counts as ground truth and how the simulated segmenter errs (a dict, as in
            ``synth.json``, becomes a :class:`DetectionNoise`).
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
    noise: DetectionNoise = field(default_factory=DetectionNoise)

    def __post_init__(self) -> None:
        store_tuples(self)
        object.__setattr__(self, "noise", as_noise(self.noise))
        check_ranges(self)
        for name in ("leaving_fraction", "person_fraction", "parked_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("spawn_rate", "accel", "pan_jitter", "pan_vertical", "pixel_noise", "crossings"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


def as_noise(noise: DetectionNoise | dict[str, Any]) -> DetectionNoise:
    """``noise`` itself, or the :class:`DetectionNoise` of its fields (a dict, as ``synth.json`` holds it)."""
    return noise if isinstance(noise, DetectionNoise) else DetectionNoise(**noise)


NOISY = SynthConfig()
CLEAN = dataclasses.replace(
    NOISY,
    noise=DetectionNoise(
        miss_rate=0.0,
        boundary_rate=0.0,
        false_rate=0.0,
        score_noise=0.0,
        flip_rate=0.0,
        shuffle=False,
        encodings=(1.0, 1.0, 1.0),
    ),
)
FAST = dataclasses.replace(
    NOISY,
    pan_speed=(2.0, 8.0),
    car_speed=(8.0, 25.0),
    person_speed=(5.0, 15.0),
    noise=DetectionNoise(miss_rate=0.05),
)
CROWDED = dataclasses.replace(NOISY, initial_objects=(8, 12), spawn_rate=0.3, crossings=4)
PRESETS: dict[str, SynthConfig] = {"clean": CLEAN, "noisy": NOISY, "fast": FAST, "crowded": CROWDED}


def as_config(config: SynthConfig | str) -> SynthConfig:
    """The config itself, or the preset of that name."""
    if isinstance(config, SynthConfig):
        return config
    try:
        return PRESETS[config]
    except KeyError:
        raise ValueError(f"unknown preset {config!r}, expected one of {sorted(PRESETS)}") from None
