"""The tracker on hand-built scenes whose tracks are known."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import Box, Scene, id_of

import vis_annotate.masks as masks_module
import vis_annotate.track.matching as match_module
from vis_annotate.instances import Detections
from vis_annotate.masks import BoxedMask
from vis_annotate.track import MaskTracker, TrackerConfig, canonical_order, match, track_sequence

PERSON, CAR = 1, 3


def run(scene: Scene, config: TrackerConfig | None = None, drop: dict[int, set[int]] | None = None, flows=None):
    drop = drop or {}
    dets = [scene.detections(t, drop.get(t, set())) for t in range(scene.frames)]
    flows = flows if flows is not None else [scene.flows(t) for t in range(scene.frames - 1)]
    return track_sequence(dets, flows, config or TrackerConfig())


def gt_ids(scene: Scene, tracked, box: int, min_iou: float = 0.5) -> list[int | None]:
    """The track id given to ``box`` in each frame where it is visible."""
    ids = []
    for t in range(scene.frames):
        m = scene.visible(t)[box]
        if m.sum() > 0:
            ids.append(id_of(tracked[t], m, min_iou))
    return ids


def assert_one_id(ids: list[int | None]) -> int:
    assert None not in ids, f"box not tracked in some frame: {ids}"
    assert len(set(ids)) == 1, f"box changed id: {ids}"
    return ids[0]


def test_crossing_pedestrians_keep_their_ids():
    scene = Scene(
        frames=16,
        boxes=[
            Box(PERSON, x=10, y=20, w=8, h=30, vx=4, z=0),
            Box(PERSON, x=78, y=22, w=8, h=30, vx=-4, z=1),
        ],
    )
    tracked = run(scene)
    crossing = [t for t in range(scene.frames) if 0 < scene.visible(t)[0].sum() < 240]
    assert crossing, "the near pedestrian must hide part of the far one for some frames"
    # Exact flows and detections: every frame, the far one's visible part included, keeps its id.
    a, b = assert_one_id(gt_ids(scene, tracked, 0, min_iou=1.0)), assert_one_id(gt_ids(scene, tracked, 1, 1.0))
    assert a != b


def test_missed_detections_are_bridged_and_filled():
    scene = Scene(frames=12, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    tracked = run(scene, drop={5: {0}, 6: {0}})
    tid = assert_one_id(gt_ids(scene, tracked, 0, min_iou=0.8))
    assert tid == 1
    (info,) = tracked.tracks
    assert info.track_id == 1 and info.category_id == CAR
    assert info.interpolated == (5, 6) and info.observed == (0, 1, 2, 3, 4, 7, 8, 9, 10, 11)


def test_no_fill_without_gap_filling():
    scene = Scene(frames=12, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    tracked = run(scene, TrackerConfig(fill_gaps=False), drop={5: {0}})
    assert len(tracked[5]) == 0
    assert tracked[4].track_ids.tolist() == tracked[6].track_ids.tolist() == [1]


def test_short_full_occlusion_relinks():
    # A pedestrian walks behind a parked car for a few frames and comes out the other side.
    scene = Scene(
        frames=20,
        boxes=[
            Box(PERSON, x=2, y=20, w=8, h=24, vx=3, z=0),
            Box(CAR, x=30, y=10, w=24, h=40, z=1),
        ],
    )
    tracked = run(scene, TrackerConfig(max_lost=8))
    hidden = [t for t in range(scene.frames) if scene.visible(t)[0].sum() == 0]
    assert hidden == list(range(10, 15)), "the scene must hide the pedestrian for some frames"
    # Every frame it shows in, slivers at the car's edges included, carries the one id ...
    person = assert_one_id(gt_ids(scene, tracked, 0, min_iou=1.0))
    car = assert_one_id(gt_ids(scene, tracked, 1, min_iou=1.0))
    # ... and while hidden, the interpolated mask lies behind the car: nothing of it is written.
    for t in hidden:
        assert tracked[t].track_ids.tolist() == [car], t
    info = {i.track_id: i for i in tracked.tracks}
    assert info[person].observed == tuple(t for t in range(scene.frames) if t not in hidden)
    assert info[person].interpolated == () and info[car].observed == tuple(range(scene.frames))


def test_lost_track_expires_after_max_lost():
    scene = Scene(frames=14, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=2)])
    drops = {t: {0} for t in range(4, 9)}  # 5 missing frames
    tracked = run(scene, TrackerConfig(max_lost=2), drop=drops)
    before, after = tracked[3].track_ids.tolist(), tracked[9].track_ids.tolist()
    assert len(before) == len(after) == 1 and before != after


def test_entering_and_leaving_objects_get_new_ids_ordered_by_size():
    scene = Scene(
        frames=20,
        boxes=[
            Box(CAR, x=-20, y=5, w=24, h=12, vx=7),  # enters from the left, leaves right
            Box(CAR, x=40, y=40, w=40, h=20, first=8),  # appears later, larger
        ],
    )
    tracked = run(scene)
    small = assert_one_id(gt_ids(scene, tracked, 0))
    large = assert_one_id(gt_ids(scene, tracked, 1))
    assert (large, small) == (1, 2)
    assert len(tracked[0]) == 1 and len(tracked[-1]) == 1


def test_camera_pan_keeps_static_objects():
    scene = Scene(
        frames=15,
        pan=(-3.0, 0.5),
        boxes=[Box(CAR, x=30, y=10, w=30, h=16), Box(PERSON, x=70, y=30, w=8, h=24)],
    )
    tracked = run(scene)
    assert assert_one_id(gt_ids(scene, tracked, 0)) != assert_one_id(gt_ids(scene, tracked, 1))


def test_classes_must_agree():
    scene = Scene(frames=6, boxes=[Box(CAR, x=20, y=10, w=20, h=20)])
    dets = [scene.detections(t) for t in range(6)]
    # Frames 3.. label the same mask a person: a different track, not a link.
    dets = [d if t < 3 else Detections(d.masks, np.array([PERSON]), d.scores) for t, d in enumerate(dets)]
    tracked = track_sequence(dets, [scene.flows(t) for t in range(5)])
    assert tracked[2].track_ids.tolist() != tracked[3].track_ids.tolist()


def test_car_and_truck_labels_link():
    scene = Scene(frames=6, boxes=[Box(CAR, x=20, y=10, w=20, h=20, vx=2)])
    dets = [scene.detections(t) for t in range(6)]
    dets = [d if t % 2 else Detections(d.masks, np.array([8]), d.scores) for t, d in enumerate(dets)]
    tracked = track_sequence(dets, [scene.flows(t) for t in range(5)])
    assert {int(f.track_ids[0]) for f in tracked} == {1}


def test_velocity_cue_links_when_flow_is_wrong():
    # A fast thin pedestrian; the flow is right for the first pair and then sees no motion.
    scene = Scene(frames=10, boxes=[Box(PERSON, x=2, y=10, w=6, h=30, vx=5)])
    zero = np.zeros((scene.height, scene.width, 2), np.float32)
    flows = [scene.flows(0)] + [(zero, zero, None)] * (scene.frames - 2)
    with_motion = run(scene, flows=flows)
    paper_only = run(scene, TrackerConfig(motion=False, min_hits=1), flows=flows)
    assert {int(f.track_ids[0]) for f in with_motion} == {1}
    # The paper's rule follows the flow only: a new track at every frame after the first pair.
    assert len({int(f.track_ids[0]) for f in paper_only}) == scene.frames - 1


def test_result_does_not_depend_on_detection_order():
    scene = Scene(
        frames=10,
        boxes=[
            Box(PERSON, x=10, y=20, w=8, h=30, vx=3),
            Box(CAR, x=40, y=5, w=30, h=15, vx=-2),
            Box(PERSON, x=60, y=30, w=10, h=25, vx=-1, z=2),
        ],
    )
    flows = [scene.flows(t) for t in range(scene.frames - 1)]
    dets = [scene.detections(t) for t in range(scene.frames)]
    rng = np.random.default_rng(0)
    shuffled = [d.select(rng.permutation(len(d))) for d in dets]
    a, b = track_sequence(dets, flows), track_sequence(shuffled, flows)
    for fa, fb in zip(a, b):
        oa, ob = np.argsort(fa.track_ids), np.argsort(fb.track_ids)
        np.testing.assert_array_equal(fa.track_ids[oa], fb.track_ids[ob])
        np.testing.assert_array_equal(fa.masks[oa], fb.masks[ob])


def test_assignment_is_optimal_where_greedy_is_not():
    # Greedy takes (0, 0) = 0.9 first and leaves row 1 without a partner; the optimal assignment
    # pairs (0, 1) and (1, 0), in whatever order rows and columns come.
    affinity = np.array([[0.9, 0.8], [0.85, 0.0]])
    assert sorted(zip(*match(affinity, 0.5))) == [(0, 1), (1, 0)]
    assert sorted(zip(*match(affinity[::-1], 0.5))) == [(0, 0), (1, 1)]
    assert sorted(zip(*match(affinity[:, ::-1], 0.5))) == [(0, 0), (1, 1)]
    # Pairs at or below tau never match, and ties go to the tie-break.
    assert match(np.array([[0.5, 0.2]]), 0.5) == ([], [])
    assert match(np.array([[0.7], [0.7]]), 0.5, tie_break=np.array([0.0, 1.0])) == ([1], [0])


def test_output_masks_never_overlap_and_ids_unique():
    scene = Scene(
        frames=10,
        boxes=[Box(CAR, x=10, y=10, w=40, h=30, vx=2), Box(PERSON, x=30, y=15, w=10, h=30, vx=-1, z=1)],
    )
    dets = [scene.detections(t) for t in range(scene.frames)]
    # Dilate every detection by a pixel so that they overlap, as a segmenter's masks do.
    import cv2

    grown = [
        Detections(
            np.stack([cv2.dilate(mk.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) for mk in d.masks]),
            d.category_ids,
            d.scores,
        )
        for d in dets
    ]
    tracked = track_sequence(grown, [scene.flows(t) for t in range(scene.frames - 1)])
    for f in tracked:
        assert f.masks.sum(axis=0).max() <= 1
        assert len(set(f.track_ids.tolist())) == len(f)


def test_duplicate_detections_are_suppressed():
    scene = Scene(frames=5, boxes=[Box(CAR, x=10, y=10, w=30, h=20, vx=2)])
    dets = []
    for t in range(5):
        d = scene.detections(t)
        dets.append(
            Detections(np.concatenate([d.masks, d.masks]), np.array([CAR, 8]), np.array([0.9, 0.6], np.float32))
        )
    tracked = track_sequence(dets, [scene.flows(t) for t in range(4)])
    assert all(len(f) == 1 for f in tracked)
    assert all(int(f.category_ids[0]) == CAR for f in tracked)


def test_which_of_two_near_duplicates_of_one_score_goes_does_not_depend_on_their_order():
    """An imported file without scores gives every detection 1.0: the one kept was the file's first."""
    scene = Scene(frames=5, boxes=[Box(CAR, x=10, y=10, w=30, h=20, vx=2)])
    kept = []
    for flip in (False, True):
        dets = []
        for t in range(5):
            car = scene.detections(t).masks
            truck = np.roll(car, 1, axis=1)  # a row lower: IoU 0.95, the same area
            masks, cats = np.concatenate([car, truck]), np.array([CAR, 8])
            if flip:
                masks, cats = masks[::-1], cats[::-1]
            dets.append(Detections(masks, cats, np.ones(2, np.float32)))
        tracked = track_sequence(dets, [scene.flows(t) for t in range(4)])
        kept.append([(int(f.category_ids[0]), int(np.flatnonzero(f.masks[0].any(1))[0])) for f in tracked])
    assert kept[0] == kept[1]


