"""What the 2D rectangles and the 3D driving scenes share: COCO class ids, the reference frame
height, range checks of settings, and the detection noise (:class:`DetectionNoise`, the clean and
noisy detectors of the presets)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = [
    "PERSON",
    "BICYCLE",
    "CAR",
    "TRUCK",
    "REFERENCE_HEIGHT",
    "MAX_OBJECTS",
    "Range",
    "DetectionNoise",
    "CLEAN_DETECTIONS",
    "NOISY_DETECTIONS",
    "STATIC_COCO_NAMES",
    "as_noise",
    "check_ranges",
    "store_tuples",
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


def as_noise(noise: DetectionNoise | dict[str, Any]) -> DetectionNoise:
    """``noise`` itself, or the :class:`DetectionNoise` of its fields (a dict, as ``synth.json`` holds it)."""
    return noise if isinstance(noise, DetectionNoise) else DetectionNoise(**noise)


#: The detector of the ``noisy`` presets (the defaults).
NOISY_DETECTIONS = DetectionNoise()
#: The detector of the ``clean`` presets: nothing dropped or altered.
CLEAN_DETECTIONS = DetectionNoise(
    miss_rate=0.0,
    boundary_rate=0.0,
    false_rate=0.0,
    score_noise=0.0,
    flip_rate=0.0,
    shuffle=False,
    encodings=(1.0, 1.0, 1.0),
)
