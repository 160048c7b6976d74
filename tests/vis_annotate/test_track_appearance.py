"""The colour histograms' levels (``colour_levels``): finer bins tell apart the greys four levels a
channel put together, in the histogram and in the tracker's assignment, and the histogram does
not change with the object's size; a lost track links only to a detection of its colours
(``colour_veto``)."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import cars_trade_places

from vis_annotate.instances import Detections
from vis_annotate.masks import BoxedMask
from vis_annotate.track import TrackerConfig, track_sequence
from vis_annotate.track.appearance import colour_histogram, similarity

CAR = 3
H, W = 120, 320
# Two greys of car paint 4 levels a channel put in one bin (80 // 64 == 120 // 64), 16 levels not.
DARK, MID = (80, 82, 86), (120, 122, 126)
GLASS = (45, 52, 62)


def car_image(height: int, width: int, paint: tuple[int, int, int]) -> tuple[np.ndarray, BoxedMask]:
    """A ``height x width`` car on a dark background: glass in its top third, paint below; the
    frame is ``[height + 4, width + 4, 3]``."""
    image = np.full((height + 4, width + 4, 3), 10, np.uint8)
    image[2 : 2 + height, 2 : 2 + width] = paint
    image[2 : 2 + height // 3, 2 + width // 6 : 2 + width - width // 6] = GLASS
    mask = np.zeros(image.shape[:2], bool)
    mask[2 : 2 + height, 2 : 2 + width] = True
    return image, BoxedMask.of(mask)


def test_four_levels_are_the_top_two_bits_of_each_channel():
    # Four levels are the bins of before colour_levels (value >> 6): same histograms, same tracks.
    image = np.array([[[63, 64, 191], [192, 255, 0]]], np.uint8)
    hist = colour_histogram(image, BoxedMask.of(np.ones((1, 2), bool)), 4)
    assert hist.shape == (64,)
    assert np.flatnonzero(hist).tolist() == [(0 * 4 + 1) * 4 + 2, (3 * 4 + 3) * 4 + 0]


@pytest.mark.parametrize("levels, same", [(4, True), (8, False), (16, False)])
def test_finer_levels_tell_apart_greys_four_levels_put_together(levels, same):
    dark, mask = car_image(12, 24, DARK)
    mid, _ = car_image(12, 24, MID)
    a, b = colour_histogram(dark, mask, levels), colour_histogram(mid, mask, levels)
    assert a.shape == (levels**3,) and a.sum() == pytest.approx(1.0)
    # The glass (4 x 16 of the 12 x 24 pixels) is in one bin in both; the paint is in one bin or two.
    glass = 4 * 16 / (12 * 24)
    assert similarity(a, b) == pytest.approx(1.0 if same else glass), similarity(a, b)


@pytest.mark.parametrize("levels", [4, 16])
def test_the_histogram_does_not_change_with_the_objects_size(levels):
    far, far_mask = car_image(12, 24, MID)
    near, near_mask = car_image(48, 96, MID)  # four times as large, the same layout
    a, b = colour_histogram(far, far_mask, levels), colour_histogram(near, near_mask, levels)
    assert similarity(a, b) == pytest.approx(1.0)


def test_similarity_over_the_support_is_the_whole_sum():
    rng = np.random.default_rng(0)
    a = rng.random(4096)
    b = np.where(rng.random(4096) < 0.01, rng.random(4096), 0.0)  # a far car: a few dozen bins
    a, b = a / a.sum(), b / b.sum()
    assert similarity(a, b, np.flatnonzero(b)) == pytest.approx(similarity(a, b))
    assert similarity(a, b, np.flatnonzero(b)) == pytest.approx(np.sqrt(a * b).sum())


@pytest.mark.parametrize("levels", [1, 17])
def test_colour_levels_out_of_range_is_an_error(levels):
    with pytest.raises(ValueError, match="colour_levels"):
        TrackerConfig(colour_levels=levels)


@pytest.mark.parametrize("levels, swapped", [(4, True), (16, False)])
def test_two_grey_cars_whose_motion_fits_either_keep_their_ids_with_finer_levels(levels, swapped):
    # At 4 levels the two greys' histograms are one (the colours cannot decide), at 16 they differ.
    assert cars_trade_places((DARK, MID), TrackerConfig(colour_levels=levels)) is swapped


@pytest.mark.parametrize("veto, one_track", [(0.0, True), (0.4, False)])
def test_a_lost_track_does_not_take_a_car_of_other_colours_where_it_was_expected(veto, one_track):
    # A red car drives right 4 px a frame, is detected in frames 0-3 and missed in 4 and 5; from
    # frame 6 a blue car of its size drives on where the red one would be (the flow saw neither).
    # The lost track's motion cues fit the blue car; only the colour veto keeps it a car of its own.
    red, blue = (200, 30, 30), (30, 40, 200)

    def frame(boxes: list[tuple[int, tuple[int, int, int]]]) -> tuple[Detections, np.ndarray]:
        masks, image = np.zeros((len(boxes), H, W), bool), np.full((H, W, 3), 128, np.uint8)
        for k, (x, colour) in enumerate(boxes):
            masks[k, 50:62, x : x + 24] = True
            image[masks[k]] = colour
        return Detections(masks, np.full(len(boxes), CAR, np.int64), np.full(len(boxes), 0.9, np.float32)), image

    frames = [frame([(100 + 4 * t, red)]) for t in range(4)] + [frame([]), frame([])]
    frames += [frame([(124 + 4 * k, blue)]) for k in range(3)]
    zero = np.zeros((H, W, 2), np.float32)
    detections, images = [d for d, _ in frames], [i for _, i in frames]
    config = TrackerConfig(colour_veto=veto)
    tracked = track_sequence(detections, [(zero, zero, None)] * (len(frames) - 1), config, images=images)
    red_id, blue_id = int(tracked[0].track_ids[0]), int(tracked[8].track_ids[0])
    assert (red_id == blue_id) is one_track
