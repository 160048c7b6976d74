"""The layout of a synthetic driving sequence: road, camera path, buildings, poles and traffic.

Everything is placed in the map frame of :mod:`~vis_annotate.synth.driving.road` (ground ``y = 0``, y down)
from one random generator, in metres and frames, independent of the image size. Objects are boxes
whose frame has its origin at the box centre, x to the object's right, y down, z forward (a car's
heading); their size is ``(width, height, length)`` along (x, y, z).

Moving objects follow paths: lanes (cars ahead, some changing lanes; oncoming cars), straight
across the street at side streets (crossing cars and pedestrians), a quarter turn from a side street
into the street (turning cars), the sidewalks (pedestrians). A candidate whose footprint would
overlap the camera's car or an object already placed, in any frame, is drawn again (a few tries).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vis_annotate.synth.driving.presets import DrivingConfig
from vis_annotate.synth.driving.road import CrossSection, Path, Road, pose_matrix
from vis_annotate.synth.settings import CAR, PERSON

__all__ = ["Building", "Mover", "StreetLayout", "make_street"]

FACADE_STYLES = 6  # facade tiles per sequence (window bay and floor height each)
SIDE_STREET = 10.0  # m, width of the side streets at intersections
TRIES = 20  # draws of a moving object before it is left out
_BEHIND, _AHEAD = 60.0, 160.0  # m of street built behind the first and ahead of the last camera position
_EGO = (1.9, 4.6, -0.9)  # camera car width, length, and its centre's offset along the heading from the camera, m


@dataclass(frozen=True)
class Building:
    """A static box: a building or a pole.

    Attributes:
        T_map_o: ``[4, 4]`` pose (x across the street, z along it).
        size: ``(width, height, length)``, m.
        style: facade style index (buildings), -1 for a pole.
        brightness: factor on the facade's colours (1 for poles).
    """

    T_map_o: np.ndarray
    size: tuple[float, float, float]
    style: int
    brightness: float


@dataclass(frozen=True)
class Mover:
    """An object of the traffic (parked cars and standing pedestrians included).

    Attributes:
        category: COCO category id (car 3, person 1).
        kind: ``ahead``, ``oncoming``, ``crossing``, ``turning``, ``parked`` (cars), ``walking``,
            ``standing``, ``crossing`` (pedestrians).
        size: ``(width, height, length)``, m.
        T_map_o: ``[T, 4, 4]`` pose in each frame.
    """

    category: int
    kind: str
    size: tuple[float, float, float]
    T_map_o: np.ndarray


@dataclass(frozen=True)
class StreetLayout:
    """One sequence's street.

    Attributes:
        road: the centreline.
        section: the street's cross-section.
        T_map_c: ``[T, 4, 4]`` camera poses.
        buildings: static boxes (buildings and poles).
        facades: ``FACADE_STYLES`` ``(bay width, floor height)`` of the facade tiles, m.
        movers: the traffic.
        intersections: stations of the side streets, m.
    """

    road: Road
    section: CrossSection
    T_map_c: np.ndarray
    buildings: list[Building]
    facades: list[tuple[float, float]]
    movers: list[Mover]
    intersections: np.ndarray


def _distances(rng: np.random.Generator, frames: int, speed: tuple[float, float], jitter: float) -> np.ndarray:
    """``[frames]`` distance travelled since frame 0 at a speed drifting around its start value, m."""
    v0 = rng.uniform(*speed)
    v = np.empty(max(frames - 1, 0))
    v_t = v0
    for t in range(len(v)):
        v[t] = v_t
        v_t = float(np.clip(v_t + rng.normal(0.0, jitter) + 0.05 * (v0 - v_t), 0.5 * speed[0], 1.2 * speed[1]))
    return np.concatenate([[0.0], np.cumsum(v)])


def _sway(rng: np.random.Generator, frames: int, amplitude: float) -> np.ndarray:
    """``[frames]`` slow oscillation (two sines of 2-6 s periods) of the given amplitude."""
    t = np.arange(frames)
    periods, phases = rng.uniform(20, 60, 2), rng.uniform(0, 2 * np.pi, 2)
    return amplitude / 2 * np.sin(2 * np.pi * t[:, None] / periods + phases).sum(1)


def _rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """``[T, 4, 4]`` rotations by ``angle`` (``[T]``, rad) about the x (0) or z (2) axis."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.tile(np.eye(4), (len(angle), 1, 1))
    i, j = (1, 2) if axis == 0 else (0, 1)
    R[:, i, i], R[:, i, j], R[:, j, i], R[:, j, j] = c, -s, s, c
    return R


