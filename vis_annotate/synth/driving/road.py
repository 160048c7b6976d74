"""The road of a driving scene: a gently curving centreline with curvilinear (station, lateral)
coordinates, its cross-section, and the paths that cars, pedestrians and the camera follow.

The map frame has OpenCV axes on the ground: x right, y down, z forward at the road's start; the
ground is the plane ``y = 0``. A point of the road is given by its *station* ``s`` (arclength along
the centreline, m) and its *lateral* offset ``l`` (m, positive to the right of the direction of
increasing station). Traffic keeps right: the lanes in the direction of increasing station lie at
``l > 0``, the oncoming ones at ``l < 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CrossSection", "Path", "Road", "pose_matrix"]


def pose_matrix(x: np.ndarray, y: np.ndarray, z: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """``[T, 4, 4]`` poses at ``(x, y, z)`` turned by ``heading`` about the y axis (0: facing +z, pi/2: +x).

    All arguments are ``[T]`` or broadcast to it (numbers give ``T = 1``).
    """
    x, y, z, heading = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, np.float64)) for a in (x, y, z, heading)))
    T = np.zeros((*x.shape, 4, 4))
    c, s = np.cos(heading), np.sin(heading)
    T[..., 0, 0], T[..., 0, 2], T[..., 2, 0], T[..., 2, 2] = c, s, -s, c
    T[..., 1, 1] = T[..., 3, 3] = 1.0
    T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] = x, y, z
    return T


@dataclass(frozen=True)
class CrossSection:
    """Lateral layout of the street, symmetric about the centreline (all widths in m).

    From the centre outwards on each side: ``lanes`` driving lanes, a parking strip, a kerb, a
    sidewalk; building fronts start at :attr:`half_width` plus their setback.
    """

    lanes: int = 2
    lane_width: float = 3.5
    parking_width: float = 2.3
    kerb_width: float = 0.2
    sidewalk_width: float = 3.0

    @property
    def road_edge(self) -> float:
        """Lateral offset of the outer edge of the driving lanes."""
        return self.lanes * self.lane_width

    @property
    def kerb(self) -> float:
        """Lateral offset of the inner edge of the kerb (the end of the parking strip)."""
        return self.road_edge + self.parking_width

    @property
    def half_width(self) -> float:
        """Lateral offset of the outer edge of the sidewalk."""
        return self.kerb + self.kerb_width + self.sidewalk_width

    def lane_centre(self, lane: int) -> float:
        """Lateral offset of a lane's centre: lanes 0..n-1 to the right, -1..-n oncoming."""
        return (lane + 0.5) * self.lane_width


class Road:
    """A centreline of smoothly varying curvature ``k(s) = sum_i a_i sin(2 pi s / L_i + phi_i)``.

    Heading ``psi(s)`` (0 along +z, positive towards +x) is its integral from ``psi(0) = 0``; the
    centreline ``C(s) = int (sin psi, cos psi) ds`` starts at the map origin. Tables at ``step``
    m cover stations ``[start, end]``; the headings stay well below 90 degrees, so z grows with the
    station and a map point finds its station from its z.

    Args:
        amplitudes: ``[n]`` curvature amplitudes ``a_i``, 1/m.
        wavelengths: ``[n]`` wavelengths ``L_i``, m.
        phases: ``[n]`` phases ``phi_i``, rad.
        start, end: station range of the tables, m.
        step: table spacing, m.
    """

    def __init__(
        self,
        amplitudes: np.ndarray,
        wavelengths: np.ndarray,
        phases: np.ndarray,
        start: float,
        end: float,
        step: float = 0.5,
    ):
        a, L, phi = (np.asarray(v, np.float64)[:, None] for v in (amplitudes, wavelengths, phases))
        self.station = np.arange(start, end + step, step)
        w = 2 * np.pi / L
        # psi = int_0^s k: closed form of the sum of sines.
        self.heading = ((a / w) * (np.cos(phi) - np.cos(w * self.station + phi))).sum(0)
        if np.abs(self.heading).max() >= np.pi / 3:
            raise ValueError(f"road curvature too strong: heading reaches {np.degrees(self.heading).max():.0f} deg")
        sin, cos = np.sin(self.heading), np.cos(self.heading)
        steps = np.diff(self.station)
        x = np.concatenate([[0.0], np.cumsum((sin[1:] + sin[:-1]) / 2 * steps)])
        z = np.concatenate([[0.0], np.cumsum((cos[1:] + cos[:-1]) / 2 * steps)])
        self.x, self.z = x - np.interp(0.0, self.station, x), z - np.interp(0.0, self.station, z)  # C(0) = 0

    def centre(self, station: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, z, heading)`` of the centreline at ``station`` (any shape)."""
        return (
            np.interp(station, self.station, self.x),
            np.interp(station, self.station, self.z),
            np.interp(station, self.station, self.heading),
        )

    def to_map(self, station: np.ndarray, lateral: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map ``(x, z)`` of road points ``C(s) + l n(s)``, ``n = (cos psi, -sin psi)`` the right normal."""
        x, z, psi = self.centre(station)
        return x + lateral * np.cos(psi), z - lateral * np.sin(psi)

    def to_road(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(station, lateral)`` of map points: the inverse of :meth:`to_map`.

        Start from the centreline point at the same z, then step once along the tangent there
        (a Gauss-Newton step): millimetres off on this module's gentle roads, and a fixed function
        of the point, so that textures looked up by it stay anchored to the ground.
        """
        station = np.interp(z, self.z, self.station)
        for _ in range(2):
            cx, cz, psi = self.centre(station)
            dx, dz = x - cx, z - cz
            sin, cos = np.sin(psi), np.cos(psi)
            station = station + dx * sin + dz * cos
        return station, dx * cos - dz * sin


class Path:
    """A path on the ground, as a dense polyline in the map frame; poses by distance along it.

    Beyond its ends the path continues straight along its end directions.

    Args:
        x, z: ``[n]`` (n >= 2) map coordinates of the polyline's vertices, distinct consecutive points.
    """

    def __init__(self, x: np.ndarray, z: np.ndarray):
        self.x, self.z = np.asarray(x, np.float64), np.asarray(z, np.float64)
        steps = np.hypot(np.diff(self.x), np.diff(self.z))
        self.distance = np.concatenate([[0.0], np.cumsum(steps)])
        gx, gz = np.gradient(self.x, self.distance), np.gradient(self.z, self.distance)
        self.heading = np.unwrap(np.arctan2(gx, gz))

    @classmethod
    def on_road(cls, road: Road, station: np.ndarray, lateral: np.ndarray) -> Path:
        """The path through road points ``(station, lateral)`` (``[n]`` each)."""
        return cls(*road.to_map(station, lateral))

    @property
    def length(self) -> float:
        return float(self.distance[-1])

    def at(self, distance: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, z, heading)`` at ``distance`` (``[T]``, m from the first vertex)."""
        d = np.asarray(distance, np.float64)
        heading = np.interp(d, self.distance, self.heading)
        x, z = np.interp(d, self.distance, self.x), np.interp(d, self.distance, self.z)
        before, after = d < 0, d > self.length  # straight on past the ends
        x = np.where(before, self.x[0] + d * np.sin(self.heading[0]), x)
        z = np.where(before, self.z[0] + d * np.cos(self.heading[0]), z)
        beyond = d - self.length
        x = np.where(after, self.x[-1] + beyond * np.sin(self.heading[-1]), x)
        z = np.where(after, self.z[-1] + beyond * np.cos(self.heading[-1]), z)
        return x, z, heading
