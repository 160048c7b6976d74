"""Linking instance masks through time: the online tracker.

The paper links an instance of frame t to one of frame t+1 when the mask warped by optical flow
and the detected mask are each other's best match with IoU above ``tau``, counted on the pixels
the forward-backward check finds non-occluded. This tracker keeps that score and goes beyond the
consecutive-frame rule in the ways users of trackers ask for:

- **Several motion cues.** A :class:`Track` is predicted into the next frame four ways: its mask
  warped pixel by pixel with the backward flow (the paper's cue, scored on non-occluded pixels),
  its mask translated to where the flow carried it (robust where the flow field is torn at thin or
  fast objects), its last whole shape translated at its own constant velocity (the SORT-family
  cue, right where the flow is wrong), and that shape moved onto a detection near where it was
  expected, its IoU damped by the distance (for young fast objects, whose flow is wrong and
  velocity not yet known). The translated predictions of small objects (``boundary_max_side``) are
  also scored grown and shrunk by a pixel a side (a segmenter's boundary is off by that much,
  which decides a small object's IoU).
  The affinity of a (track, detection) pair is the best score among the cues; pixels of a
  prediction that fall on another detection do not count against it (that object hides it). Only
  pairs whose boxes, grown by the cue's reach, overlap are scored at all.
- **One-to-one assignment over all pairs.** Pairs with affinity above ``tau`` and agreeing classes
  are matched by an optimal assignment (Hungarian) of their total affinity, weighted by the
  colours' agreement (a pair left out scores nothing); with two candidates this is the paper's
  mutual-best rule. Pairs above the lower ``tau_leftover`` compete in it at ``leftover_weight`` of
  their score (a near car growing fast is predicted poorly, but nothing else claims it).
  Detections are put in a canonical order first, so the result does not depend on the order they
  arrive in.
- **Lost tracks.** A track without a match stays alive for ``max_lost`` frames, its mask carried
  forward by the flow and by its velocity. A lost track whose prediction fits a detection that
  another track took (the two never seen in one frame) is joined into it: one object, two fragments.

The offline finish (gap filling, extension past a track's ends, ``min_hits``, disjoint masks, ids
by size) is :mod:`vis_annotate.track.finish`; every setting is a field of
:class:`~vis_annotate.track.config.TrackerConfig`; the review list of the doubtful decisions is
:mod:`vis_annotate.track.review`. A new cue is a new :class:`Cue` from
:meth:`Track.motion_cues` (scored by aligned IoU) or a new affinity term in
:meth:`MaskTracker._affinity`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from vis_annotate.classes import DEFAULT_CLASS_MAP
from vis_annotate.flow.methods import warp_masks
from vis_annotate.instances import Detections, TrackedSequence
from vis_annotate.masks import BoxedMask, remove_overlaps
from vis_annotate.track.appearance import colour_histogram, similarity
from vis_annotate.track.config import TrackerConfig
from vis_annotate.track.finish import finish_tracks
from vis_annotate.track.matching import DetectionIndex, canonical_order, match, suppress_duplicates
from vis_annotate.track.review import Link, review_list
from vis_annotate.track.state import Observation, Track, boundary_variants

__all__ = ["MaskTracker", "track_sequence"]

#: Pixels a young track's view needs before its colours re-identify it: a sliver's few pixels at an
#: occluder's edge are as much boundary blend as object.
_REID_MIN_AREA = 30

#: The version of this stage's code, part of every sequence's digest: bump it by hand when a change
#: makes the stage's output differ, so that sequences made before are annotated again on resume.
# 3: the colours in the assignment's score (colour_weight 2); 4: the review list's repeats of a
# place at half doubt; 5: tracks extended a frame past their ends (extend_frames 1), filled masks
# mostly hidden by nearer ones not written (fill_min_visible 0.5); 6: colour histograms of 16 levels a
# channel (colour_levels 16, colour_weight 8), hidden tracks re-identified by them (reid_similarity 0.7,
# reid_gate 1, max_lost_hidden 30), lost tracks kept from detections of other colours (colour_veto
# 0.4), and the review list's short_track counting a track's frames from its first observation to
# its last (not the extension frames); 7: the assignment maximises the total score, no longer the
# number of pairs first, and the pairs below tau compete in it at half their score
# (leftover_weight 0.5), no longer in a second round; 8: near-duplicate detections of one score
# (an imported file without scores) are suppressed in their canonical order, not in the file's, and
# a detection overlapping ones scored higher that keeps under 0.3 of its pixels is dropped
# (min_kept_share).
CODE_VERSION = 8


@dataclass(frozen=True)
class _FrameDetections:
    """A frame's detections ready to link: known classes, no duplicates, canonical order, disjoint."""

    masks: list[BoxedMask]
    category_ids: np.ndarray  # [M] COCO ids
    scores: np.ndarray  # [M]

    def observation(self, j: int) -> Observation:
        return Observation(self.masks[j], int(self.category_ids[j]), float(self.scores[j]))


