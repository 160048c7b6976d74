"""The tracker on scenes with perspective: objects that grow or shrink many times over in their track.

A :class:`Car` is a fronto-parallel rectangle moving at constant velocity in the camera's frame; a
pinhole camera (focal ``F`` pixels, principal point the frame centre) images it, so its image is a
box scaled by ``Z(t) / Z(t + 1)`` a frame about the principal point, plus a shift. The flows are
exact on the cars and zero on the static background, or zero everywhere where a test says the flow
missed the cars (as DIS does on a near, fast-growing car).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.instances import Detections
from vis_annotate.track import TrackerConfig, track_sequence

CAR = 3
H, W, F = 400, 640, 500.0


@dataclass(frozen=True)
class Car:
    """A ``width x height`` metre rectangle centred at (x, y, z) metres in the camera's frame at frame
    0, moving by (vx, vz) metres a frame; larger ``z`` is farther."""

    x: float
    z: float
    vz: float
    vx: float = 0.0
    y: float = 0.0
    width: float = 1.8
    height: float = 1.5

    def at(self, t: int) -> tuple[float, float, float]:
        return self.x + self.vx * t, self.y, self.z + self.vz * t

    def box(self, t: int) -> tuple[float, float, float, float]:
        """Image box (u0, u1, v0, v1) at frame t, in pixels."""
        x, y, z = self.at(t)
        cu, cv = (W - 1) / 2, (H - 1) / 2
        return (
            cu + F * (x - self.width / 2) / z,
            cu + F * (x + self.width / 2) / z,
            cv + F * (y - self.height / 2) / z,
            cv + F * (y + self.height / 2) / z,
        )

    def mask(self, t: int) -> np.ndarray:
        u0, u1, v0, v1 = self.box(t)
        m = np.zeros((H, W), bool)
        m[max(int(round(v0)), 0) : max(int(round(v1)), 0), max(int(round(u0)), 0) : max(int(round(u1)), 0)] = True
        return m

    def flow(self, t: int, dt: int) -> np.ndarray:
        """``[H, W, 2]`` flow of every pixel of the car's plane from frame t to t + dt."""
        (x0, _, z0), (x1, _, z1) = self.at(t), self.at(t + dt)
        cu, cv = (W - 1) / 2, (H - 1) / 2
        v, u = np.mgrid[0:H, 0:W].astype(np.float32)
        s = z0 / z1  # the plane's image scales by s about the principal point and shifts with x
        return np.stack([(u - cu) * (s - 1) + F * (x1 - x0) / z1, (v - cv) * (s - 1)], axis=-1)


