"""The tracker's use of colours: a car hidden behind a parked car for longer than ``max_lost``
frames found again (``max_lost_hidden``, ``reid_similarity``), and two cars told apart
(``colour_weight``).

A static camera looks at a parked car (grey, its bottom edge lower in the frame: nearer) and a
car farther away that drives behind it, slows down there, and comes out on the other side after
25 frames without a detection, 24 px behind where its velocity puts it: out of reach of the flow
and velocity cues, in reach of the shape cue (whose reach grows with the frames lost) while the
track is alive. The flows are exact on the moving car and zero elsewhere; a detection is the visible part of a car
when it has at least 25 pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest
from scenes import cars_trade_places

from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.instances import Detections
from vis_annotate.masks import BoxedMask
from vis_annotate.track import TrackerConfig, match, track_sequence
from vis_annotate.track.appearance import colour_histogram, similarity
from vis_annotate.track.tracker import MaskTracker

CAR = 3
H, W = 120, 320
PARKED = (50, 100, 140, 176)  # rows y0, y1, columns x0, x1
GREY, RED, BLUE = (150, 150, 150), (200, 30, 30), (30, 40, 200)


def mover_x(t: int) -> float:
    """Left edge of the moving car (16 x 12 px): 2 px a frame, then 1 px a frame once behind the
    parked car (frame 16 on)."""
    return 100 + 2 * t if t <= 16 else 132 + (t - 16)


@dataclass
class HiddenScene:
    """The parked car and the moving cars, each ``(colour, left edge at t or None, first frame)``."""

    frames: int = 70
    movers: list[tuple[tuple[int, int, int], object, int]] = field(default_factory=list)

    def boxes(self, t: int) -> list[np.ndarray]:
        """Full masks: the parked car first, then each mover present at t (empty otherwise)."""
        out = [np.zeros((H, W), bool)]
        out[0][PARKED[0] : PARKED[1], PARKED[2] : PARKED[3]] = True
        for _, x_of, start in self.movers:
            m = np.zeros((H, W), bool)
            if t >= start:
                x0 = int(round(x_of(t)))
                m[70:82, max(x0, 0) : max(x0 + 16, 0)] = True
            out.append(m)
        return out

    def visible(self, t: int) -> list[np.ndarray]:
        boxes = self.boxes(t)
        return [boxes[0]] + [m & ~boxes[0] for m in boxes[1:]]

    def image(self, t: int) -> np.ndarray:
        img = np.full((H, W, 3), 30, np.uint8)
        for (colour, _, _), m in zip(self.movers, self.visible(t)[1:]):
            img[m] = colour
        img[self.visible(t)[0]] = GREY
        return img

    def detections(self, t: int) -> Detections:
        masks = [m for m in self.visible(t) if m.sum() >= 25]
        return Detections(np.stack(masks), np.full(len(masks), CAR, np.int64), np.full(len(masks), 0.9, np.float32))

    def _flow(self, t: int, dt: int) -> np.ndarray:
        f = np.zeros((H, W, 2), np.float32)
        for (_, x_of, start), m in zip(self.movers, self.visible(t)[1:]):
            if t >= start and t + dt >= start:
                f[m, 0] = x_of(t + dt) - x_of(t)
        return f

    def flows(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f, b = self._flow(t, 1), self._flow(t + 1, -1)
        return f, b, non_occluded(b, f)

    def track(self, config: TrackerConfig):
        if not hasattr(self, "_inputs"):  # one scene, several settings: its inputs are made once
            self._inputs = (
                [self.detections(t) for t in range(self.frames)],
                [self.flows(t) for t in range(self.frames - 1)],
                [self.image(t) for t in range(self.frames)],
            )
        detections, flows, images = self._inputs
        return track_sequence(detections, flows, config, images=images)


def ids_of(scene: HiddenScene, tracked, i: int) -> dict[int, int | None]:
    """The id of the track on mover ``i`` (IoU >= 0.5) in each frame it is detected in."""
    out = {}
    for t in range(scene.frames):
        m = scene.visible(t)[1 + i]
        if m.sum() < 25:
            continue
        frame = tracked[t]
        hits = [int(k) for tm, k in zip(frame.masks, frame.track_ids) if (tm & m).sum() / (tm | m).sum() >= 0.5]
        out[t] = hits[0] if hits else None
    return out


REID = {"reid_similarity": 0.8, "reid_gate": 2.0, "max_lost_hidden": 30}
OFF = {"reid_similarity": 1.0, "max_lost_hidden": 10}  # re-identification and the hidden life off
HIDDEN = HiddenScene(movers=[(RED, mover_x, 0)])


def test_the_scene_hides_the_car_longer_than_max_lost():
    scene = HiddenScene(movers=[(RED, mover_x, 0)])
    seen = sorted(t for t in range(scene.frames) if scene.visible(t)[1].sum() >= 25)
    gaps = [b - a - 1 for a, b in zip(seen, seen[1:]) if b - a > 1]
    assert gaps == [25]
    assert gaps[0] > TrackerConfig().max_lost


@pytest.mark.parametrize(
    "settings, one_id",
    [
        (OFF, False),
        ({}, True),
        (REID, True),
        ({**REID, "reid_similarity": 1.0}, True),  # kept alive, the shape cue finds it coming out
        ({**REID, "max_lost_hidden": 10}, False),  # re-identification on, the track died first
    ],
    ids=["off", "defaults", "re-id and hidden life", "hidden life alone", "re-id alone"],
)
def test_car_hidden_longer_than_max_lost_keeps_its_id_only_with_reid(settings, one_id):
    scene = HIDDEN
    ids = ids_of(scene, scene.track(TrackerConfig(**settings)), 0)
    assert None not in ids.values(), ids
    assert (len(set(ids.values())) == 1) is one_id, ids


@pytest.mark.parametrize("colour, joined", [(BLUE, False), (RED, True)], ids=["other colour", "same colour"])
def test_a_car_of_another_colour_coming_out_is_not_the_hidden_one(colour, joined):
    # The red car stops behind the parked car; another car drives out where it would have come out.
    def stays(t: int) -> float:
        return min(mover_x(t), 150)

    scene = HiddenScene(movers=[(RED, stays, 0), (colour, mover_x, 47)])
    tracked = scene.track(TrackerConfig(**REID))
    hidden, other = ids_of(scene, tracked, 0), ids_of(scene, tracked, 1)
    assert len(set(hidden.values())) == 1 and len(set(other.values())) == 1, (hidden, other)
    assert (set(hidden.values()) == set(other.values())) is joined


def test_a_lost_track_that_left_the_frame_keeps_max_lost():
    # Nothing hides a car that drives out of the frame: its track ends max_lost frames later even
    # with a longer life for hidden tracks, so a red car entering there 15 frames later is new.
    scene = HiddenScene(movers=[(RED, lambda t: 280 + 4 * t, 0), (RED, lambda t: 320 - 2 * (t - 25), 25)], frames=40)
    tracked = scene.track(TrackerConfig(**REID))
    first, second = ids_of(scene, tracked, 0), ids_of(scene, tracked, 1)
    assert set(first.values()).isdisjoint(second.values()), (first, second)


def test_colour_histogram_is_the_masks_colours():
    image = np.zeros((4, 6, 3), np.uint8)
    image[:, :3] = RED
    image[:, 3:] = BLUE
    mask = np.zeros((4, 6), bool)
    mask[1:3, 1:5] = True  # 4 red and 4 blue pixels
    hist = colour_histogram(image, BoxedMask.of(mask), 4)
    assert hist.shape == (64,) and hist.sum() == pytest.approx(1.0)
    assert sorted(hist[hist > 0]) == [0.5, 0.5]
    red_only = mask.copy()
    red_only[:, 3:] = False
    assert similarity(hist, colour_histogram(image, BoxedMask.of(red_only), 4)) == pytest.approx(np.sqrt(0.5))
    assert similarity(hist, hist) == pytest.approx(1.0)
    assert colour_histogram(image, BoxedMask.of(np.zeros((4, 6), bool)), 4) is None


@pytest.mark.parametrize("colour_weight, swapped", [(0.0, True), (1.0, False)], ids=["off", "on"])
def test_colours_decide_between_two_cars_whose_motion_fits_either(colour_weight, swapped):
    assert cars_trade_places((RED, BLUE), TrackerConfig(colour_weight=colour_weight)) is swapped


def test_match_maximises_the_score_over_the_pairs_the_affinity_admits():
    affinity = np.array([[0.9, 0.8], [0.85, 0.6]])
    assert match(affinity, 0.5) == ([0, 1], [1, 0])  # the total affinity: 1.65 against 1.5
    prefer_diagonal = np.array([[0.9, 0.1], [0.1, 0.6]])
    assert match(affinity, 0.5, score=prefer_diagonal) == ([0, 1], [0, 1])
    # A pair the affinity does not admit is never made, whatever its score.
    assert match(np.array([[0.4, 0.9]]), 0.5, score=np.array([[5.0, 0.1]])) == ([0], [1])


def test_match_does_not_push_a_track_off_its_detection_to_make_another_pair():
    # Track 0 fits detection 0 well in motion and colour; track 1, lost for frames, fits it less
    # and nothing else. Two pairs (0 -> 1, 1 -> 0) score 0.29 in all, the one pair 0 -> 0 scores
    # 0.39: the one pair is made, and detection 1 is left for another track or a new one.
    affinity = np.array([[0.96, 0.67], [0.70, 0.35]])
    preference = np.array([[0.39, 0.08], [0.21, 0.01]])
    assert match(affinity, 0.5, score=preference) == ([0], [0])
    # An admissible pair whose score is 0 (colours sharing no bin) is still made when it is the only one.
    assert match(np.array([[0.9]]), 0.5, score=np.array([[0.0]])) == ([0], [0])


@pytest.mark.parametrize("leftover_weight, own", [(0.5, True), (0.0, False)], ids=["one assignment", "two rounds"])
def test_a_poor_fit_in_its_own_colours_can_beat_a_good_fit_in_other_colours(leftover_weight, own):
    # One track: its own object's detection (0) predicted poorly (affinity 0.42, under tau 0.5) but
    # in its colours (score 0.30), a neighbour's (1) predicted well (0.85) in other colours
    # (0.001). In one assignment the own detection counts 0.15 and wins; in two rounds the first
    # round takes the neighbour's before the poor fit is looked at.
    tracker = MaskTracker(TrackerConfig(leftover_weight=leftover_weight))
    tracker._tracks = [SimpleNamespace(last_frame=0)]  # all _assign reads of a track
    assert tracker._assign(np.array([[0.42, 0.85]]), np.array([[0.30, 0.001]])) == ([0], [0] if own else [1])