@pytest.mark.parametrize(("share", "tracks"), [(None, 1), (0.0, 2)])
def test_a_detection_a_higher_scored_mask_covers_is_dropped_not_tracked_as_a_sliver(share, tracks):
    """A person before a car whose higher-scored mask takes most of the person's pixels: its sliver
    (its legs, a sixth of it) is not a track of its own unless min_kept_share is 0."""
    scene = Scene(frames=6, boxes=[Box(CAR, x=10, y=10, w=40, h=20, vx=2)])
    dets = []
    for t in range(6):
        car = scene.detections(t).masks[0]
        person = np.zeros_like(car)
        person[10:34, 20 + 2 * t : 30 + 2 * t] = True  # rows 10..29 inside the car, 30..33 below it
        dets.append(Detections(np.stack([car, person]), np.array([CAR, PERSON]), np.array([0.95, 0.8], np.float32)))
    config = TrackerConfig() if share is None else TrackerConfig(min_kept_share=share)
    tracked = track_sequence(dets, [scene.flows(t) for t in range(5)], config)
    assert all(len(f) == tracks for f in tracked)
    assert all(int(f.category_ids[0]) == CAR and f.masks[0].sum() == 800 for f in tracked)  # the car whole


def test_isolated_false_detection_is_dropped():
    scene = Scene(frames=8, boxes=[Box(CAR, x=10, y=10, w=30, h=20, vx=2)])
    dets = [scene.detections(t) for t in range(8)]
    blob = np.zeros((1, scene.height, scene.width), bool)
    blob[0, 50:56, 80:86] = True
    dets[4] = Detections(
        np.concatenate([dets[4].masks, blob]), np.array([CAR, PERSON]), np.array([0.9, 0.5], np.float32)
    )
    tracked = track_sequence(dets, [scene.flows(t) for t in range(7)])
    assert len(tracked[4]) == 1


