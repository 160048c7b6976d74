"""The offline finish past what the detector saw: tracks extended past their ends at their fitted
motion (``extend_frames``), and filled masks that a nearer detection hides for the most part not
written (``fill_min_visible``).

Static camera, cars as boxes with exact flows (zero where nothing moves); the detector's misses
are chosen by hand, so each frame's truth is known.
"""

from __future__ import annotations

import numpy as np
import pytest
from scenes import Box, Scene

from vis_annotate.instances import Detections
from vis_annotate.track import TrackerConfig, track_sequence

CAR = 3
H, W = 120, 320


def track(scene: Scene, config: TrackerConfig, missed: dict[int, set[int]]):
    """``scene`` tracked from exact flows and detections of every box visible by 25 px or more,
    but box ``i`` in the frames ``missed[i]``."""
    dets = [
        scene.detections(t, drop={i for i, frames in missed.items() if t in frames}, min_area=25)
        for t in range(scene.frames)
    ]
    return track_sequence(dets, [scene.flows(t) for t in range(scene.frames - 1)], config)


def masks_on(scene: Scene, tracked, i: int) -> dict[int, np.ndarray]:
    """Per frame, the tracked mask that overlaps car ``i``'s visible mask most (frames with none left out)."""
    out = {}
    for t in range(scene.frames):
        truth = scene.visible(t)[i]
        frame = tracked[t]
        overlaps = [(m & truth).sum() for m in frame.masks]
        if overlaps and max(overlaps) > 0:
            out[t] = frame.masks[int(np.argmax(overlaps))]
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.mark.parametrize("extend", [0, 2])
def test_a_track_is_extended_past_its_first_and_last_detection(extend):
    # A car driving right at 3 px a frame, detected in frames 5..14 only; in view (and in the
    # truth) in all 20.
    scene = Scene(20, [Box(CAR, 60, 40, 16, 12, vx=3)], height=H, width=W)
    tracked = track(scene, TrackerConfig(extend_frames=extend), {0: set(range(5)) | set(range(15, 20))})
    got = masks_on(scene, tracked, 0)
    expected = set(range(5 - extend, 15 + extend))
    assert set(got) == expected
    for t in expected:
        assert iou(got[t], scene.visible(t)[0]) > 0.8, t
    assert len({int(k) for t in range(scene.frames) for k in tracked[t].track_ids}) == 1


def test_an_extension_follows_a_car_that_grows_and_stops_where_it_leaves_the_frame():
    # A car approaching (growing by 10 % a frame) and driving out of the right border.
    def full(t: int) -> np.ndarray:
        m = np.zeros((H, W), bool)
        x0, half = 250 + 6 * t, int(round(6 * 1.1**t))
        m[60 - half : 60 + half, max(x0, 0) : min(x0 + 2 * half, W)] = True
        return m

    frames = 14
    dets = []
    for t in range(frames):
        m = full(t)
        keep = 2 <= t <= 6 and m.sum() >= 25
        found = Detections(m[None], np.array([CAR]), np.array([0.9], np.float32))
        dets.append(found if keep else Detections.empty(H, W))
    zero = np.zeros((H, W, 2), np.float32)
    flows = []
    for t in range(frames - 1):
        f, b = zero.copy(), zero.copy()
        f[full(t), 0], b[full(t + 1), 0] = 6, -6
        flows.append((f, b, None))
    tracked = track_sequence(dets, flows, TrackerConfig(extend_frames=10))
    written = [t for t in range(frames) if len(tracked[t])]
    assert written[:2] == [0, 1]  # the two frames before the first detection
    for t in range(12):  # the car is in view up to frame 11 (x0 = 316)
        assert iou(tracked[t].masks[0], full(t)) > (0.7 if t <= 9 else 0.4), t
    # Its box has left the frame by frame 12 (x0 = 322); the extension, which lags a little behind
    # a car that speeds up in the image as it grows, leaves it a frame later and stops there,
    # short of the 10 frames it may go on for.
    assert written[-1] <= 12


@pytest.mark.parametrize("min_visible, hidden_filled", [(0.0, True), (0.5, False)])
def test_a_filled_mask_mostly_hidden_by_a_nearer_car_is_not_written(min_visible, hidden_filled):
    # A parked car, missed in frames 5-7 while a nearer van passing in front hides 3/4 of it,
    # and missed again in frames 12-13 with nothing in front.
    parked = Box(CAR, 100, 40, 16, 12)
    van = Box(CAR, 104, 30, 40, 40, z=1, first=5, last=7)
    scene = Scene(20, [parked, van], height=H, width=W)
    tracked = track(scene, TrackerConfig(fill_min_visible=min_visible), {0: {5, 6, 7, 12, 13}})
    got = masks_on(scene, tracked, 0)
    assert {12, 13} <= set(got)  # a gap in the open is filled either way
    for t in (12, 13):
        assert iou(got[t], scene.visible(t)[0]) == 1.0
    assert ({5, 6, 7} <= set(got)) is hidden_filled
    if hidden_filled:  # what is written there is the visible quarter, under the van's mask
        assert iou(got[6], scene.visible(6)[0]) == 1.0
