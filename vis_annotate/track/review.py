"""The review list of a sequence: the tracker's doubtful decisions, worst first, so a person fixes
the worst ten first.

The tracker records each link as it makes it (:class:`Link`: the winning affinity, the best
competing one, the flow cue's score); the offline finish knows each written track's frames, gaps
and category. Six rules turn them into entries (``a``: the winning affinity of a link, ``r``: the
best competing affinity, ``f``: the flow cue's score, ``tau`` the link threshold; every doubt is in
[0, 1]):

- ``close_margin``: a link whose runner-up was close, ``a - r < margin`` (``r > 0``): the track's
  best other detection, or the detection's best other track, nearly won (a detection split in
  two, two tracks on one object), or won locally and lost to the assignment's total (``r > a``).
  Raw doubt ``1 - (a - r) / margin`` (above 1 when ``r > a``).
- ``near_tau``: a link barely above the threshold, ``0 <= a - tau < near_tau``.
  Raw doubt ``1 - (a - tau) / near_tau``.
- ``below_tau``: a link below the threshold, ``tau_leftover <= a < tau`` (a poorly predicted
  pair, admitted at the lower threshold). Raw doubt ``0.5 + 0.5 * (tau - a) / (tau -
  tau_leftover)``: at least a half, since the paper's rule would not have made it.
- ``flow_disagrees``: a link the paper's rule would not have made, ``f <= tau``: the mask warped
  by the flow misses the detection, and a motion cue linked them (the flow or the link is wrong,
  and the flow is written to the dataset either way). Doubt ``1 - f / tau``.
- ``short_track``: a written track fewer than ``few_frames`` frames long (``L`` frames from its
  first observation to its last, observed or filled; the frames it is extended past its ends,
  ``extend_frames``, do not count: they are guesses, and would make every track of three views
  five long; the threshold is at most the sequence's length). Doubt ``(few - L) / few``.
- ``interpolated``: each gap between two observations of a track in which interpolated masks were
  written. Doubt ``gap / max_lost`` (``gap`` frames; the longest gap the tracker bridges is
  ``max_lost``), at the gap's first written frame.
- ``fragment``: a track that starts after frame 0 near where a track of its class was last seen,
  at most ``3 * max_lost`` frames before (one object whose track was lost for longer than the
  tracker bridges, and came back as another). With ``d`` the distance of the two masks' centroids
  in object sizes (the square root of the larger area), listed when ``d < fragment_gate``; raw
  doubt ``1 - d / fragment_gate``.
- ``class_change``: each run of a track's observations detected as another category than the
  track's (a car seen as a truck). Raw doubt ``2 * share``, with ``share`` the fraction of the
  track's observations that disagree with its category (a 50/50 track is 1).

A raw doubt ``x`` is the entry's ``doubt`` up to 0.8; above, it is ``0.8 + 0.2 * (x - 0.8) / (x - 0.6)``
(1 reads 0.9, 2 reads 0.971), which keeps their order and stays below 1, so that raw doubts of 1
and more (a runner-up that beat the link, a flow score of 0) do not all read 1.00. The entry's
``detail`` holds the numbers behind it; entries of equal doubt are ordered by them (a lower
winning affinity, then a longer run of flagged links or frames, first).

The four link rules report each run of consecutive flagged links of a track once, at its worst
link (the earliest on a tie), with the run's length in ``detail`` (``links``) and its first and
last frame in the message: a thin object whose every link is near ``tau`` is one entry, not forty.

One place, one entry first: the list is sorted, and then an entry of a track within ``apart`` frames
of a worse entry of the same track (a person who opens the worse one sees it: the viewer shows the
frames around an entry) keeps ``repeat`` (a half) of its doubt, with the worse entry's frame in its
``detail`` (``repeats``), and the list is sorted again (stable). Many rules flag one crossing (a
close runner-up, a link near tau, the flow missing it, a class seen once, an interpolated gap):
before this rule, the top ten entries of a sequence pointed at three or four places; a person who
fixes the first had nothing left to do at the others (bench/review_value.py, docs/BENCHMARKS.md).

Entries are ``{"kind", "track", "frame", "doubt", "message", "detail"}``: ``track`` the final
(renumbered by size) id, ``frame`` the 0-based index, ``detail`` the numbers behind the doubt. The
list is sorted by doubt, worst first (ties: as above, then by frame, track, kind), after the repeats
lost half their doubt. It goes into
``OUT/.state/<seq>/done.json`` and ``manifest.json`` (``sequences.<seq>.review``); the viewer
shows it.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vis_annotate.classes import COCO_NAMES
from vis_annotate.instances import TrackedSequence, TrackInfo
from vis_annotate.track.config import TrackerConfig
from vis_annotate.track.state import Track

__all__ = ["KINDS", "Link", "ReviewRules", "review_list"]

KINDS = (
    "close_margin",
    "near_tau",
    "below_tau",
    "flow_disagrees",
    "short_track",
    "interpolated",
    "fragment",
    "class_change",
)

#: Raw doubts up to this are the doubt; above, they are squeezed below 1 (module docstring).
_KNEE = 0.8


@dataclass(frozen=True)
class Link:
    """What the tracker knew when it linked a track to a detection.

    Attributes:
        frame: 0-based frame index.
        uid: the track's creation number (the review gives its final id).
        affinity: the winning affinity, the best cue's score.
        runner_up: the best competing affinity: of the track with another detection, or of the
            detection with another track (0 when there is none).
        flow: the flow cue's score of the pair (the paper's: the occlusion-aware IoU of the
            flow-warped track mask and the detection, on the non-occluded pixels).
    """

    frame: int
    uid: int
    affinity: float
    runner_up: float
    flow: float


@dataclass(frozen=True)
class ReviewRules:
    """Thresholds of the rules (module docstring). They decide what is listed, never the tracks.

    Attributes:
        margin: a link whose runner-up is within this much affinity is ``close_margin``.
        near_tau: a link within this much above ``tau`` is ``near_tau``.
        few_frames: a track shorter than this many frames is ``short_track``.
        fragment_gate: a track starting within this many object sizes of where another was last
            seen is a ``fragment``.
        apart: entries of one track at most this many frames apart are one place (the worst one
            is listed first; a person who opens it sees the others' frames too).
        repeat: the share of its doubt an entry keeps when a worse entry of its place is listed
            (0: every place's first entry before any repeat; the top 20 did not move between 0
            and 0.5 on the tuning seeds).
    """

    margin: float = 0.1
    near_tau: float = 0.1
    few_frames: int = 5
    fragment_gate: float = 3.0
    apart: int = 5
    repeat: float = 0.5


def review_list(
    tracked: TrackedSequence,
    tracks: Sequence[Track],
    ids: Mapping[int, int],
    links: Sequence[Link],
    config: TrackerConfig,
    rules: ReviewRules = ReviewRules(),
) -> list[dict[str, Any]]:
    """The review list of a tracked sequence (rules in the module docstring).

    Args:
        tracked: the finished sequence (its tracks' frames and categories).
        tracks: the tracker's tracks (their observations' categories).
        ids: track uid -> final id, for the written tracks.
        links: every link the tracker made, in frame order.
        config: the tracker's ``tau`` and ``max_lost``.
        rules: the thresholds.

    Returns:
        Entries, worst doubt first.
    """
    by_uid: dict[int, list[Link]] = {}
    for link in links:
        if link.uid in ids:  # links of a dropped track (min_hits) have no id to show
            by_uid.setdefault(link.uid, []).append(link)
    entries = []
    for uid, track_links in by_uid.items():
        entries += _link_entries(ids[uid], track_links, config, rules)
    few = min(rules.few_frames, len(tracked))
    for info in tracked.tracks:
        entries += _short_track(info, few)
        entries += _interpolated(info, config.max_lost)
    entries += _fragments([track for track in tracks if track.uid in ids], ids, config.max_lost, rules)
    infos = {info.track_id: info for info in tracked.tracks}
    for track in tracks:
        if track.uid in ids:
            entries += _class_changes(track, infos[ids[track.uid]])
    ranked = [entry for _, entry in sorted(entries, key=lambda item: item[0])]
    return _places_first(ranked, rules.apart, rules.repeat)


def _places_first(ranked: Sequence[dict[str, Any]], apart: int, repeat: float) -> list[dict[str, Any]]:
    """The sorted list with each repeat (an entry within ``apart`` frames of a worse entry of its
    track) at ``repeat`` times its doubt, sorted again by doubt (stable)."""
    firsts: dict[int, list[int]] = {}  # track -> frames of the entries that open a place
    out = []
    for entry in ranked:
        opened = firsts.setdefault(entry["track"], [])
        near = [f for f in opened if abs(f - entry["frame"]) <= apart]
        if not near:
            opened.append(entry["frame"])
            out.append(entry)
            continue
        at = min(near, key=lambda f: (abs(f - entry["frame"]), f))
        out.append({
            **entry,
            "doubt": round(entry["doubt"] * repeat, 4),
            "message": f"{entry['message']} (near the worse entry at frame {at})",
            "detail": {**entry["detail"], "repeats": at},
        })  # fmt: skip
    return sorted(out, key=lambda e: -e["doubt"])


def doubt_of(raw: float) -> float:
    """The doubt of a raw doubt ``raw >= 0``: itself up to 0.8, then squeezed below 1 (order kept)."""
    raw = max(float(raw), 0.0)
    over, room = raw - _KNEE, 1 - _KNEE
    return raw if over <= 0 else _KNEE + room * over / (over + room)


def _entry(kind: str, track: int, frame: int, raw: float, message: str, **detail: float) -> tuple[tuple, dict]:
    """An entry and its sort key: worst doubt, then the numbers (a lower affinity, then a longer run
    of links or frames), then frame, track and kind."""
    entry = {
        "kind": kind,
        "track": int(track),
        "frame": int(frame),
        "doubt": round(doubt_of(raw), 4),
        "message": message,
        "detail": {k: v if isinstance(v, int) else round(float(v), 4) for k, v in detail.items()},
    }
    longer = detail.get("links", detail.get("frames", 0)) if kind != "short_track" else -detail.get("frames", 0)
    key = (-entry["doubt"], -round(float(raw), 6), detail.get("affinity", 1.0), -longer, frame, track, kind)
    return key, entry


#: What a link rule says of a flagged link: ``(raw doubt, message, detail)``.
Flag = tuple[float, str, dict[str, float]]
#: A link rule: ``(link, config, rules)`` -> its :data:`Flag` when it flags the link, else None.
LinkRule = Callable[[Link, TrackerConfig, ReviewRules], Flag | None]


def _close_margin(link: Link, config: TrackerConfig, rules: ReviewRules) -> Flag | None:
    margin = link.affinity - link.runner_up
    if link.runner_up <= 0 or margin >= rules.margin:
        return None
    message = f"linked at {link.affinity:.2f}, the runner-up at {link.runner_up:.2f}"
    if margin < 0:
        message += " (the assignment gave the runner-up's pair up for a larger total)"
    return 1.0 - margin / rules.margin, message, {"affinity": link.affinity, "runner_up": link.runner_up}


def _near_tau(link: Link, config: TrackerConfig, rules: ReviewRules) -> Flag | None:
    above = link.affinity - config.tau
    if not 0 <= above < rules.near_tau:
        return None
    message = f"linked at {link.affinity:.2f}, {above:.2f} above tau {config.tau:.2f}"
    return 1.0 - above / rules.near_tau, message, {"affinity": link.affinity}


def _below_tau(link: Link, config: TrackerConfig, rules: ReviewRules) -> Flag | None:
    tau, floor = config.tau, min(config.tau_leftover, config.tau)
    if link.affinity >= tau:
        return None
    message = f"linked at {link.affinity:.2f}, below tau {tau:.2f} (admitted down to tau_leftover {floor:.2f})"
    depth = (tau - link.affinity) / max(tau - floor, 1e-9)
    return 0.5 + 0.5 * min(depth, 1.0), message, {"affinity": link.affinity, "tau_leftover": floor}


def _flow_disagrees(link: Link, config: TrackerConfig, rules: ReviewRules) -> Flag | None:
    tau = config.tau
    if link.flow > tau:
        return None
    message = f"the flow-warped mask scores {link.flow:.2f}, tau {tau:.2f}: a motion cue linked at {link.affinity:.2f}"
    return 1.0 - link.flow / tau, message, {"flow": link.flow, "affinity": link.affinity}


_LINK_RULES: dict[str, LinkRule] = {
    "close_margin": _close_margin,
    "near_tau": _near_tau,
    "below_tau": _below_tau,
    "flow_disagrees": _flow_disagrees,
}


def _link_entries(track: int, links: Sequence[Link], config: TrackerConfig, rules: ReviewRules) -> list[tuple]:
    """The link rules' entries of one track: one per run of consecutive flagged links, at its worst."""
    out = []
    for kind, rule in _LINK_RULES.items():
        flagged = [(link, rule(link, config, rules)) for link in links]
        for is_flagged, group in itertools.groupby(flagged, key=lambda item: item[1] is not None):
            if not is_flagged:
                continue
            run = list(group)
            worst, (doubt, message, detail) = max(run, key=lambda item: item[1][0])
            first, last = run[0][0].frame, run[-1][0].frame
            if len(run) > 1:
                message += f" ({len(run)} links in a row, frames {first}-{last})"
            out.append(_entry(kind, track, worst.frame, doubt, message, **detail, tau=config.tau, links=len(run)))
    return out


def _short_track(info: TrackInfo, few: int) -> list[tuple]:
    first, last = info.observed[0], info.observed[-1]
    frames = [t for t in sorted(info.observed + info.interpolated) if first <= t <= last]
    if len(frames) >= few:
        return []
    message = f"{len(frames)} frames long (frames {first}-{last})"
    return [_entry("short_track", info.track_id, first, (few - len(frames)) / few, message, frames=len(frames))]


def _interpolated(info: TrackInfo, max_lost: int) -> list[tuple]:
    out = []
    for t0, t1 in zip(info.observed, info.observed[1:]):
        written = [t for t in info.interpolated if t0 < t < t1]
        if written:
            gap = t1 - t0 - 1
            message = f"{len(written)} of the {gap} frames between observations {t0} and {t1} interpolated"
            detail = {"gap": gap, "written": len(written), "seen": t0, "seen_again": t1}
            out.append(_entry("interpolated", info.track_id, written[0], gap / max(max_lost, 1), message, **detail))
    return out


def _fragments(tracks: Sequence[Track], ids: Mapping[int, int], max_lost: int, rules: ReviewRules) -> list[tuple]:
    """A ``fragment`` entry for each written track that starts near where another of its class was
    last seen, shortly before."""
    out = []
    for later in tracks:
        start = min(later.observations)
        if start == 0:
            continue
        first = later.observations[start].mask
        best = None
        for earlier in tracks:
            end = max(earlier.observations)
            if earlier is later or earlier.group != later.group or not 0 < start - end <= 3 * max(max_lost, 1):
                continue
            last = earlier.observations[end].mask
            size = max(last.area, first.area, 1) ** 0.5
            d = float(np.linalg.norm(last.centroid() - first.centroid())) / size
            if best is None or d < best[0]:
                best = (d, earlier, end)
        if best is None or best[0] >= rules.fragment_gate:
            continue
        d, earlier, end = best
        message = (
            f"starts at frame {start}, {start - end} frame(s) after track {ids[earlier.uid]} was last seen "
            f"{d:.1f} object sizes away: one object in two tracks?"
        )
        detail = {"after": ids[earlier.uid], "gap": start - end, "distance": d}
        out.append(_entry("fragment", ids[later.uid], start, 1 - d / rules.fragment_gate, message, **detail))
    return out


def _class_changes(track: Track, info: TrackInfo) -> list[tuple]:
    """An entry for each run of consecutive observations detected as one category other than the track's."""
    observed = [(t, obs.category) for t, obs in sorted(track.observations.items())]
    share = sum(c != info.category_id for _, c in observed) / len(observed)
    name = COCO_NAMES.get(info.category_id, str(info.category_id))
    out = []
    for category, group in itertools.groupby(observed, key=lambda item: item[1]):
        if category != info.category_id:
            frames = [t for t, _ in group]
            seen_as = COCO_NAMES.get(category, str(category))
            message = f"detected as {seen_as} in {len(frames)} frame(s), the track is a {name}"
            detail = {"detected": category, "category": info.category_id, "frames": len(frames), "share": share}
            out.append(_entry("class_change", info.track_id, frames[0], 2 * share, message, **detail))
    return out
