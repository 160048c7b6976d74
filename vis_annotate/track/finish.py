"""The tracker's offline finish: what a whole sequence's tracks become in the files.

Once every frame has been linked (:mod:`vis_annotate.track`), we know where each track went, so:

1. tracks matched in fewer than ``min_hits`` frames are dropped (isolated false detections);
2. with ``fill_gaps``, the frames a track was lost between two observations get its mask moved
   along the straight line between them (a track that never came back writes nothing there);
   with ``extend_frames``, the frames just before its first view and after its last get its view
   there moved on at its motion (:func:`~vis_annotate.track.extend.extrapolate`);
3. the masks of each frame are made disjoint: observed masks win over filled ones, then the
   larger mask; a filled mask left with less than ``fill_min_visible`` of itself is not written;
4. every frame of a track gets the track's category (:func:`~vis_annotate.classes.track_category`)
   and the score of its nearest observation;
5. track ids are renumbered by size: track 1 has the largest maximum area over its frames (ties:
   the earlier first frame, then the earlier track).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from vis_annotate.classes import track_category
from vis_annotate.instances import TrackedSequence, TrackInfo
from vis_annotate.masks import BoxedMask, remove_overlaps
from vis_annotate.track.config import TrackerConfig
from vis_annotate.track.extend import extrapolate
from vis_annotate.track.state import Track

__all__ = ["finish_tracks", "interpolate_gaps"]


def interpolate_gaps(track: Track) -> Iterator[tuple[int, BoxedMask]]:
    """``(frame, mask)`` for each frame between two observations of ``track``: the nearer observed
    shape, moved along the straight line between the two centroids and resized along the geometric
    progression between the two sizes (a car approaching through the gap grows by a constant factor
    a frame)."""
    frames = sorted(track.observations)
    for t0, t1 in zip(frames, frames[1:]):
        if t1 - t0 < 2:
            continue
        m0, m1 = track.observations[t0].mask, track.observations[t1].mask
        c0, c1 = m0.centroid(), m1.centroid()
        ratio = np.sqrt(m1.area / m0.area)
        for t in range(t0 + 1, t1):
            s = (t - t0) / (t1 - t0)
            c = c0 + s * (c1 - c0)
            src = m0.scaled(ratio**s) if s <= 0.5 else m1.scaled(ratio ** (s - 1))
            yield t, src.shifted(*(c - src.centroid()))


def _nearest_score(track: Track, t: int) -> float:
    """Score of the observation at ``t``, or of the nearest one (the earlier on a tie)."""
    nearest = t if t in track.observations else min(track.observations, key=lambda s: (abs(s - t), s))
    return track.observations[nearest].score


def finish_tracks(
    tracks: Sequence[Track], frames: int, size: tuple[int, int], config: TrackerConfig
) -> tuple[TrackedSequence, dict[int, int]]:
    """The tracked sequence of a sequence's tracks (steps in the module docstring).

    Args:
        tracks: every track the online tracker made, in creation order.
        frames: number of frames ``T``.
        size: ``(H, W)`` of the frames.
        config: ``min_hits``, ``fill_gaps``, ``fill_min_visible``, ``extend_frames`` and
            ``extend_views`` are used.

    Returns:
        ``T`` tracked frames, with a :class:`~vis_annotate.instances.TrackInfo` per written track,
        and each written track's id by its uid (what the review list needs).
    """
    kept = [track for track in tracks if len(track.observations) >= config.min_hits]
    # (track, mask, observed?) per frame; interpolated masks only fill what observed ones leave.
    per_frame: list[list[tuple[Track, BoxedMask, bool]]] = [[] for _ in range(frames)]
    for track in kept:
        for t, obs in track.observations.items():
            per_frame[t].append((track, obs.mask, True))
        if config.fill_gaps:
            for t, mask in interpolate_gaps(track):
                per_frame[t].append((track, mask, False))
        for t, mask in extrapolate(track, frames, config):
            per_frame[t].append((track, mask, False))

    written: list[list[tuple[Track, BoxedMask]]] = []
    max_area: dict[int, int] = {}
    filled: dict[int, tuple[list[int], list[int]]] = {}  # uid -> (observed frames, filled frames)
    for t, items in enumerate(per_frame):
        priority = np.array([(2.0 if observed else 1.0) + mask.area * 1e-9 for _, mask, observed in items])
        disjoint = remove_overlaps([mask for _, mask, _ in items], priority)
        written.append([])
        for (track, uncut, observed), mask in zip(items, disjoint):
            if mask.box is None or (not observed and mask.area < config.fill_min_visible * uncut.area):
                continue
            written[-1].append((track, mask))
            max_area[track.uid] = max(max_area.get(track.uid, 0), mask.area)
            filled.setdefault(track.uid, ([], []))[0 if observed else 1].append(t)

    live = sorted(
        (track for track in kept if track.uid in max_area),
        key=lambda track: (-max_area[track.uid], min(track.observations), track.uid),
    )
    new_id = {track.uid: i + 1 for i, track in enumerate(live)}
    category = {}
    for track in live:
        observations = track.observations.values()
        category[track.uid] = track_category([o.category for o in observations], [o.score for o in observations])
    out_frames = [
        [(mask, new_id[track.uid], category[track.uid], _nearest_score(track, t)) for track, mask in items]
        for t, items in enumerate(written)
    ]
    infos = [
        TrackInfo(new_id[track.uid], category[track.uid], tuple(filled[track.uid][0]), tuple(filled[track.uid][1]))
        for track in live
    ]
    return TrackedSequence(out_frames, size[0], size[1], infos), new_id