def test_canonical_order_is_a_permutation_invariant():
    scene = Scene(frames=1, boxes=[Box(CAR, x=10, y=10, w=30, h=20), Box(PERSON, x=60, y=20, w=8, h=20)])
    d = scene.detections(0)
    masks = [BoxedMask.of(m) for m in d.masks]
    order = canonical_order(masks, d.category_ids, d.scores)
    swapped = canonical_order(masks[::-1], d.category_ids[::-1], d.scores[::-1])
    assert order.tolist() == [0, 1] and swapped.tolist() == [1, 0]  # the larger car first, either way


def test_frame_size_change_is_an_error():
    tracker = MaskTracker()
    tracker.update(Detections.empty(10, 10))
    with pytest.raises(ValueError, match="10x10"):
        zero = np.zeros((12, 10, 2), np.float32)
        tracker.update(Detections.empty(12, 10), zero, zero)


def test_tracked_sequence_stores_boxes_and_expands_frames():
    scene = Scene(frames=6, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3), Box(PERSON, x=60, y=20, w=8, h=30)])
    tracked = run(scene)
    assert len(tracked) == 6 and len(tracked[1:3]) == 2
    for t in range(6):
        frame = tracked[t]
        assert frame.masks.shape[1:] == (scene.height, scene.width)
        assert len(frame.boxed()) == len(frame)
        for mask, full in zip(frame.boxed(), frame.masks):
            assert mask.box is not None and mask.area == full.sum()
            np.testing.assert_array_equal(mask.full(), full)


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"tau": 1.5}, r"tau must be in \[0.0, 1.0\), got 1.5"),
        ({"tau": 1.0}, "tau must be in"),
        ({"max_lost": -1}, "max_lost must be in"),
        ({"min_hits": 0}, "min_hits must be in"),
        ({"min_hits": 2.5}, "min_hits must be an integer"),
        ({"motion": "yes"}, "motion must be true or false"),
        ({"velocity_smoothing": 0.0}, "velocity_smoothing must be in"),
        ({"tau_leftover": 1.0}, "tau_leftover must be in"),
        ({"merge_iou": 1.5}, "merge_iou must be in"),
        ({"boundary_px": -1}, "boundary_px must be in"),
    ],
)
def test_tracker_config_checks_itself(bad, message):
    with pytest.raises(ValueError, match=message):
        TrackerConfig(**bad)