@dataclass
class PerspectiveScene:
    frames: int
    cars: list[Car]

    def visible(self, t: int) -> list[np.ndarray]:
        """Visible masks at frame t: a nearer car hides a farther one."""
        masks = [c.mask(t) for c in self.cars]
        depth = [c.at(t)[2] for c in self.cars]
        out = []
        for m, d in zip(masks, depth):
            nearer = [o for o, e in zip(masks, depth) if e < d]
            out.append(m & ~np.any(nearer, axis=0) if nearer else m)
        return out

    def detections(self, t: int, drop: set[int] = frozenset()) -> Detections:
        masks = [m for i, m in enumerate(self.visible(t)) if i not in drop and m.sum() >= 25]
        if not masks:
            return Detections.empty(H, W)
        return Detections(np.stack(masks), np.full(len(masks), CAR, np.int64), np.full(len(masks), 0.9, np.float32))

    def _flow(self, t: int, dt: int) -> np.ndarray:
        f = np.zeros((H, W, 2), np.float32)
        for car, m in zip(self.cars, self.visible(t)):
            f[m] = car.flow(t, dt)[m]
        return f

    def flows(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f, b = self._flow(t, 1), self._flow(t + 1, -1)
        return f, b, non_occluded(b, f)


def heights(scene: PerspectiveScene, i: int) -> list[float]:
    return [scene.cars[i].box(t)[3] - scene.cars[i].box(t)[2] for t in range(scene.frames)]


def ids_of(scene: PerspectiveScene, tracked, i: int, min_iou: float = 0.5) -> dict[int, int | None]:
    """The track id covering car ``i`` (IoU >= min_iou) in each frame it is visible in."""
    out = {}
    for t in range(scene.frames):
        m = scene.visible(t)[i]
        if not m.any():
            continue
        best, best_id = 0.0, None
        for tm, tid in zip(tracked[t].masks, tracked[t].track_ids):
            iou = (tm & m).sum() / (tm | m).sum()
            if iou > best:
                best, best_id = iou, int(tid)
        out[t] = best_id if best >= min_iou else None
    return out


def run(scene: PerspectiveScene, drop: dict[int, set[int]], flow: bool = True, config: TrackerConfig | None = None):
    dets = [scene.detections(t, drop.get(t, set())) for t in range(scene.frames)]
    zero = np.zeros((H, W, 2), np.float32)
    flows = [scene.flows(t) if flow else (zero, zero, None) for t in range(scene.frames - 1)]
    return track_sequence(dets, flows, config or TrackerConfig())


# An approaching car, 30 px tall at frame 0 and 300 px at the last; missed in runs of 2-4 frames.
APPROACH = PerspectiveScene(frames=40, cars=[Car(x=0.2, z=25.0, vz=-22.5 / 39)])
APPROACH_MISSES = {t: {0} for t in [6, 7, 8, 9, 17, 18, 19, 26, 27, 28, 33, 34, 35]}


@pytest.mark.parametrize("flow", [True, False], ids=["exact flow", "flow misses the car"])
def test_approaching_car_missed_in_runs_keeps_one_id(flow):
    # Without the flow, the car's last shape predicts it after a miss with IoU 0.3-0.5 near the end
    # (it grows 10-20 % a frame): tau_leftover admits it.
    sizes = heights(APPROACH, 0)
    assert round(sizes[0]) == 30 and round(sizes[-1]) == 300
    tracked = run(APPROACH, APPROACH_MISSES, flow=flow)
    ids = ids_of(APPROACH, tracked, 0)
    observed = [t for t in ids if t not in APPROACH_MISSES]
    assert all(ids[t] is not None for t in observed), ids
    assert len({ids[t] for t in observed}) == 1, ids
    # The filled frames grow with the car (the nearer observation alone would be off by up to 40 %
    # in size): each covers it with IoU above 0.9.
    filled = ids_of(APPROACH, tracked, 0, min_iou=0.9)
    assert all(filled[t] == ids[0] for t in APPROACH_MISSES), filled


def test_receding_car_missed_in_runs_keeps_one_id():
    # The approach played backwards: 300 px shrinking to 30 px, the flow missing the car.
    scene = PerspectiveScene(frames=40, cars=[Car(x=0.2, z=2.5, vz=22.5 / 39)])
    drop = {39 - t: d for t, d in APPROACH_MISSES.items()}
    ids = ids_of(scene, run(scene, drop, flow=False), 0, min_iou=0.0)
    assert None not in ids.values() and len(set(ids.values())) == 1, ids


def test_cars_crossing_at_different_scales_do_not_swap_ids():
    # A near car approaching from the left and a far one receding from the right cross; the near
    # one hides the far one as they pass, and each is missed for a few frames around the crossing.
    scene = PerspectiveScene(
        frames=30,
        cars=[Car(x=-3.0, z=14.0, vz=-0.25, vx=0.2), Car(x=4.0, z=18.0, vz=0.2, vx=-0.3)],
    )
    sizes = heights(scene, 0), heights(scene, 1)
    assert sizes[0][-1] > 2 * sizes[0][0] and sizes[1][-1] < 0.8 * sizes[1][0]
    hidden = [t for t in range(scene.frames) if 0 < scene.visible(t)[1].sum() < 0.8 * scene.cars[1].mask(t).sum()]
    assert hidden, "the near car must hide part of the far one for some frames"
    drop = {t: {0} for t in (10, 11, 12)} | {t: {1} for t in (17, 18, 19)}
    tracked = run(scene, drop, flow=False)
    ids = []
    for i, car in enumerate(scene.cars):
        # Every frame the car is detected in and at least half visible carries one id.
        found = ids_of(scene, tracked, i)
        seen = [t for t in found if i not in drop.get(t, ()) and 2 * scene.visible(t)[i].sum() >= car.mask(t).sum()]
        assert len({found[t] for t in seen}) == 1 and found[seen[0]] is not None, (i, found)
        ids.append(found[seen[0]])
    assert ids[0] != ids[1]
