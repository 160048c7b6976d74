"""Settings of the synthetic 3D driving scenes, and their named presets.

Lengths are metres, speeds metres per frame (10 frames/s as KITTI: 1 m/frame is 36 km/h), angles
degrees. The layout does not depend on the frame size.

================= ==================================================================================
preset            scene / detections
================= ==================================================================================
driving           camera 0.6-1.2 m/frame in one of 2 lanes per direction on a gently curving street
                  (bends of radius >= 250 m) lined with buildings, poles, parked cars (45% of the
                  bays); 1-3 cars ahead (half of them at the camera's speed), oncoming cars
                  (1 + 0.08/frame), 1-2 cars crossing at side streets, 0-1 turning in, 3-8
                  pedestrians (a quarter standing), 0-1 crossing the road; sensor noise 1 grey
                  level / detections as the 2D ``noisy`` preset (misses in runs, 1-px boundary
                  errors, car -> truck flips, false blobs)
driving-clean     as driving, no sensor noise / every detectable object once, exact masks
driving-dense     2-4 cars ahead, 1 + 0.15 oncoming/frame, 2-3 crossing, 1-2 turning, 70% of the
                  bays taken, 8-14 pedestrians, 1-2 crossing / as driving
driving-static    nothing moves: parked cars and standing pedestrians only (a rigid scene for
                  depth and ego-motion alone) / as driving
================= ==================================================================================
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from vis_annotate.synth.settings import (
    CLEAN_DETECTIONS,
    NOISY_DETECTIONS,
    DetectionNoise,
    Range,
    as_noise,
    check_ranges,
    store_tuples,
)

__all__ = ["DRIVING", "DRIVING_PRESETS", "DrivingConfig", "as_driving_config"]

Count = tuple[int, int]


@dataclass(frozen=True)
class DrivingConfig:
    """Scene, traffic and detection-noise parameters of a synthetic driving dataset.

    Ranges are ``(low, high)`` and sampled uniformly; counts are inclusive integer ranges.

    Attributes:
        camera_height: height of the camera above the road, m.
        camera_speed: camera speed at the first frame, m/frame.
        speed_jitter: std of the per-frame change of a vehicle's speed, m/frame^2 (speeds drift
            back towards their start).
        pitch_roll: amplitude of the camera's slow pitch and roll sway, degrees.
        curvature: largest curvature of each of the road's two superposed bends, 1/m.
        lanes: driving lanes per direction.
        lane_width, parking_width, sidewalk_width: widths of the street's bands, m.
        intersection_spacing: distance between side streets (10 m wide, crossing the street), m.
        building_width: building length along the street, m.
        building_depth: building depth away from the street, m.
        floors: number of floors of a building.
        floor_height: height of a floor, m.
        setback: distance of a building front behind the sidewalk, m.
        building_gap: share of buildings followed by a 1-4 m gap.
        pole_spacing: distance between street-light poles along each kerb, m.
        ahead: cars ahead of the camera in its direction, 7-40 m ahead at the start.
        ahead_same_speed: share of the cars ahead that keep the camera's speed (and lane or a
            parallel one): they barely move in the image, the infinite-depth case of self-supervised depth.
        lane_change: share of the other cars ahead that change lanes (their yaw changes).
        oncoming_rate: oncoming cars per frame (Poisson), plus one when it is not 0.
        crossing: cars crossing the street at side streets.
        turning: cars turning from a side street into the street.
        parked: share of the parking bays (every 6 m on both sides) with a car.
        car_speed: speed of moving cars at the start, m/frame.
        pedestrians: pedestrians on the sidewalks.
        standing: share of them that stand still.
        crossing_pedestrians: pedestrians crossing the street next to a side street.
        person_speed: walking speed, m/frame.
        pixel_noise: std of the Gaussian sensor noise, grey levels (independent per frame: the
            only appearance change between frames besides geometry; 0 switches it off).
        noise: what counts as ground truth and how the detector errs.
    """

    camera_height: float = 1.65
    camera_speed: Range = (0.6, 1.2)
    speed_jitter: float = 0.02
    pitch_roll: float = 0.3
    curvature: float = 0.002
    lanes: int = 2
    lane_width: float = 3.5
    parking_width: float = 2.3
    sidewalk_width: float = 3.0
    intersection_spacing: Range = (50.0, 120.0)
    building_width: Range = (8.0, 24.0)
    building_depth: Range = (8.0, 16.0)
    floors: Count = (2, 6)
    floor_height: Range = (2.9, 3.5)
    setback: Range = (0.0, 1.5)
    building_gap: float = 0.25
    pole_spacing: Range = (15.0, 30.0)
    ahead: Count = (1, 3)
    ahead_same_speed: float = 0.5
    lane_change: float = 0.3
    oncoming_rate: float = 0.08
    crossing: Count = (1, 2)
    turning: Count = (0, 1)
    parked: float = 0.45
    car_speed: Range = (0.6, 1.3)
    pedestrians: Count = (3, 8)
    standing: float = 0.25
    crossing_pedestrians: Count = (0, 1)
    person_speed: Range = (0.08, 0.16)
    pixel_noise: float = 1.0
    noise: DetectionNoise = field(default_factory=DetectionNoise)

    def __post_init__(self) -> None:
        store_tuples(self)
        object.__setattr__(self, "noise", as_noise(self.noise))
        check_ranges(self)
        for name in ("ahead_same_speed", "lane_change", "parked", "standing", "building_gap"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("speed_jitter", "pitch_roll", "curvature", "oncoming_rate", "pixel_noise"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("ahead", "crossing", "turning", "pedestrians", "crossing_pedestrians", "floors"):
            if min(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be a count range >= 0, got {getattr(self, name)}")
        if self.curvature > 0.01:
            raise ValueError(f"curvature must be at most 0.01 1/m (a 100 m radius), got {self.curvature}")
        if self.lanes < 1 or min(self.floors) < 1:
            raise ValueError(f"expected at least 1 lane and 1 floor, got lanes {self.lanes}, floors {self.floors}")
        for name in ("camera_height", "lane_width", "parking_width", "sidewalk_width"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("camera_speed", "intersection_spacing", "building_width", "building_depth", "floor_height"):
            if getattr(self, name)[0] <= 0:
                raise ValueError(f"{name} must be a range of values > 0, got {getattr(self, name)}")


DRIVING = DrivingConfig(noise=NOISY_DETECTIONS)
DRIVING_PRESETS: dict[str, DrivingConfig] = {
    "driving": DRIVING,
    "driving-clean": dataclasses.replace(DRIVING, pixel_noise=0.0, noise=CLEAN_DETECTIONS),
    "driving-dense": dataclasses.replace(
        DRIVING,
        ahead=(2, 4),
        oncoming_rate=0.15,
        crossing=(2, 3),
        turning=(1, 2),
        parked=0.7,
        pedestrians=(8, 14),
        crossing_pedestrians=(1, 2),
    ),
    "driving-static": dataclasses.replace(
        DRIVING,
        ahead=(0, 0),
        oncoming_rate=0.0,
        crossing=(0, 0),
        turning=(0, 0),
        standing=1.0,
        crossing_pedestrians=(0, 0),
    ),
}


def as_driving_config(config: DrivingConfig | str) -> DrivingConfig:
    """The config itself, or the driving preset of that name."""
    if isinstance(config, DrivingConfig):
        return config
    try:
        return DRIVING_PRESETS[config]
    except KeyError:
        raise ValueError(f"unknown driving preset {config!r}, expected one of {sorted(DRIVING_PRESETS)}") from None