def test_tracker_config_takes_whole_numbers_for_floats():
    assert TrackerConfig(tau=0, shape_gate=2).shape_gate == 2.0 and isinstance(TrackerConfig(tau=0).tau, float)


def test_shape_gate_zero_turns_the_shape_cue_off():
    # A young fast pedestrian whose flow sees no motion: only the shape cue links its second frame
    # (its velocity is not known yet, and the flow carries the mask nowhere).
    scene = Scene(frames=3, boxes=[Box(PERSON, x=2, y=10, w=6, h=30, vx=9)])
    zero = np.zeros((scene.height, scene.width, 2), np.float32)
    flows = [(zero, zero, None)] * 2
    assert {int(f.track_ids[0]) for f in run(scene, flows=flows)} == {1}
    gated = run(scene, TrackerConfig(shape_gate=0.0, min_hits=1), flows=flows)
    assert len({int(f.track_ids[0]) for f in gated}) > 1


def test_box_prefilter_scores_only_nearby_pairs_and_changes_nothing(monkeypatch):
    # 96 cars on a grid, each moving 2 px a frame: a car's boxes meet its own detection only.
    boxes = [Box(CAR, x=4 + 20 * (i % 16), y=4 + 20 * (i // 16), w=10, h=8, vx=2) for i in range(96)]
    scene = Scene(frames=4, boxes=boxes, height=124, width=330)
    scored = []
    intersection = masks_module.intersection
    for module in (masks_module, match_module):
        monkeypatch.setattr(
            module, "intersection", lambda a, b, valid=None: scored.append(1) or intersection(a, b, valid)
        )
    filtered = run(scene)
    pairs, scored[:] = len(scored), []
    # Mask IoU is counted for a few pairs per car and frame (the detections' own duplicate check
    # and the review's flow score of each link included), not for the 96 x 96 pairs of each frame.
    assert pairs < 6 * 96 * scene.frames
    for module in (masks_module, match_module):
        monkeypatch.setattr(module, "boxes_overlap", lambda a, b, margin=0: np.ones((len(a), len(b)), bool))
    unfiltered = run(scene)
    assert len(scored) > 96 * 96
    for a, b in zip(filtered, unfiltered):
        np.testing.assert_array_equal(a.track_ids, b.track_ids)
        np.testing.assert_array_equal(a.masks, b.masks)
    assert {int(i) for f in filtered for i in f.track_ids} == set(range(1, 97))


def _one_box(x: int, y: int) -> Detections:
    m = np.zeros((1, 64, 96), bool)
    m[0, y : y + 10, x : x + 20] = True
    return Detections(m, np.array([CAR]), np.array([0.9], np.float32))


def test_lost_track_that_fits_a_detection_another_track_took_is_joined_into_it():
    # Track A is seen in frames 0-1 and lost; track B starts far away in frame 3. Were A's
    # prediction to fit the detection B took (their frames disjoint), they are one object: A joins B.
    zero = np.zeros((64, 96, 2), np.float32)
    for merge_iou, joined in [(0.5, True), (1.0, False)]:
        tracker = MaskTracker(TrackerConfig(merge_iou=merge_iou))
        tracker.update(_one_box(5, 5))
        tracker.update(_one_box(5, 5), zero, zero)
        tracker.update(Detections.empty(64, 96), zero, zero)
        tracker.update(_one_box(60, 40), zero, zero)
        a, b = tracker._tracks
        tracker._merge_fragments(np.array([[0.8], [1.0]]), [1], [0])
        assert (tracker._tracks == [b]) is joined and sorted(b.observations) == ([0, 1, 3] if joined else [3])
    # Tracks seen in one frame are two objects, however well one predicts the other's detection.
    tracker = MaskTracker()
    tracker.update(
        Detections(
            np.concatenate([_one_box(5, 5).masks, _one_box(60, 40).masks]),
            np.array([CAR, CAR]),
            np.array([0.9, 0.9], np.float32),
        )
    )
    tracker.update(_one_box(60, 40), zero, zero)
    tracker._merge_fragments(np.array([[0.8], [1.0]]), [1], [0])
    assert len(tracker._tracks) == 2


def test_boundary_variants_are_scored_only_where_a_pixel_decides_the_iou():
    from dataclasses import replace

    from vis_annotate.track import boundary_variants

    def box_mask(h: int, w: int) -> BoxedMask:
        dense = np.zeros((120, 200), bool)
        dense[30 : 30 + h, 40 : 40 + w] = True
        return BoxedMask.of(dense)

    cfg = TrackerConfig()
    assert cfg.boundary_px == 1 and cfg.boundary_max_side == 16
    for h, w in ((10, 40), (16, 90), (60, 16)):  # shorter side at most 16 px: grown and shrunk by 1 px a side
        variants = boundary_variants(box_mask(h, w), cfg)
        assert [v.crop.shape for v in variants] == [(h, w), (h + 2, w + 2), (h - 2, w - 2)]
        assert [v.area for v in variants] == [h * w, (h + 2) * (w + 2), (h - 2) * (w - 2)]
    large = box_mask(17, 17)
    assert boundary_variants(large, cfg) == [large]
    assert len(boundary_variants(large, replace(cfg, boundary_max_side=17))) == 3
    assert len(boundary_variants(box_mask(5, 5), replace(cfg, boundary_px=0))) == 1
    with pytest.raises(ValueError, match="boundary_max_side must be in"):
        TrackerConfig(boundary_max_side=-1)
