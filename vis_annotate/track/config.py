"""Every setting of the tracker (:mod:`vis_annotate.track`), in one place.

:class:`TrackerConfig` is the only place a tracker setting is named, given its default, its reason
and its valid range. The run configuration holds one (``RunConfig.tracker``), a preset sets any of
them in its ``[track]`` table, and the command line offers those marked ``cli`` (their help text
is the ``help`` here). This module imports nothing heavy, so ``vis-annotate --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

__all__ = ["TrackerConfig", "tracker_fields"]

_KINDS = {bool: "true or false", int: "an integer", float: "a number"}


def _setting(
    default: Any,
    help: str,
    *,
    low: float | None = None,
    high: float | None = None,
    below: float | None = None,
    cli: bool = False,
) -> Any:
    """A field of :class:`TrackerConfig`: default, help text, valid range (``low <= value <= high``,
    ``value < below``) and whether the command line offers it."""
    return field(default=default, metadata={"help": help, "low": low, "high": high, "below": below, "cli": cli})


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`~vis_annotate.track.MaskTracker`, checked when made.

    Attributes:
        tau: minimum affinity (IoU) to link a track and a detection; strict ``>`` as in the paper
            (pairs down to ``tau_leftover`` link too, at ``leftover_weight`` of their score).
        max_lost: frames a track may go unmatched and still be re-linked.
        min_hits: tracks matched in fewer frames are dropped (isolated false detections).
        motion: use the motion cues besides the paper's flow warp: the median-flow shift, the
            track's own velocity, and its shape moved onto nearby detections.
        fill_gaps: write interpolated masks in the frames a re-linked track was lost.
        duplicate_iou: detections overlapping a higher-scored one by more than this IoU are
            duplicates (a segmenter's car and truck masks of one object) and removed.
        min_kept_share: where detections overlap, a contested pixel goes to the higher-scored one;
            a detection left with less than this share of its own pixels is dropped, not tracked
            as the sliver around the other (a person before a car whose higher-scored mask
            covers it), as Detectron2's panoptic merge drops them. 0.3, not Detectron2's 0.5: at
            0.5 small cars beside a neighbour's wider mask went too (-0.004 AssA on held-out
            *driving-dense* seed 3, docs/BENCHMARKS.md). 0: every sliver kept.
        velocity_smoothing: weight of the new observation in the velocity estimate (0..1].
        whole_fraction: an observation touching another detection or the image border and smaller
            than this fraction of the track's last whole shape is partial (occluded or cut off): it
            updates neither the shape nor the velocity.
        noise_fraction: the same for an observation that touches nothing; looser, because a 1-px
            boundary error changes a thin object's area by a fifth.
        align_radius: the motion cues' predictions are aligned to each detection by up to this many
            pixels in x and y: a predicted position is uncertain by a pixel or two, which decides
            the IoU of thin objects.
        align_growth: the velocity cue's radius grows by this many pixels for each frame since the
            track's shape was seen, since its error accumulates while it is extrapolated ...
        align_growth_limit: ... up to this multiple of ``align_radius`` (farther, the search starts
            to reach neighbouring objects).
        shape_spread: the shape cue expects a detection where the track's velocity puts it, give or
            take ``sigma = shape_spread * size + shape_spread_px`` pixels (``size``: the longer side
            of the shape's box) once two whole views have confirmed the velocity, and
            ``shape_spread_unconfirmed * size + shape_spread_unconfirmed_px`` while only the flow
            has told it (a young fast object, whose flow is often wrong). Sigma grows with the
            square root of the frames since the shape was seen, as a random walk's spread does; the
            cue's IoU is damped by ``exp(-0.5 (d / sigma)^2)`` for a detection ``d`` pixels away.
        shape_spread_px: see ``shape_spread``.
        shape_spread_unconfirmed: see ``shape_spread``.
        shape_spread_unconfirmed_px: see ``shape_spread``.
        shape_gate: the shape cue ignores detections farther than this many sigmas (their damped
            IoU would be under 1 %).
        shape_align_radius: the shape cue places the shape by the centroids, which boundary noise
            moves by about a pixel: it is aligned by up to this many pixels.
        boundary_px: a segmenter's boundary is off by a pixel or so on each side, which decides
            the IoU of a small object (a car 12 px wide far ahead): each motion cue's prediction is
            also scored grown and shrunk by this many pixels on each side of its box ...
        boundary_max_side: ... when the box's shorter side is at most this many pixels. A pixel a
            side moves the IoU of an object ``s`` pixels across by about ``2 / s`` on that axis: it
            decides links of small objects, while for larger ones the prediction's own error is
            far larger, and scoring three masks instead of one took a third of the tracker's time.
        tau_leftover: pairs above this lower IoU link too, at ``leftover_weight`` of their
            score: a track whose prediction is poor (a near car growing fast, a car cut by another)
            takes the detection nothing predicted well. ``tau`` or more: off.
        leftover_weight: the pairs above ``tau_leftover`` but not ``tau`` compete in one
            assignment with those above ``tau``, at this share of their score: where a track's own
            detection is predicted poorly and a neighbour's well but in other colours, its own can
            win. 0: two rounds, as ByteTrack's (such pairs link only among the tracks and
            detections that the pairs above ``tau`` left, never one a better fit took). 0.5:
            +0.009 / +0.001 AssA on the driving / driving-dense tuning seeds over two rounds (1 the
            same on driving, 0.1 and 0.3 less), +0.003 / +0.006 on six held-out seeds, the 2D sets
            the same (docs/BENCHMARKS.md).
        merge_iou: a track left unmatched whose prediction fits a detection that another track took
            above this IoU, the two never seen in one frame, is joined into that track: one object's
            track broke (its reappearance started a new track that won it) and the old prediction
            finds it again. 1: off.
        max_lost_hidden: a lost track whose prediction went behind a nearer detection since its
            last view (a car passing behind a parked car, for longer than ``max_lost`` frames when
            it moves slowly relative to the camera) stays alive up to this many frames; a track
            that left the frame or was simply missed keeps ``max_lost`` (a longer life there only
            offers wrong links). At most ``max_lost``: off. 30, with ``reid_similarity`` 0.7 and
            ``reid_gate`` 1 at 16 ``colour_levels``: +0.002 / +0.003 AssA on the driving /
            driving-dense tuning seeds, +0.012 / +0.009 on the held-out ones (docs/BENCHMARKS.md);
            alone (without re-identification) it cost AssA with the coarse histograms of before.
        hidden_fraction: a lost track is hidden when at least this share of its flow-carried mask
            falls on detections whose bottom edge is lower in the image than its own (nearer, on
            a ground plane seen from above it).
        reid_similarity: a young track (``reid_young``) whose colours agree with those of a lost
            track better than this (Bhattacharyya coefficient of their colour histograms,
            :mod:`~vis_annotate.track.appearance`) and that appeared after the lost track's last
            view, near where the lost track was expected (``reid_gate``), is joined into it: the
            object came back from behind an occluder at a size or place no IoU cue reaches. Needs
            the frames (``image`` of :meth:`MaskTracker.update`). A track kept alive past
            ``max_lost`` because it is hidden links by its motion cues too, but only to a detection
            of its colours: its predictions have drifted for so long that they would fit whatever
            comes out from behind the occluder. 0.7: at 16 ``colour_levels`` the next view of a car
            and one 5 frames later score above 0.7 in 90 % of the cases, its nearest neighbour's
            view below 0.66-0.77 in 90 % (far cars beside another, driving tuning sets); 0.6 and
            0.8 about the same. What helps on the driving sets is the veto on long-hidden tracks:
            the joins are few (8 on the two driving-dense tuning seeds, 3 of them right) and
            ``reid_gate`` 0, which leaves only the veto, scores the same there, 0.002 AssA under on
            held-out driving (docs/BENCHMARKS.md). 1: off.
        reid_gate: ... within this many object sizes (the longer box side of the lost track's
            shape) of where the lost track's velocity or the flow carried it. Only a track hidden
            by a nearer detection since its last view (``hidden_fraction``) is looked for: one
            lost by misses is the motion cues' to find, one that left the frame is gone. 1: 1.5
            about the same, 2 cost driving AssA (-0.002 at ``colour_weight`` 4).
        reid_young: ... while the young track has at most this many views (its first views at an
            occluder's edge are slivers whose colours say little).
        colour_weight: the assignment maximises each pair's affinity times the colour similarity
            of track and detection to this power (which pairs may link is still decided by the
            affinity): between two neighbouring cars whose motion cues fit either about as well
            (the ids of far cars in dense traffic swap), the colours decide. 8 at 16
            ``colour_levels``: +0.002 / +0.014 AssA on the driving / driving-dense tuning seeds
            over 2 at 4 levels (itself +0.015 / +0.009 over none), more than 4 or 16
            (docs/BENCHMARKS.md): a finer histogram's similarities of one car's views are lower
            (median 0.90 against 0.98), of neighbours lower still, and a higher power keeps the
            colours deciding. Needs the frames (``image`` of :meth:`MaskTracker.update`); without
            them, or at 0, off.
        colour_veto: a track missed in one frame or more links only to a detection whose colour
            histogram agrees with its own above this (Bhattacharyya coefficient): the motion
            cues' reach grows with the frames a track is lost (the velocity's uncertainty, the
            shape cue's spread), and past a frame it takes in neighbours of other paints, which
            the assignment's colour term only weighs against the motion. 0.4 at 16
            ``colour_levels``: +0.025 / +0.004 AssA on the driving / driving-dense tuning seeds,
            more than 0.2, 0.3, 0.5 or 0.6, and more than from the second lost frame on or for
            every track; held out +0.007 / +0.003, the 2D sets +0.009 / +0.017 (docs/BENCHMARKS.md).
            Needs the frames; 0: off.
        colour_levels: levels per RGB channel of the colour histograms (``colour_levels**3``
            joint bins) that ``colour_weight`` and ``reid_similarity`` compare. 4 puts the greys,
            blacks and glass of cars in a few bins; finer ones tell them apart: a far car's next
            view scores above its nearest neighbour's (within 2 sizes) in 93-96 % of the cases at
            4 levels, 98-99 % at 16 (the four driving tuning sets), more than any grid of mean
            colours or gradient histograms over the mask's box tried (docs/BENCHMARKS.md). 16,
            with ``colour_weight`` 8: +0.002 / +0.014 AssA on the driving / driving-dense tuning
            seeds; 8 levels +0.000 / +0.009. A track holds a ``levels**3`` histogram (16: 32 KiB).
        fill_min_visible: a filled mask (a gap's or an extension's) of which the observed masks
            of its frame (and larger filled ones) leave less than this share is not written: the
            object is behind a nearer one there, and what is left of the fill beside the occluder
            is a sliver placed by guesswork (70 of the 282 filled masks that missed their object on
            driving-dense seed 1). 0.5: +0.005 / +0.004 IDF1 on the driving / driving-dense
            tuning seeds, about the same at 0.3 and 0.6 (docs/BENCHMARKS.md). 0: off.
        extend_frames: each written track is extended this many frames before its first view
            and after its last (within the sequence), its view there moved and scaled at the
            motion fitted to its ``extend_views`` views at that end
            (:mod:`~vis_annotate.track.extend`), written below the observed masks as a filled gap
            is: the segmenter finds a far car only once it has grown to a few dozen pixels, and
            loses one going behind another car a frame or two before it is gone. 1: +0.003 /
            +0.001 AssA on the driving / driving-dense tuning seeds; 2 or 3 cost IDF1, since
            past a frame the fitted motion of a car in perspective (partial views at the end,
            sizes that change by 10-25 % a frame) misplaces the mask. 0: off.
        extend_views: see ``extend_frames``.
    """

    tau: float = _setting(0.5, "IoU above which a track and a detection link", low=0.0, below=1.0, cli=True)
    max_lost: int = _setting(10, "frames a track may go unmatched and still re-link", low=0, cli=True)
    min_hits: int = _setting(2, "drop tracks matched in fewer frames", low=1, cli=True)
    motion: bool = _setting(True, "motion cues (median flow, velocity, shape) besides the flow warp", cli=True)
    fill_gaps: bool = _setting(True, "fill the frames a re-linked track was missed in", cli=True)
    duplicate_iou: float = _setting(0.7, "IoU above which a lower-scored detection is a duplicate", low=0.0, high=1.0)
    min_kept_share: float = _setting(
        0.3, "share of its pixels an overlapped detection must keep to be tracked", low=0.0, high=1.0
    )
    velocity_smoothing: float = _setting(0.6, "weight of a new whole view in the velocity", low=1e-6, high=1.0)
    whole_fraction: float = _setting(0.9, "area share of a touching view that counts as whole", low=0.0, high=1.0)
    noise_fraction: float = _setting(0.7, "area share of a free view that counts as whole", low=0.0, high=1.0)
    align_radius: int = _setting(2, "pixels the motion cues' predictions are aligned by", low=0, cli=True)
    align_growth: int = _setting(1, "pixels a frame the velocity cue's radius grows by", low=0)
    align_growth_limit: int = _setting(3, "largest velocity-cue radius, in align radii", low=1)
    shape_spread: float = _setting(0.15, "shape cue sigma per pixel of object size", low=0.0)
    shape_spread_px: float = _setting(2.0, "shape cue sigma, fixed part (pixels)", low=1e-6)
    shape_spread_unconfirmed: float = _setting(0.5, "shape cue sigma per pixel of size, new velocity", low=0.0)
    shape_spread_unconfirmed_px: float = _setting(5.0, "shape cue sigma, fixed part, new velocity", low=1e-6)
    shape_gate: float = _setting(3.0, "sigmas beyond which the shape cue ignores a detection", low=0.0)
    shape_align_radius: int = _setting(1, "pixels the shape cue's placement is aligned by", low=0)
    boundary_px: int = _setting(1, "pixels a detection's boundary may be off by on each side", low=0)
    boundary_max_side: int = _setting(16, "boundary variants only up to this shorter box side (px)", low=0)
    tau_leftover: float = _setting(0.2, "IoU above which a poorly predicted pair may link", low=0.0, below=1.0)
    leftover_weight: float = _setting(
        0.5, "share of its score a pair below tau counts with (0: a second round)", low=0.0, high=1.0
    )
    merge_iou: float = _setting(
        0.5, "IoU above which a lost track joins the track that took its detection", low=0.0, high=1.0
    )
    max_lost_hidden: int = _setting(30, "frames a lost track hidden by a nearer detection may stay lost", low=0)
    hidden_fraction: float = _setting(
        0.5, "share of a lost track's prediction on nearer detections that makes it hidden", low=0.0, high=1.0
    )
    reid_similarity: float = _setting(
        0.7, "colour similarity above which a young track joins a lost one (1: off)", low=0.0, high=1.0
    )
    reid_gate: float = _setting(1.0, "object sizes from its expected place a re-identified track may be", low=0.0)
    reid_young: int = _setting(3, "views up to which a new track may be re-identified", low=1)
    colour_weight: float = _setting(8.0, "power of the colour similarity in the assignment's score (0: off)", low=0.0)
    colour_veto: float = _setting(
        0.4, "colour similarity a lost track needs to link to a detection (0: off)", low=0.0, high=1.0
    )
    colour_levels: int = _setting(16, "levels per RGB channel of the colour histograms", low=2, high=16)
    fill_min_visible: float = _setting(
        0.5, "share of a filled mask left visible below which it is not written", low=0.0, high=1.0
    )
    extend_frames: int = _setting(1, "frames a track is extended past its first and last views", low=0)
    extend_views: int = _setting(5, "views at a track's end its motion there is fitted to", low=2)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), type(f.default)
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)  # TOML and JSON may write 1.0 as 1
                object.__setattr__(self, f.name, value)
            if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
                raise ValueError(f"tracker setting {f.name} must be {_KINDS[kind]}, got {value!r}")
            low, high, below = f.metadata["low"], f.metadata["high"], f.metadata["below"]
            if (
                (low is not None and value < low)
                or (high is not None and value > high)
                or (below is not None and value >= below)
            ):
                upper = f"{high}]" if high is not None else f"{below})" if below is not None else "inf)"
                raise ValueError(f"tracker setting {f.name} must be in [{low}, {upper}, got {value}")


def tracker_fields(*, cli_only: bool = False) -> list[dataclasses.Field]:
    """The fields of :class:`TrackerConfig` (only those the command line offers, with ``cli_only``)."""
    return [f for f in dataclasses.fields(TrackerConfig) if f.metadata["cli"] or not cli_only]