class MaskTracker:
    """Online linking of per-frame detections; :meth:`finish` applies the offline clean-up.

    Call :meth:`update` once per frame in order, with the flows between the previous frame and
    this one (None for the first frame), then :meth:`finish` for the tracked sequence and
    :meth:`review` for its review list (each link's numbers are recorded as it is made).

    Args:
        config: every setting, see :class:`TrackerConfig` (None: the defaults).
        class_map: COCO category id -> class id; detections link only within one class id.
    """

    def __init__(self, config: TrackerConfig | None = None, class_map: Mapping[int, int] = DEFAULT_CLASS_MAP):
        self.config = config or TrackerConfig()
        self.class_map = dict(class_map)
        self._tracks: list[Track] = []  # alive (active or lost)
        self._finished: list[Track] = []
        self._frame = -1
        self._next_uid = 1
        self._shape: tuple[int, int] | None = None
        self._links: list[Link] = []
        self._review: list[dict] | None = None

    def update(
        self,
        detections: Detections,
        flow: np.ndarray | None = None,
        flow_back: np.ndarray | None = None,
        valid: np.ndarray | None = None,
        image: np.ndarray | None = None,
    ) -> None:
        """Link the detections of the next frame.

        Args:
            detections: this frame's detections (any order, may overlap), masks ``[N, H, W]``.
            flow: ``[H, W, 2]`` flow from the previous frame to this one.
            flow_back: ``[H, W, 2]`` flow from this frame to the previous one.
            valid: ``[H, W]`` bool, this frame's non-occluded pixels (IoU of the flow cue is
                counted there only); None counts every pixel.
            image: ``[H, W, 3]`` uint8, the frame: its colours weigh in the assignment
                (``colour_weight``) and re-identify lost tracks (``reid_similarity``); None: no colour cues.
        """
        self._frame += 1
        t = self._frame
        h, w = detections.masks.shape[1:]
        if self._shape is None:
            self._shape = (h, w)
        elif self._shape != (h, w):
            raise ValueError(
                f"frame {t}: detections are {h}x{w}, earlier frames were {self._shape[0]}x{self._shape[1]}"
            )
        if t > 0 and (flow is None or flow_back is None):
            raise ValueError(f"frame {t}: flows from the previous frame are required")

        dets = self._prepare(detections)
        groups = np.array([self.class_map[int(c)] for c in dets.category_ids], dtype=np.int64)
        if t > 0 and self._tracks:
            for track, carried in zip(self._tracks, warp_masks([tr.carried for tr in self._tracks], flow_back)):
                track.advance(carried, flow, t)
        index = DetectionIndex(dets.masks, (h, w))
        cfg = self.config
        reid = image is not None and cfg.reid_similarity < 1.0
        veto = image is not None and (reid or cfg.colour_veto > 0)
        seen = image is not None and (veto or cfg.colour_weight > 0)
        colours = [colour_histogram(image, m, cfg.colour_levels) if seen else None for m in dets.masks]
        affinity, flow_iou = self._affinity(index, groups, valid)
        agree = self._colour_agreement(affinity, colours) if seen else None
        if veto:
            self._veto_colours(affinity, agree)
        matched_tracks, matched_dets = self._assign(affinity, self._colour_preference(affinity, agree))
        self._record_links(affinity, flow_iou, matched_tracks, matched_dets)

        for ti, di in zip(matched_tracks, matched_dets):
            self._tracks[ti].observe(dets.observation(di), t, index.touches_others(di), cfg, colours[di])
        if cfg.merge_iou < 1.0:
            self._merge_fragments(affinity, matched_tracks, matched_dets)
        for di in sorted(set(range(len(index))) - set(matched_dets)):
            self._tracks.append(Track(self._next_uid, int(groups[di]), t, dets.observation(di), colours[di]))
            self._next_uid += 1
        if reid:
            self._reidentify(t)
        if cfg.max_lost_hidden > cfg.max_lost or reid:
            for track in self._tracks:
                if track.last_frame < t and self._hidden(track, index):
                    track.hidden_frame = t

        alive = []
        for track in self._tracks:
            lost = t - track.last_frame
            hidden = lost <= cfg.max_lost_hidden and track.hidden_frame > track.last_frame
            (alive if lost <= cfg.max_lost or hidden else self._finished).append(track)
        self._tracks = alive

    def _hidden(self, track: Track, index: DetectionIndex) -> bool:
        """Whether nearer detections (their boxes' bottom edges lower in the frame than the
        prediction's: on a ground plane seen from above, lower is nearer) cover at least
        ``hidden_fraction`` of the lost ``track``'s flow-carried mask or of its shape moved at its
        velocity. (The carried mask alone is the last, partial view beside the occluder.) A track
        last seen at the frame's border left it: never hidden."""
        if not len(index) or _at_border(track.mask):
            return False
        predictions = [track.carried]
        if track.velocity is not None:
            predictions.append(track.shape.shifted(*(track.velocity * (self._frame - track.shape_frame))))
        for pred in predictions:
            if pred.box is None:
                continue
            y0, y1, x0, x1 = pred.box
            owners = index.owner[y0:y1, x0:x1][pred.crop]
            nearer = np.flatnonzero(index.boxes[:, 1] > y1)
            if np.isin(owners, nearer).sum() >= self.config.hidden_fraction * pred.area:
                return True
        return False

    def _veto_colours(self, affinity: np.ndarray, agree: np.ndarray) -> None:
        """Zero the affinity of a lost track to each detection whose colours do not agree with its
        own (``agree``, :meth:`_colour_agreement`): above ``colour_veto`` for a track missed in a
        frame or more (the reach of its motion cues grows with the frames lost and takes in
        neighbours of other paints), above ``reid_similarity`` for one kept alive past ``max_lost``
        only because it is hidden (``max_lost_hidden``): its motion cues have drifted for so long
        that they fit whatever comes out from behind the occluder."""
        cfg = self.config
        for i, track in enumerate(self._tracks):
            missed = self._frame - track.last_frame - 1
            if track.colours is None or missed < 1:
                continue
            hidden_long = missed >= cfg.max_lost and cfg.reid_similarity < 1.0
            floor = cfg.reid_similarity if hidden_long else cfg.colour_veto
            if floor <= 0:
                continue
            for j in np.flatnonzero(affinity[i]):
                if not agree[i, j] > floor:  # NaN: the detection has no colours
                    affinity[i, j] = 0.0

    def _reidentify(self, t: int) -> None:
        """Join each young track into the lost track whose colours it shares (``reid_similarity``)
        and that was last seen before it, near where the lost track was expected in frame ``t``
        (``reid_gate``); among several candidates an optimal assignment of the similarities decides."""
        cfg = self.config
        young = [y for y in self._tracks if y.last_frame == t and len(y.observations) <= cfg.reid_young]
        # Only a track hidden by a nearer detection since its last view: one lost by misses is the
        # motion cues' to find, and one that left the frame is gone.
        lost = [k for k in self._tracks if k.last_frame < t and k.hidden_frame > k.last_frame]
        young = [y for y in young if y.colours is not None and y.mask.area >= _REID_MIN_AREA]
        lost = [k for k in lost if k.colours is not None]
        if not young or not lost:
            return
        score = np.zeros((len(lost), len(young)))
        for i, old in enumerate(lost):
            expected = [old.expected_position(t, cfg)[0], old.carried.centroid()]
            expected = [e for e in expected if not np.isnan(e).any()]
            for j, new in enumerate(young):
                if new.group != old.group or new.first_frame <= old.last_frame:
                    continue
                if min(np.linalg.norm(new.mask_c - e) for e in expected) <= cfg.reid_gate * old.size():
                    score[i, j] = similarity(old.colours, new.colours)
        joined = set()
        for i, j in zip(*match(score, cfg.reid_similarity)):
            self._join(young[j], lost[i])
            joined.add(id(lost[i]))
        if joined:
            self._tracks = [track for track in self._tracks if id(track) not in joined]

    def _join(self, keeper: Track, other: Track) -> None:
        """``other``'s views become ``keeper``'s (one object, two fragments; ``keeper`` is the
        current one); the caller removes ``other``."""
        keeper.observations.update(other.observations)
        if other.colours is not None and keeper.colours is not None:
            # The older fragment has seen the object longer: its colours weigh as much as the new one's.
            keeper.colours = 0.5 * (keeper.colours + other.colours)
        self._links = [replace(k, uid=keeper.uid) if k.uid == other.uid else k for k in self._links]

    def _record_links(self, affinity: np.ndarray, flow_iou: np.ndarray, rows: list[int], cols: list[int]) -> None:
        """Keep what the review list needs of this frame's links (:class:`~vis_annotate.track.review.Link`):
        each one's affinity, its best competitor in its row or column, and the flow cue's score
        (``flow_iou``, the ``[tracks, detections]`` flow cue :meth:`_affinity` scored)."""
        if not rows:
            return
        others = affinity.copy()
        others[rows, cols] = 0.0  # a link's own entry: every other entry of its row and column competes
        runner_up = np.maximum(others[rows].max(axis=1), others[:, cols].max(axis=0))
        for k, (i, j) in enumerate(zip(rows, cols)):
            scores = float(affinity[i, j]), float(runner_up[k]), float(flow_iou[i, j])
            self._links.append(Link(self._frame, self._tracks[i].uid, *scores))

    def _merge_fragments(self, affinity: np.ndarray, rows: list[int], cols: list[int]) -> None:
        """Join each unmatched track into the track that took the detection it fits by more than
        ``merge_iou``, where the two were never observed in one frame: they are fragments of one
        object (its track was lost, a new one started on it, and now the old prediction finds it)."""
        holder = dict(zip(cols, rows))
        joined = set()
        for i in sorted(set(range(len(self._tracks))) - set(rows)):
            lost = self._tracks[i]
            for j in np.argsort(-affinity[i], kind="stable"):
                if affinity[i, j] <= self.config.merge_iou:
                    break
                keeper = self._tracks[holder[j]] if j in holder else None
                if keeper is not None and not keeper.observations.keys() & lost.observations.keys():
                    self._join(keeper, lost)
                    joined.add(i)
                    break
        if joined:
            self._tracks = [track for i, track in enumerate(self._tracks) if i not in joined]

    def _prepare(self, detections: Detections) -> _FrameDetections:
        known = np.array([int(c) in self.class_map for c in detections.category_ids], dtype=bool)
        cats, scores = detections.category_ids[known], detections.scores[known]
        masks = [BoxedMask.of(detections.masks[i]) for i in np.flatnonzero(known)]  # no [N, H, W] copy
        # In canonical order first: which of two near-duplicates of one score goes must not depend
        # on the order the detections came in.
        order = canonical_order(masks, cats, scores)
        masks, cats, scores = [masks[i] for i in order], cats[order], scores[order]
        keep = suppress_duplicates(masks, scores, self.config.duplicate_iou)  # sorted: the order stays
        masks, cats, scores = [masks[i] for i in keep], cats[keep], scores[keep]
        disjoint = remove_overlaps(masks, scores)
        kept = np.array(
            [d.box is not None and d.area >= self.config.min_kept_share * m.area for m, d in zip(masks, disjoint)],
            dtype=bool,
        )
        return _FrameDetections([d for d, k in zip(disjoint, kept) if k], cats[kept], scores[kept])

    def _affinity(
        self, index: DetectionIndex, groups: np.ndarray, valid: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``[tracks, detections]`` affinity (the best score of the cues, 0 across classes) and the
        flow cue's own score among them (the review list reports it for each link)."""
        n, m = len(self._tracks), len(index)
        if n == 0 or m == 0:
            return np.zeros((n, m)), np.zeros((n, m))
        # Only pairs of one class are scored. The flow cue is scored on non-occluded pixels (the
        # paper's rule); the motion cues on all, aligned by their uncertainty.
        same_class = np.array([track.group for track in self._tracks])[:, None] == groups[None, :]
        # (DetectionIndex never scores pairs whose boxes cannot meet: 300 detections are 90000 pairs.)
        flow_iou = index.iou([track.carried for track in self._tracks], valid, same_class)
        affinity = flow_iou.copy()
        if self.config.motion:
            t, cfg = self._frame, self.config
            cues = [(i, cue) for i, track in enumerate(self._tracks) for cue in track.motion_cues(t, cfg)]
            if cues:
                owner = np.array([i for i, _ in cues])
                masks, radii = [cue.mask for _, cue in cues], [cue.radius for _, cue in cues]
                np.maximum.at(affinity, owner, index.aligned_iou(masks, radii, same_class[owner]))
            affinity = np.maximum(affinity, self._shape_affinity(index, same_class))
        return affinity, flow_iou

    def _shape_affinity(self, index: DetectionIndex, same_class: np.ndarray) -> np.ndarray:
        """The shape cue: each track's shape moved onto each nearby detection of its class
        (centroids aligned), its IoU there damped by how far the detection is from where the track
        was expected (:meth:`Track.expected_position`).

        This links objects whose flow is wrong and whose velocity is not known yet (a fast object
        in its first frames).
        """
        cfg = self.config
        out = np.zeros(same_class.shape)
        centroids = index.centroids
        for i, track in enumerate(self._tracks):
            expected, sigma = track.expected_position(self._frame, cfg)
            d = np.linalg.norm(centroids - expected, axis=1)
            near = np.flatnonzero(same_class[i] & (d <= cfg.shape_gate * sigma))
            if not len(near):
                continue
            variants = boundary_variants(track.shape, cfg)
            for j in near:
                moved = [variant.shifted(*(centroids[j] - track.shape_c)) for variant in variants]
                iou = index.aligned_iou_with(moved, cfg.shape_align_radius, j)
                out[i, j] = iou * np.exp(-0.5 * (d[j] / sigma) ** 2)
        return out

    def _colour_agreement(self, affinity: np.ndarray, colours: list[np.ndarray | None]) -> np.ndarray:
        """``[tracks, detections]`` the colour similarity of each pair the affinity admits, NaN for
        the others and where either has no histogram; computed once for the veto and the
        assignment, summed over each detection's non-zero bins (a far car fills a few dozen of 4096)."""
        out = np.full(affinity.shape, np.nan)
        support = [None if c is None else np.flatnonzero(c) for c in colours]
        for i, j in zip(*np.nonzero(affinity)):
            a, b = self._tracks[i].colours, colours[j]
            if a is not None and b is not None:
                out[i, j] = similarity(a, b, support[j])
        return out

    def _colour_preference(self, affinity: np.ndarray, agree: np.ndarray | None) -> np.ndarray | None:
        """``[tracks, detections]`` what the assignment maximises: the affinity times the colour
        similarity ``agree`` of track and detection to the power ``colour_weight`` (None: the
        affinity). Between two neighbouring cars whose motion cues fit either about as well, the
        colours decide; which pairs may link at all is still the affinity's to say."""
        w = self.config.colour_weight
        if w <= 0 or agree is None:
            return None
        out = affinity.copy()
        for i, j in zip(*np.nonzero(affinity)):
            if not np.isnan(agree[i, j]):
                out[i, j] *= agree[i, j] ** w
        return out

    def _assign(self, affinity: np.ndarray, preference: np.ndarray | None = None) -> tuple[list[int], list[int]]:
        """The ``(rows, cols)`` linked: pairs above ``tau`` at their score (``preference``, else
        the affinity), those above ``tau_leftover`` at ``leftover_weight`` of it."""
        cfg = self.config
        # Recently seen tracks win ties against long-lost ones.
        recency = np.array([self._frame - track.last_frame for track in self._tracks], dtype=np.float64)
        if cfg.tau_leftover >= cfg.tau:
            return match(affinity, cfg.tau, tie_break=-recency, score=preference)
        score = affinity if preference is None else preference
        if cfg.leftover_weight > 0:
            score = np.where(affinity > cfg.tau, score, cfg.leftover_weight * score)
            return match(affinity, cfg.tau_leftover, tie_break=-recency, score=score)
        # Two rounds: the tracks and detections the first left link at the lower affinity, so a
        # poorly predicted track never takes a detection a better fit took.
        rows, cols = match(affinity, cfg.tau, tie_break=-recency, score=score)
        free_rows = np.setdiff1d(np.arange(affinity.shape[0]), rows)
        free_cols = np.setdiff1d(np.arange(affinity.shape[1]), cols)
        sub = np.ix_(free_rows, free_cols)
        r, c = match(affinity[sub], cfg.tau_leftover, -recency[free_rows], score[sub])
        return rows + free_rows[r].tolist(), cols + free_cols[c].tolist()

    def finish(self) -> TrackedSequence:
        """The tracked sequence: one frame of instances per call of :meth:`update`; its review list
        is :meth:`review` from then on."""
        if self._shape is None:
            self._review = []
            return TrackedSequence([], 0, 0)
        tracks = self._finished + self._tracks
        tracked, ids = finish_tracks(tracks, self._frame + 1, self._shape, self.config)
        self._review = review_list(tracked, tracks, ids, self._links, self.config)
        return tracked

    def review(self) -> list[dict]:
        """The review list of the finished sequence (:mod:`vis_annotate.track.review`), worst doubt first.

        Raises:
            RuntimeError: :meth:`finish` has not run.
        """
        if self._review is None:
            raise RuntimeError("the review list is made by MaskTracker.finish(), which has not run")
        return self._review


def _at_border(mask: BoxedMask) -> bool:
    """Whether ``mask`` touches the frame's border."""
    y0, y1, x0, x1 = mask.box
    return y0 == 0 or x0 == 0 or y1 == mask.size[0] or x1 == mask.size[1]


def track_sequence(
    detections: Iterable[Detections],
    flows: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray | None]],
    config: TrackerConfig | None = None,
    class_map: Mapping[int, int] = DEFAULT_CLASS_MAP,
    images: Iterable[np.ndarray] | None = None,
) -> TrackedSequence:
    """Track a whole sequence held in memory.

    Args:
        detections: per frame, ``T`` items.
        flows: per consecutive pair, ``T - 1`` items ``(flow t->t+1, flow t+1->t, valid of t+1)``.
        config: tracker settings (None: the defaults).
        class_map: COCO category id -> class id.
        images: ``T`` frames ``[H, W, 3]`` uint8 (for the colour cues), or None.

    Returns:
        ``T`` tracked frames.
    """
    tracker = MaskTracker(config, class_map)
    flows = iter(flows)
    images = iter(images) if images is not None else None
    for t, dets in enumerate(detections):
        image = next(images, None) if images is not None else None
        if t == 0:
            tracker.update(dets, image=image)
        else:
            try:
                f, b, valid = next(flows)
            except StopIteration:
                raise ValueError(f"flows end before frame {t}: expected one per consecutive frame pair") from None
            tracker.update(dets, f, b, valid, image)
    return tracker.finish()
