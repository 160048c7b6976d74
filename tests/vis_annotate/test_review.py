"""The review list: each rule on a scene built to trigger it (its numbers worked out by hand), a
clean scene that triggers nothing, and a run's list against its own tracks file."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scenes import Box, Scene

from vis_annotate.config import resolve_config
from vis_annotate.instances import Detections
from vis_annotate.run.runner import run
from vis_annotate.synth import generate
from vis_annotate.track import MaskTracker, TrackerConfig
from vis_annotate.track.review import KINDS, Link, ReviewRules, doubt_of, review_list
from vis_annotate.viewer.data import review_entries

PERSON, CAR, TRUCK = 1, 3, 8
FLOW_ONLY = TrackerConfig(motion=False)  # the paper's score alone: its values are exact fractions


def review_of(scene: Scene, config: TrackerConfig | None = None, detections=None, flows=None):
    """The tracked sequence and review list of a scene (its own detections and exact flows by default)."""
    detections = detections or [scene.detections(t) for t in range(scene.frames)]
    flows = flows or [scene.flows(t) for t in range(scene.frames - 1)]
    tracker = MaskTracker(config)
    tracker.update(detections[0])
    for dets, (f, b, valid) in zip(detections[1:], flows):
        tracker.update(dets, f, b, valid)
    tracked = tracker.finish()
    return tracked, tracker.review()


def with_mask(dets: Detections, i: int, keep: np.ndarray) -> Detections:
    """``dets`` with detection ``i`` cut to the pixels in ``keep``."""
    masks = dets.masks.copy()
    masks[i] &= keep
    return Detections(masks, dets.category_ids, dets.scores)


def columns(scene: Scene, lo: int, hi: int) -> np.ndarray:
    keep = np.zeros((scene.height, scene.width), bool)
    keep[:, lo:hi] = True
    return keep


def only(review: list[dict], kind: str) -> dict:
    found = [e for e in review if e["kind"] == kind]
    assert len(found) == 1, review
    return found[0]


def test_a_clean_scene_has_nothing_to_review():
    scene = Scene(frames=12, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3), Box(PERSON, x=70, y=20, w=8, h=30, vx=-1)])
    tracked, review = review_of(scene)
    assert len(tracked.tracks) == 2
    assert review == []


def test_near_tau_a_link_barely_above_tau():
    # The car's detection in frame 6 lost its right 13 of 30 columns: the flow-warped track covers
    # it and 13 free columns, IoU 17/30; frame 7's whole car against that partial mask moved on, 17/30 too.
    scene = Scene(frames=10, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    dets = [scene.detections(t) for t in range(scene.frames)]
    dets[6] = with_mask(dets[6], 0, columns(scene, 0, 5 + 18 + 17))
    _, review = review_of(scene, FLOW_ONLY, dets)
    entry = only(review, "near_tau")
    assert [e["kind"] for e in review] == ["near_tau"]
    assert (entry["track"], entry["frame"]) == (1, 6)
    assert entry["detail"] == {"affinity": pytest.approx(17 / 30, abs=1e-4), "tau": 0.5, "links": 2}
    assert entry["doubt"] == pytest.approx(1 - (17 / 30 - 0.5) / 0.1, abs=1e-4)


def test_close_margin_a_detection_split_in_two():
    # Frame 6 sees the car as two detections, 16 and 12 columns, 2 columns between them missed.
    # Pixels on the other detection do not count against a prediction: IoU 16/18 and 12/14.
    scene = Scene(frames=10, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    dets = [scene.detections(t) for t in range(scene.frames)]
    x0 = 5 + 18
    left, right = dets[6].masks[0] & columns(scene, x0, x0 + 16), dets[6].masks[0] & columns(scene, x0 + 18, x0 + 30)
    dets[6] = Detections(np.stack([left, right]), np.array([CAR, CAR]), np.array([0.9, 0.9], np.float32))
    _, review = review_of(scene, FLOW_ONLY, dets)
    entry = only(review, "close_margin")
    assert (entry["track"], entry["frame"], entry["detail"]["links"]) == (1, 6, 1)
    assert entry["detail"]["affinity"] == pytest.approx(16 / 18, abs=1e-4)
    assert entry["detail"]["runner_up"] == pytest.approx(12 / 14, abs=1e-4)
    assert entry["doubt"] == pytest.approx(1 - (16 / 18 - 12 / 14) / 0.1, abs=1e-4)
    # The whole car in frame 7 against the left part carried on: 16/30, just above tau. The right
    # part's track (one observation) is dropped by min_hits and has nothing to review.
    assert only(review, "near_tau")["frame"] == 7
    assert {e["track"] for e in review} == {1}


def test_flow_disagrees_when_a_motion_cue_links_what_the_flow_misses():
    # The flow says nothing moves; the car moves 15 px a frame: its flow-warped mask overlaps the
    # detection by 15 of 45 columns (IoU 1/3) in every frame, and the shape and velocity cues link it.
    scene = Scene(frames=10, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=15)], width=200)
    still = np.zeros((scene.height, scene.width, 2), np.float32)
    tracked, review = review_of(scene, flows=[(still, still, None)] * (scene.frames - 1))
    assert tracked.tracks[0].observed == tuple(range(scene.frames))
    entry = only(review, "flow_disagrees")
    assert [e["kind"] for e in review] == ["flow_disagrees"]
    assert (entry["track"], entry["frame"], entry["detail"]["links"]) == (1, 1, scene.frames - 1)
    assert entry["detail"]["flow"] == pytest.approx(1 / 3, abs=1e-4)
    assert entry["doubt"] == pytest.approx(1 - (1 / 3) / 0.5, abs=1e-4)


def test_short_track_under_its_final_id():
    # The pedestrian is made first (track uid 1) but is smaller than the car: its id is 2.
    scene = Scene(
        frames=12,
        boxes=[Box(PERSON, x=70, y=20, w=8, h=30, last=2), Box(CAR, x=5, y=10, w=30, h=16, vx=3, first=1)],
    )
    tracked, review = review_of(scene)
    info = {i.track_id: i for i in tracked.tracks}
    assert info[2].observed == (0, 1, 2) and info[2].category_id == PERSON
    entry = only(review, "short_track")
    assert [e["kind"] for e in review] == ["short_track"]
    # Seen in frames 0-2 and written a frame past its last view (extend_frames 1), which does not count.
    assert info[2].interpolated == (3,)
    assert (entry["track"], entry["frame"], entry["detail"]) == (2, 0, {"frames": 3})
    assert entry["doubt"] == pytest.approx((5 - 3) / 5)


def test_interpolated_span():
    scene = Scene(frames=12, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    dets = [scene.detections(t, {0} if t in (5, 6) else set()) for t in range(scene.frames)]
    tracked, review = review_of(scene, detections=dets)
    assert tracked.tracks[0].interpolated == (5, 6)
    entry = only(review, "interpolated")
    assert [e["kind"] for e in review] == ["interpolated"]
    assert (entry["track"], entry["frame"]) == (1, 5)
    assert entry["detail"] == {"gap": 2, "written": 2, "seen": 4, "seen_again": 7}
    assert entry["doubt"] == pytest.approx(2 / 10)


def test_class_change_along_a_track():
    scene = Scene(frames=12, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    dets = [scene.detections(t) for t in range(scene.frames)]
    for t in (3, 4, 9):
        dets[t] = Detections(dets[t].masks, np.array([TRUCK]), dets[t].scores)
    tracked, review = review_of(scene, detections=dets)
    assert tracked.tracks[0].category_id == CAR
    assert [e["kind"] for e in review] == ["class_change", "class_change"]
    assert [(e["frame"], e["detail"]["frames"]) for e in review] == [(3, 2), (9, 1)]
    assert review[0]["detail"] == {"detected": TRUCK, "category": CAR, "frames": 2, "share": pytest.approx(3 / 12)}
    assert review[0]["doubt"] == pytest.approx(2 * 3 / 12, abs=1e-4)


def test_entries_sorted_by_doubt_and_saturating_below_one():
    # A link whose runner-up scored more than it (the assignment chose a larger total) is the most
    # doubtful, squeezed below 1; one track's two runs of near-tau links are two entries.
    links = [
        Link(1, 7, 0.80, 0.88, 0.9),
        Link(2, 7, 0.95, 0.00, 0.9),
        Link(3, 7, 0.52, 0.00, 0.9),
        Link(4, 7, 0.58, 0.00, 0.9),
        Link(5, 7, 0.95, 0.00, 0.9),
        Link(6, 7, 0.51, 0.00, 0.9),
    ]
    scene = Scene(frames=7, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    tracked, _ = review_of(scene)
    tracker_tracks = []  # no class changes to look for
    review = review_list(tracked, tracker_tracks, {7: 1}, links, TrackerConfig(), ReviewRules())
    assert [(e["kind"], e["frame"]) for e in review] == [("close_margin", 1), ("near_tau", 6), ("near_tau", 3)]
    assert review[0]["doubt"] == pytest.approx(0.8 + 0.2 * 1.0 / 1.2, abs=1e-4)  # raw 1 - (0.8 - 0.88) / 0.1
    assert review[0]["doubt"] < 1 and "larger total" in review[0]["message"]
    assert review[2]["detail"]["links"] == 2
    assert [e["doubt"] for e in review] == sorted((e["doubt"] for e in review), reverse=True)


def test_thresholds_decide_what_is_listed():
    scene = Scene(frames=12, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    dets = [scene.detections(t, {0} if t in (5, 6) else set()) for t in range(scene.frames)]
    tracked, _ = review_of(scene, detections=dets)
    strict = ReviewRules(few_frames=13)  # longer than the sequence: a track of all 12 frames is not short
    assert [e["kind"] for e in review_list(tracked, [], {}, [], TrackerConfig(), strict)] == ["interpolated"]
    assert review_list(tracked, [], {}, [], replace(TrackerConfig(), max_lost=1), strict)[0]["doubt"] == pytest.approx(
        doubt_of(2 / 1), abs=1e-4
    )


def test_a_run_writes_each_sequence_review_list(tmp_path):
    synth = tmp_path / "synth"
    generate(synth, preset="noisy", sequences=2, frames=12, height=96, width=320, seed=5)
    out = tmp_path / "out"
    cfg = resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"))
    assert run(cfg, progress=False).merged
    manifest = json.loads((out / "manifest.json").read_text())
    kinds = set()
    for name, stats in manifest["sequences"].items():
        done = json.loads((out / ".state" / name / "done.json").read_text())
        assert stats["review"] == done["review"]
        review = review_entries(out / "manifest.json", stats, name, stats["frames"])
        assert review == stats["review"]  # valid, and already sorted worst first
        tracks = {t["id"]: t for t in json.loads((out / ".state" / name / "tracks.json").read_text())["tracks"]}
        for entry in review:
            assert entry["kind"] in KINDS
            track = tracks[entry["track"]]  # the final ids of tracks.json, frames 0-based as it has them
            where = track["interpolated"] if entry["kind"] == "interpolated" else track["frames"]
            assert entry["frame"] in where, entry
            if entry["kind"] == "short_track":
                first, last = track["frames"][0], track["frames"][-1]
                inside = [t for t in track["interpolated"] if first <= t <= last]
                assert entry["detail"]["frames"] == len(track["frames"]) + len(inside)
            kinds.add(entry["kind"])
    assert len(kinds) >= 3, kinds  # the noisy preset plants several kinds of doubt


def test_doubt_keeps_order_and_stays_below_one():
    raws = [0.0, 0.3, 0.8, 0.81, 1.0, 1.5, 3.0, 10.0, 100.0]
    doubts = [doubt_of(x) for x in raws]
    assert doubts[:3] == raws[:3]
    assert all(a < b for a, b in zip(doubts, doubts[1:])) and round(doubts[-1], 4) < 1.0
    assert doubts[4] == pytest.approx(0.9)


def test_near_tau_is_above_tau_and_leftover_links_are_below_tau():
    config = TrackerConfig()  # tau 0.5, tau_leftover 0.2
    # Two tracks (two places: on one track, the later entry would be a repeat at half its doubt).
    links = [Link(1, 7, 0.53, 0.0, 0.9), Link(3, 8, 0.40, 0.0, 0.9), Link(5, 7, 0.95, 0.0, 0.9)]
    scene = Scene(frames=7, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    tracked, _ = review_of(scene)
    review = review_list(tracked, [], {7: 1, 8: 2}, links, config, ReviewRules())
    near, below = only(review, "near_tau"), only(review, "below_tau")
    assert near["frame"] == 1 and "0.03 above tau 0.50" in near["message"]
    assert near["doubt"] == pytest.approx(1 - 0.03 / 0.1, abs=1e-4)
    assert below["frame"] == 3 and "below tau 0.50" in below["message"] and "leftover" in below["message"]
    assert below["doubt"] == pytest.approx(doubt_of(0.5 + 0.5 * (0.5 - 0.4) / (0.5 - 0.2)), abs=1e-4)


def test_equal_doubts_are_ordered_by_the_numbers():
    # Three links the flow cue scored 0 (raw doubt 1 each): the lowest winning affinity first, then
    # the longer run of flagged links.
    links = [
        Link(1, 7, 0.90, 0.0, 0.0),
        Link(3, 8, 0.70, 0.0, 0.0),
        Link(5, 9, 0.90, 0.0, 0.0),
        Link(6, 9, 0.90, 0.0, 0.0),
    ]
    scene = Scene(frames=7, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    tracked, _ = review_of(scene)
    review = review_list(tracked, [], {7: 1, 8: 2, 9: 3}, links, TrackerConfig(), ReviewRules())
    flow = [e for e in review if e["kind"] == "flow_disagrees"]
    assert len({e["doubt"] for e in flow}) == 1
    assert [e["track"] for e in flow] == [2, 3, 1]


def test_fragment_a_track_that_starts_where_another_was_lost():
    # A car hidden for 13 frames (more than max_lost 10) comes back as a second track.
    scene = Scene(frames=30, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=1)])
    hidden = range(8, 21)
    dets = [scene.detections(t, {0} if t in hidden else set()) for t in range(scene.frames)]
    tracked, review = review_of(scene, detections=dets)
    assert len(tracked.tracks) == 2
    entry = only(review, "fragment")
    later = next(i for i in tracked.tracks if min(i.observed) == 21)
    earlier = next(i for i in tracked.tracks if i is not later)
    assert (entry["track"], entry["frame"]) == (later.track_id, 21)
    assert entry["detail"]["after"] == earlier.track_id and entry["detail"]["gap"] == 21 - 7
    # 14 frames at 1 px a frame, in sizes of sqrt(30 * 16) pixels
    assert entry["detail"]["distance"] == pytest.approx(14 / (30 * 16) ** 0.5, abs=0.02)
    assert entry["doubt"] == pytest.approx(1 - entry["detail"]["distance"] / 3, abs=1e-3)


def test_one_place_one_entry_first():
    # Track 1: a close runner-up at frame 10 (raw doubt 1, reads 0.9), a near-tau link at frame 13
    # (doubt 0.7) and one at frame 30 (0.6); track 2: a near-tau link at frame 12 (0.5). Frame 13 is
    # 3 frames from the worse entry of its track: a repeat, at half its doubt, listed after the
    # other places; frame 30 is its own place, and so is track 2's frame 12 (another track).
    links = [
        Link(10, 7, 0.80, 0.80, 0.9),
        Link(13, 7, 0.53, 0.00, 0.9),
        Link(20, 7, 0.95, 0.00, 0.9),  # a sure link between: frame 30 is a run of its own
        Link(30, 7, 0.54, 0.00, 0.9),
        Link(12, 8, 0.55, 0.00, 0.9),
    ]
    scene = Scene(frames=7, boxes=[Box(CAR, x=5, y=10, w=30, h=16, vx=3)])
    tracked, _ = review_of(scene)
    review = review_list(tracked, [], {7: 1, 8: 2}, links, TrackerConfig(), ReviewRules())
    assert [(e["kind"], e["track"], e["frame"]) for e in review] == [
        ("close_margin", 1, 10),
        ("near_tau", 1, 30),
        ("near_tau", 2, 12),
        ("near_tau", 1, 13),
    ]
    repeat = review[-1]
    assert repeat["doubt"] == pytest.approx(0.5 * 0.7, abs=1e-4)
    assert repeat["detail"]["repeats"] == 10 and "frame 10" in repeat["message"]
    assert all("repeats" not in e["detail"] for e in review[:3])
    # apart=2: frame 13 is a place of its own, listed by its doubt; repeat=1 keeps every doubt.
    apart = review_list(tracked, [], {7: 1, 8: 2}, links, TrackerConfig(), ReviewRules(apart=2))
    assert [(e["track"], e["frame"], e["doubt"]) for e in apart][1] == (1, 13, pytest.approx(0.7, abs=1e-4))
    kept = review_list(tracked, [], {7: 1, 8: 2}, links, TrackerConfig(), ReviewRules(repeat=1.0))
    assert [e["frame"] for e in kept] == [10, 13, 30, 12]
