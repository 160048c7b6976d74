"""Scene settings of the 2D videos, and the named presets (their detection noise is
:mod:`vis_annotate.synth.settings`).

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
aspect 0.22-0.35 (8-20 px wide), 40% pedestrians, 15% of cars parked (no speed of their own in
the world; like every object they still drift by the random acceleration and change scale, up to
some 20 px over 40 frames), random acceleration 0.15 px/f^2, scale change -0.4%..+0.8% per frame, bottom
edges in the lower 55% of the frame, sensor noise 2 grey levels, ground truth from 10 px,
detections from 25 px and 15% visible.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from vis_annotate.synth.settings import (
    CLEAN_DETECTIONS,
    DetectionNoise,
    Range,
    as_noise,
    check_ranges,
    store_tuples,
)

__all__ = ["SynthConfig", "CLEAN", "NOISY", "FAST", "CROWDED", "PRESETS", "as_config"]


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
        parked_fraction: share of cars with no speed of their own in the world (the random
            acceleration and the scale change still apply: these 2D scenes are not rigid; the
            3D *driving* presets' standing cars are).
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


NOISY = SynthConfig()
CLEAN = dataclasses.replace(NOISY, noise=CLEAN_DETECTIONS)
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
