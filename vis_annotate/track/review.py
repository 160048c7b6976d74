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
  Doubt ``1 - (a - r) / margin``, at most 1.
- ``near_tau``: a link barely above the threshold, ``a - tau < near_tau``. Doubt
  ``1 - (a - tau) / near_tau``.
- ``flow_disagrees``: a link the paper's rule would not have made, ``f <= tau``: the mask warped
  by the flow misses the detection, and a motion cue linked them (the flow or the link is wrong,
  and the flow is written to the dataset either way). Doubt ``1 - f / tau``.
- ``short_track``: a written track fewer than ``few_frames`` frames long (``L`` frames, observed
  or interpolated; the threshold is at most the sequence's length). Doubt
  ``(few - L) / few``.
- ``interpolated``: each gap between two observations of a track in which interpolated masks were
  written. Doubt ``gap / max_lost`` (``gap`` frames; the longest gap the tracker bridges is
  ``max_lost``), at the gap's first written frame.
- ``class_change``: each run of a track's observations detected as another category than the
  track's (a car seen as a truck). Doubt ``2 * share``, at most 1, with ``share`` the fraction of
  the track's observations that disagree with its category (a 50/50 track is 1).

The three link rules report each run of consecutive flagged links of a track once, at its worst
link (the earliest on a tie), with the run's length in ``detail`` (``links``) and its first and
last frame in the message: a thin object whose every link is near ``tau`` is one entry, not forty.

Entries are ``{"kind", "track", "frame", "doubt", "message", "detail"}``: ``track`` the final
(renumbered by size) id, ``frame`` the 0-based index, ``detail`` the numbers behind the doubt. The
list is sorted by doubt, worst first (ties: by frame, track, kind). It goes into
``OUT/.state/<seq>/done.json`` and ``manifest.json`` (``sequences.<seq>.review``); the viewer
shows it.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from vis_annotate.classes import COCO_NAMES
from vis_annotate.instances import TrackedSequence, TrackInfo
from vis_annotate.track.config import TrackerConfig
from vis_annotate.track.state import Track

__all__ = ["KINDS", "Link", "ReviewRules", "review_list"]

KINDS = ("close_margin", "near_tau", "flow_disagrees", "short_track", "interpolated", "class_change")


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
    """

    margin: float = 0.1
    near_tau: float = 0.1
    few_frames: int = 5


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
        entries += _link_entries(ids[uid], track_links, config.tau, rules)
    few = min(rules.few_frames, len(tracked))
    for info in tracked.tracks:
        entries += _short_track(info, few)
        entries += _interpolated(info, config.max_lost)
    infos = {info.track_id: info for info in tracked.tracks}
    for track in tracks:
        if track.uid in ids:
            entries += _class_changes(track, infos[ids[track.uid]])
    return sorted(entries, key=lambda e: (-e["doubt"], e["frame"], e["track"], e["kind"]))


def _entry(kind: str, track: int, frame: int, doubt: float, message: str, **detail: float) -> dict[str, Any]:
    return {
        "kind": kind,
        "track": int(track),
        "frame": int(frame),
        "doubt": round(min(max(float(doubt), 0.0), 1.0), 4),
        "message": message,
        "detail": {k: v if isinstance(v, int) else round(float(v), 4) for k, v in detail.items()},
    }


#: A link rule: ``(link, tau, rules)`` -> ``(doubt, message, detail)`` when it flags the link, else None.
LinkRule = Callable[[Link, float, ReviewRules], tuple[float, str, dict[str, float]] | None]


def _close_margin(link: Link, tau: float, rules: ReviewRules) -> tuple[float, str, dict[str, float]] | None:
    margin = link.affinity - link.runner_up
    if link.runner_up <= 0 or margin >= rules.margin:
        return None
    message = f"linked at {link.affinity:.2f}, the runner-up at {link.runner_up:.2f}"
    if margin < 0:
        message += " (the assignment gave the runner-up's pair up for a larger total)"
    return 1.0 - margin / rules.margin, message, {"affinity": link.affinity, "runner_up": link.runner_up}


def _near_tau(link: Link, tau: float, rules: ReviewRules) -> tuple[float, str, dict[str, float]] | None:
    above = link.affinity - tau
    if above >= rules.near_tau:
        return None
    return 1.0 - above / rules.near_tau, f"linked at {link.affinity:.2f}, tau {tau:.2f}", {"affinity": link.affinity}


def _flow_disagrees(link: Link, tau: float, rules: ReviewRules) -> tuple[float, str, dict[str, float]] | None:
    if link.flow > tau:
        return None
    message = f"the flow-warped mask scores {link.flow:.2f}, tau {tau:.2f}: a motion cue linked at {link.affinity:.2f}"
    return 1.0 - link.flow / tau, message, {"flow": link.flow, "affinity": link.affinity}


_LINK_RULES: dict[str, LinkRule] = {
    "close_margin": _close_margin,
    "near_tau": _near_tau,
    "flow_disagrees": _flow_disagrees,
}


def _link_entries(track: int, links: Sequence[Link], tau: float, rules: ReviewRules) -> list[dict[str, Any]]:
    """The link rules' entries of one track: one per run of consecutive flagged links, at its worst."""
    out = []
    for kind, rule in _LINK_RULES.items():
        flagged = [(link, rule(link, tau, rules)) for link in links]
        for is_flagged, group in itertools.groupby(flagged, key=lambda item: item[1] is not None):
            if not is_flagged:
                continue
            run = list(group)
            worst, (doubt, message, detail) = max(run, key=lambda item: item[1][0])
            first, last = run[0][0].frame, run[-1][0].frame
            if len(run) > 1:
                message += f" ({len(run)} links in a row, frames {first}-{last})"
            out.append(_entry(kind, track, worst.frame, doubt, message, **detail, tau=tau, links=len(run)))
    return out


def _short_track(info: TrackInfo, few: int) -> list[dict[str, Any]]:
    frames = sorted(info.observed + info.interpolated)
    if len(frames) >= few:
        return []
    message = f"{len(frames)} frames long (frames {frames[0]}-{frames[-1]})"
    return [_entry("short_track", info.track_id, frames[0], (few - len(frames)) / few, message, frames=len(frames))]


def _interpolated(info: TrackInfo, max_lost: int) -> list[dict[str, Any]]:
    out = []
    for t0, t1 in zip(info.observed, info.observed[1:]):
        written = [t for t in info.interpolated if t0 < t < t1]
        if written:
            gap = t1 - t0 - 1
            message = f"{len(written)} of the {gap} frames between observations {t0} and {t1} interpolated"
            detail = {"gap": gap, "written": len(written), "seen": t0, "seen_again": t1}
            out.append(_entry("interpolated", info.track_id, written[0], gap / max(max_lost, 1), message, **detail))
    return out


def _class_changes(track: Track, info: TrackInfo) -> list[dict[str, Any]]:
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