def _footprint(T: np.ndarray, size: tuple[float, float, float], margin: float = 0.3) -> tuple[np.ndarray, ...]:
    """Ground rectangle per frame: centre ``x, z [T]``, axes ``[T, 2]`` (object x and z), half extents."""
    x_axis = np.stack([T[:, 0, 0], T[:, 2, 0]], 1)
    z_axis = np.stack([T[:, 0, 2], T[:, 2, 2]], 1)
    return T[:, 0, 3], T[:, 2, 3], x_axis, z_axis, size[0] / 2 + margin, size[2] / 2 + margin


def _overlap(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> np.ndarray:
    """``[T]`` bool: the two footprints overlap (separating-axis test on the 4 axes)."""
    ax, az, au, av, aw, al = a
    bx, bz, bu, bv, bw, bl = b
    d = np.stack([bx - ax, bz - az], 1)
    separated = np.zeros(len(d), bool)
    for n in (au, av, bu, bv):
        reach_a = aw * np.abs((au * n).sum(1)) + al * np.abs((av * n).sum(1))
        reach_b = bw * np.abs((bu * n).sum(1)) + bl * np.abs((bv * n).sum(1))
        separated |= np.abs((d * n).sum(1)) > reach_a + reach_b
    return ~separated


def _fillet(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, radius: float, step: float = 0.25) -> np.ndarray:
    """``[n, 2]`` polyline from ``p0`` to ``p2`` through the corner ``p1``, rounded by a circular arc."""
    a, b = (p0 - p1) / np.linalg.norm(p0 - p1), (p2 - p1) / np.linalg.norm(p2 - p1)
    half = np.arccos(np.clip(a @ b, -1, 1)) / 2
    back = radius / np.tan(half)  # distance of the arc's ends from the corner
    start, end = p1 + a * back, p1 + b * back
    centre = p1 + (a + b) / np.linalg.norm(a + b) * radius / np.sin(half)
    angles = np.unwrap([np.arctan2(*(start - centre)[::-1]), np.arctan2(*(end - centre)[::-1])])
    sweep = np.linspace(angles[0], angles[1], max(int(abs(angles[1] - angles[0]) * radius / step), 2))
    arc = centre + radius * np.stack([np.cos(sweep), np.sin(sweep)], 1)

    def line(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        n = max(int(np.linalg.norm(v - u) / step), 1)
        return u + (v - u) * np.linspace(0, 1, n, endpoint=False)[:, None]

    return np.concatenate([line(p0, start), arc, line(end, p2)[1:], p2[None]])


class _Street:
    """Builds a :class:`StreetLayout` (see :func:`make_street`)."""

    def __init__(self, rng: np.random.Generator, cfg: DrivingConfig, frames: int):
        self.rng, self.cfg, self.frames = rng, cfg, frames
        self.section = CrossSection(cfg.lanes, cfg.lane_width, cfg.parking_width, sidewalk_width=cfg.sidewalk_width)
        self.camera_distance = _distances(rng, frames, cfg.camera_speed, cfg.speed_jitter)
        self.start, self.end = -_BEHIND, float(self.camera_distance[-1]) + _AHEAD
        # Lanes are paths over these stations: distance d along a lane is about station - stations[0].
        self.stations = np.arange(self.start - 50, self.end + 150, 0.5)
        bends = 2
        self.road = Road(
            rng.uniform(-1, 1, bends) * cfg.curvature,
            rng.uniform(120, 400, bends),
            rng.uniform(0, 2 * np.pi, bends),
            self.stations[0] - 50,
            self.stations[-1] + 50,
        )
        self.camera_lane = self.section.lane_centre(int(rng.integers(cfg.lanes)))
        self.camera_path = self._lane_path(self.camera_lane)
        self.camera_along = self.camera_distance - self.stations[0]  # [T] along the lane paths
        x, z, heading = self.camera_path.at(self.camera_along)
        sway = np.radians(cfg.pitch_roll)
        pitch, roll = _sway(rng, frames, sway), _sway(rng, frames, sway)
        self.T_map_c = pose_matrix(x, -cfg.camera_height, z, heading) @ _rotation(0, pitch) @ _rotation(2, roll)
        self.intersections = self._intersections()
        ego_T = pose_matrix(x + _EGO[2] * np.sin(heading), 0.0, z + _EGO[2] * np.cos(heading), heading)
        self.obstacles = [_footprint(ego_T, (_EGO[0], 1.5, _EGO[1]))]
        self.movers: list[Mover] = []

    # ------------------------------------------------------------------ static street

    def _lane_path(self, lateral: float | np.ndarray, reverse: bool = False) -> Path:
        """The path at ``lateral`` (a number or ``[len(stations)]``) over :attr:`stations`, reversed
        (distance about ``stations[-1] - station``) if ``reverse``."""
        station, lateral = self.stations, np.broadcast_to(lateral, self.stations.shape)
        if reverse:
            station, lateral = station[::-1], lateral[::-1]
        return Path.on_road(self.road, station, lateral)

    def _along(self, station: np.ndarray, reverse: bool = False) -> np.ndarray:
        """Distance along a lane path (:meth:`_lane_path`) of a station."""
        return self.stations[-1] - station if reverse else station - self.stations[0]

    def _intersections(self) -> np.ndarray:
        first = self.rng.uniform(20, 60)
        ahead = [first]
        while ahead[-1] < self.end:
            ahead.append(ahead[-1] + self.rng.uniform(*self.cfg.intersection_spacing))
        behind = [first - self.rng.uniform(*self.cfg.intersection_spacing)]
        while behind[-1] > self.start:
            behind.append(behind[-1] - self.rng.uniform(*self.cfg.intersection_spacing))
        return np.array(sorted(behind + ahead))

    def _free(self, station: float, reach: float) -> bool:
        """No side street within ``reach`` m (plus its half width) of ``station``."""
        return bool(np.all(np.abs(self.intersections - station) > SIDE_STREET / 2 + reach))

    def buildings(self) -> tuple[list[Building], list[tuple[float, float]]]:
        cfg, rng, road, section = self.cfg, self.rng, self.road, self.section
        facades = [(rng.uniform(2.4, 3.6), rng.uniform(*cfg.floor_height)) for _ in range(FACADE_STYLES)]
        boxes = []
        for side in (-1, 1):
            station = self.start
            while station < self.end:
                blocked = self.intersections[np.abs(self.intersections - station) < SIDE_STREET / 2 + 0.5]
                after = float(blocked.max()) + SIDE_STREET / 2 + 0.5 if blocked.size else station
                # Rounding can leave the station just past a side street "within reach" of it
                # again (65.435 - 59.935 < 5.5): it is past, and the next building starts there.
                if after > station:
                    station = after
                    continue
                following = self.intersections[self.intersections > station]
                room = float(following[0]) - SIDE_STREET / 2 - station if following.size else np.inf
                width = min(rng.uniform(*cfg.building_width), room)
                style = int(rng.integers(FACADE_STYLES))
                floors = int(rng.integers(cfg.floors[0], cfg.floors[1] + 1))
                depth, setback = rng.uniform(*cfg.building_depth), rng.uniform(*cfg.setback)
                height = floors * facades[style][1]
                brightness = rng.uniform(0.8, 1.15)
                if width >= 3.0:
                    centre = station + width / 2
                    x, z = road.to_map(centre, side * (section.half_width + setback + depth / 2))
                    heading = road.centre(centre)[2]
                    boxes.append(
                        Building(pose_matrix(x, -height / 2, z, heading)[0], (depth, height, width), style, brightness)
                    )
                station += width + (rng.uniform(1, 4) if rng.random() < cfg.building_gap else 0.0)
        poles = []
        for side in (-1, 1):
            station = self.start + rng.uniform(0, cfg.pole_spacing[1])
            while station < self.end:
                if self._free(station, 1.0):
                    height = rng.uniform(4.0, 6.0)
                    x, z = road.to_map(station, side * (section.kerb + section.kerb_width + 0.3))
                    T = pose_matrix(x, -height / 2, z, road.centre(station)[2])
                    poles.append(Building(T[0], (0.14, height, 0.14), -1, 1.0))
                    self.obstacles.append(_footprint(T, (0.14, height, 0.14), margin=0.1))
                station += rng.uniform(*cfg.pole_spacing)
        return boxes + poles, facades

    # ------------------------------------------------------------------ traffic

    def _car_size(self) -> tuple[float, float, float]:
        if self.rng.random() < 0.15:  # vans
            return self.rng.uniform(1.9, 2.05), self.rng.uniform(1.9, 2.3), self.rng.uniform(4.8, 5.6)
        return self.rng.uniform(1.7, 1.95), self.rng.uniform(1.38, 1.6), self.rng.uniform(3.8, 4.9)

    def _person_size(self) -> tuple[float, float, float]:
        return self.rng.uniform(0.45, 0.6), self.rng.uniform(1.55, 1.92), self.rng.uniform(0.25, 0.35)

    def _place(self, category: int, kind: str, size: tuple[float, float, float], path: Path, d: np.ndarray) -> bool:
        """Add the object at distances ``d [T]`` along ``path`` unless it would collide; True if added."""
        x, z, heading = path.at(d)
        T = pose_matrix(x, -size[1] / 2, z, heading)
        footprint = _footprint(T, size, margin=0.3 if category == CAR else 0.1)
        if any(_overlap(footprint, other).any() for other in self.obstacles):
            return False
        self.obstacles.append(footprint)
        self.movers.append(Mover(category, kind, size, T))
        return True

    def _moving(self, speed: tuple[float, float], frames: int | None = None) -> np.ndarray:
        return _distances(self.rng, frames or self.frames, speed, self.cfg.speed_jitter)

    def parked(self) -> None:
        section, rng = self.section, self.rng
        first, last = self.camera_distance[0] - 20, self.camera_distance[-1] + 80
        for side in (-1, 1):
            for station in np.arange(np.floor(first / 6) * 6 + 3, last, 6.0):
                if rng.random() >= self.cfg.parked or not self._free(station, 4.0):
                    continue
                size = self._car_size()
                lateral = side * (section.road_edge + section.parking_width / 2)
                station = station + rng.uniform(-0.4, 0.4)
                facing = 1.0 if rng.random() < 0.8 else -1.0  # mostly facing the traffic of their side
                heading = self.road.centre(station)[2] + (0.0 if side * facing > 0 else np.pi) + rng.normal(0, 0.02)
                x, z = self.road.to_map(station, lateral)
                T = np.repeat(pose_matrix(x, -size[1] / 2, z, heading), self.frames, 0)
                self.obstacles.append(_footprint(T, size))
                self.movers.append(Mover(CAR, "parked", size, T))

    def ahead(self) -> None:
        cfg, rng, section = self.cfg, self.rng, self.section
        for _ in range(int(rng.integers(cfg.ahead[0], cfg.ahead[1] + 1))):
            for _ in range(TRIES):
                size = self._car_size()
                gap = rng.uniform(7.0, 40.0) + size[2] / 2
                lane = int(rng.integers(cfg.lanes))
                lateral = section.lane_centre(lane)
                if rng.random() < cfg.ahead_same_speed:
                    path = self.camera_path if lateral == self.camera_lane else self._lane_path(lateral)
                    d = self.camera_along + gap
                else:
                    if cfg.lanes > 1 and rng.random() < cfg.lane_change:
                        other = section.lane_centre(int(rng.choice([k for k in range(cfg.lanes) if k != lane])))
                        begin = self.camera_distance[0] + gap + rng.uniform(5.0, 30.0)
                        blend = np.clip((self.stations - begin) / rng.uniform(30.0, 50.0), 0, 1)
                        lateral = lateral + (other - lateral) * blend * blend * (3 - 2 * blend)  # smoothstep
                    path = self._lane_path(lateral)
                    d = self.camera_along[0] + gap + self._moving(cfg.car_speed)
                if self._place(CAR, "ahead", size, path, d):
                    break

    def _timed(self, at: float, when: float, speed: tuple[float, float]) -> np.ndarray:
        """Distances ``[T]`` along a path at a drifting speed (drawn from ``speed``) that pass ``at`` at
        frame ``when`` (fractional, up to ``2 T``)."""
        horizon = 2 * self.frames
        moved = self._moving(speed, horizon)
        return at + moved[: self.frames] - np.interp(when, np.arange(horizon), moved)

    def oncoming(self) -> None:
        cfg, rng = self.cfg, self.rng
        count = int(rng.poisson(cfg.oncoming_rate * self.frames)) + 1 if cfg.oncoming_rate > 0 else 0
        for _ in range(count):
            for _ in range(TRIES):
                size = self._car_size()
                path = self._lane_path(-self.section.lane_centre(int(rng.integers(cfg.lanes))), reverse=True)
                # When it passes the camera (after the last frame: the camera's last place).
                passing = rng.uniform(0.1, 1.6) * self.frames
                camera = np.interp(passing, np.arange(self.frames), self.camera_distance)
                d = self._timed(self._along(camera, reverse=True), passing, cfg.car_speed)
                if self._place(CAR, "oncoming", size, path, d):
                    break

    def _near_intersection(self) -> float | None:
        """A side street the camera sees during the sequence, or None."""
        near = self.intersections[
            (self.intersections > self.camera_distance[0] + 12) & (self.intersections < self.camera_distance[-1] + 70)
        ]
        return float(self.rng.choice(near)) if near.size else None

    def crossing(self) -> None:
        cfg, rng = self.cfg, self.rng
        for _ in range(int(rng.integers(cfg.crossing[0], cfg.crossing[1] + 1))):
            for _ in range(TRIES):
                station = self._near_intersection()
                if station is None:
                    return
                direction = rng.choice([-1.0, 1.0])  # +1: towards +lateral (left to right)
                lateral = np.arange(-40.0, 40.0, 0.5) * direction
                path = Path.on_road(self.road, np.full(lateral.shape, station - direction * 1.75), lateral)
                size = self._car_size()
                d = self._timed(40.0, rng.uniform(0, self.frames), cfg.car_speed)  # in the middle at some frame
                if self._place(CAR, "crossing", size, path, d):
                    break

    def turning(self) -> None:
        cfg, rng, section = self.cfg, self.rng, self.section
        for _ in range(int(rng.integers(cfg.turning[0], cfg.turning[1] + 1))):
            for _ in range(TRIES):
                station = self._near_intersection()
                if station is None:
                    return
                side = rng.choice([-1.0, 1.0])  # the side street it comes from
                right = rng.random() < 0.6
                out = side if right else -side  # direction along the street afterwards
                lane = out * section.lane_centre(cfg.lanes - 1 if right else 0)
                lane_in = station + side * 1.75
                corner = np.array([lane_in, lane])
                points = _fillet(
                    np.array([lane_in, side * 40.0]), corner, corner + [out * 100.0, 0.0], rng.uniform(5.0, 8.0)
                )
                path = Path.on_road(self.road, points[:, 0], points[:, 1])
                d = self._timed(abs(side * 40.0 - lane), rng.uniform(0, self.frames), cfg.car_speed)  # at the corner
                if self._place(CAR, "turning", self._car_size(), path, d):
                    break

    def pedestrians(self) -> None:
        cfg, rng, section = self.cfg, self.rng, self.section
        walk = section.kerb + section.kerb_width
        for _ in range(int(rng.integers(cfg.pedestrians[0], cfg.pedestrians[1] + 1))):
            for _ in range(TRIES):
                side, direction = rng.choice([-1.0, 1.0], 2)
                lateral = side * (walk + rng.uniform(0.5, section.sidewalk_width - 0.5))
                standing = rng.random() < cfg.standing
                station = rng.uniform(self.camera_distance[0] + 5, self.camera_distance[-1] + 50)
                path = self._lane_path(lateral, reverse=direction < 0)
                at = self._along(station, reverse=direction < 0)
                d = np.full(self.frames, at) if standing else at + self._moving(cfg.person_speed)
                if self._place(PERSON, "standing" if standing else "walking", self._person_size(), path, d):
                    break
        for _ in range(int(rng.integers(cfg.crossing_pedestrians[0], cfg.crossing_pedestrians[1] + 1))):
            for _ in range(TRIES):
                station = self._near_intersection()
                if station is None:
                    return
                direction = rng.choice([-1.0, 1.0])
                lateral = np.arange(-section.half_width, section.half_width, 0.25) * direction
                # In the mouth of the side street, which takes them on beyond the sidewalk.
                path = Path.on_road(self.road, np.full(lateral.shape, station - SIDE_STREET / 2 + 1.0), lateral)
                d = self._timed(section.half_width, rng.uniform(0, self.frames), cfg.person_speed)
                if self._place(PERSON, "crossing", self._person_size(), path, d):
                    break


def make_street(rng: np.random.Generator, cfg: DrivingConfig, frames: int) -> StreetLayout:
    """The street of one sequence of ``frames`` frames, drawn from ``rng``."""
    street = _Street(rng, cfg, frames)
    buildings, facades = street.buildings()
    street.parked()
    street.ahead()
    street.oncoming()
    street.crossing()
    street.turning()
    street.pedestrians()
    return StreetLayout(
        street.road, street.section, street.T_map_c, buildings, facades, street.movers, street.intersections
    )
