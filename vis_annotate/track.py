"""Linking instance masks through time.

The paper links an instance of frame t to one of frame t+1 when the mask warped by optical flow
and the detected mask are each other's best match with IoU above ``tau``, counted on the pixels
the forward-backward check finds non-occluded. This tracker keeps that score and goes beyond the
consecutive-frame rule in the ways users of trackers ask for:

- **Several motion cues.** A track is predicted into the next frame four ways: its mask warped
  pixel by pixel with the backward flow (the paper's cue, scored on non-occluded pixels), its mask
  translated to where the flow carried it (robust where the flow field is torn at thin or fast
  objects), its last whole shape translated at its own constant velocity (the SORT-family cue,
  right where the flow is wrong), and that shape moved onto a detection near where it was expected,
  its IoU damped by the distance (for young fast objects, whose flow is wrong and velocity not yet
  known). The affinity of a (track, detection) pair is the best score among the cues; pixels of a
  prediction that fall on another detection do not count against it (that object hides it).
- **One-to-one assignment over all pairs.** Pairs with affinity above ``tau`` and agreeing classes
  are matched by an optimal assignment (Hungarian) of the total affinity; with two candidates this
  is the paper's mutual-best rule. Detections are put in a canonical order first, so the result does
  not depend on the order they arrive in.
- **Lost tracks.** A track without a match stays alive for ``max_lost`` frames, its mask carried
  forward by the flow and by its velocity. When it is matched again, the frames in between get its
  mask interpolated along the path (offline, we know where it went); a track that never comes back
  writes nothing in the frames it was lost.
- **Clean-up.** Masks of a frame are made disjoint, tracks seen in fewer than ``min_hits`` frames
  are dropped (isolated false detections), and track ids are renumbered by size: track 1 has the
  largest maximum area over its frames.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from vis_annotate.classes import DEFAULT_CLASS_MAP
from vis_annotate.flow import warp_masks
from vis_annotate.instances import Detections, TrackedSequence
from vis_annotate.masks import BoxedMask, DetectionIndex, areas, bbox, iou_matrix, remove_overlaps, shift_mask

__all__ = ["TrackerConfig", "MaskTracker", "track_sequence", "match", "canonical_order", "suppress_duplicates"]


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of :class:`MaskTracker`.

    Attributes:
        tau: minimum affinity (IoU) to link; strict ``>`` as in the paper.
        max_lost: frames a track may go unmatched and still be re-linked.
        min_hits: tracks matched in fewer frames are dropped.
        motion: use the median-flow and constant-velocity cues (False: the paper's flow warp only).
        fill_gaps: write interpolated masks in the frames a re-linked track was lost.
        duplicate_iou: detections overlapping a higher-scored one by more than this IoU are
            duplicates (a segmenter's car and truck masks of one object) and removed.
        velocity_smoothing: weight of the new observation in the velocity estimate (0..1].
        whole_fraction: an observation touching another detection or the image border and smaller
            than this fraction of the track's last whole shape is partial (occluded or cut off): it
            updates neither the shape nor the velocity.
        noise_fraction: the same for an observation that touches nothing (looser: boundary noise).
        align_radius: the motion cues' predictions are aligned to each detection by up to this
            many pixels (their position is uncertain by about that much), the velocity cue's by a
            pixel more for each frame since the shape was seen, up to three times as many.
    """

    tau: float = 0.5
    max_lost: int = 10
    min_hits: int = 2
    motion: bool = True
    fill_gaps: bool = True
    duplicate_iou: float = 0.7
    velocity_smoothing: float = 0.6
    whole_fraction: float = 0.9
    noise_fraction: float = 0.7
    align_radius: int = 2


@dataclass
class _Track:
    uid: int
    group: int  # class group: detections of other groups never link
    last_frame: int
    mask: np.ndarray  # [H, W] bool, observed in frame `last_frame`
    carried: np.ndarray  # [H, W] bool, `mask` carried by the flow to the current frame
    shape: np.ndarray  # [H, W] bool, the last observation that looked whole (not occluded)
    shape_frame: int
    mask_c: np.ndarray  # [2] centroids (x, y) of `mask` and `shape`
    shape_c: np.ndarray
    velocity: np.ndarray | None = None  # [2] (x, y) pixels per frame; None until known
    confirmed: int = 0  # velocity updates from two whole observations (not from the flow)
    observations: dict[int, tuple[BoxedMask, int, float]] = field(default_factory=dict)
    # frame -> (mask, COCO category, score)


def _centroid(mask: np.ndarray, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """(x, y) centroid of a ``[H, W]`` mask (whose box may be given); NaN when empty."""
    box = box or bbox(mask)
    if box is None:
        return np.array([np.nan, np.nan])
    y0, _, x0, _ = box
    ys, xs = np.nonzero(mask[box[0] : box[1], box[2] : box[3]])
    return np.array([xs.mean() + x0, ys.mean() + y0])


def match(affinity: np.ndarray, tau: float, tie_break: np.ndarray | None = None) -> tuple[list[int], list[int]]:
    """One-to-one (row, column) pairs with affinity above ``tau``, by an optimal assignment.

    Inadmissible pairs cost one more than any admissible pair gains, so the assignment makes as
    many pairs as it can, then maximises their total affinity (a greedy pass over sorted pairs
    does neither). With two candidates this is the paper's mutual-best rule.

    Args:
        affinity: ``[N, M]``.
        tau: pairs need ``affinity > tau``.
        tie_break: ``[N]``, a tiny bonus per row for exact ties (higher wins).

    Returns:
        Matched row indices and column indices, in the same order.
    """
    admissible = affinity > tau
    if not admissible.any():
        return [], []
    score = affinity if tie_break is None else affinity + 1e-6 * tie_break[:, None]
    rows, cols = linear_sum_assignment(np.where(admissible, score, -1.0), maximize=True)
    keep = admissible[rows, cols]
    return rows[keep].tolist(), cols[keep].tolist()


def canonical_order(detections: Detections) -> Detections:
    """Detections sorted by a key of their content (area, then box, class, score), not arrival."""
    n = len(detections)
    if n < 2:
        return detections
    m = detections.masks
    a = areas(m)
    any_y, any_x = m.any(axis=2), m.any(axis=1)
    y0 = np.where(any_y.any(1), any_y.argmax(1), -1)
    x0 = np.where(any_x.any(1), any_x.argmax(1), -1)
    order = np.lexsort((-detections.scores, detections.category_ids, x0, y0, -a))
    return detections.select(order)


def suppress_duplicates(detections: Detections, iou: float) -> Detections:
    """Drop detections whose mask IoU with a higher-scored detection exceeds ``iou``."""
    if len(detections) < 2:
        return detections
    order = np.argsort(-detections.scores, kind="stable")
    ious = iou_matrix(detections.masks, detections.masks)
    keep: list[int] = []
    for i in order:
        if all(ious[i, j] <= iou for j in keep):
            keep.append(i)
    return detections.select(np.sort(keep))


class MaskTracker:
    """Online linking of per-frame detections; :meth:`finish` applies the offline clean-up.

    Call :meth:`update` once per frame in order, with the flows between the previous frame and
    this one (None for the first frame), then :meth:`finish` for the tracked sequence.

    Args:
        config: thresholds, see :class:`TrackerConfig`.
        class_map: COCO category id -> class id; detections link only within one class id.
    """

    def __init__(self, config: TrackerConfig = TrackerConfig(), class_map: Mapping[int, int] = DEFAULT_CLASS_MAP):
        self.config = config
        self.class_map = dict(class_map)
        self._tracks: list[_Track] = []  # alive (active or lost)
        self._finished: list[_Track] = []
        self._frame = -1
        self._next_uid = 1
        self._shape: tuple[int, int] | None = None

    def update(
        self,
        detections: Detections,
        flow: np.ndarray | None = None,
        flow_back: np.ndarray | None = None,
        valid: np.ndarray | None = None,
    ) -> None:
        """Link the detections of the next frame.

        Args:
            detections: this frame's detections (any order, may overlap).
            flow: ``[H, W, 2]`` flow from the previous frame to this one.
            flow_back: ``[H, W, 2]`` flow from this frame to the previous one.
            valid: ``[H, W]`` bool, this frame's non-occluded pixels (IoU of the flow cue is
                counted there only); None counts every pixel.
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
        if t > 0:
            self._advance(flow, flow_back)
        index = DetectionIndex(dets.masks)
        affinity = self._affinity(index, groups, valid)
        matched_tracks, matched_dets = self._assign(affinity)

        for ti, di in zip(matched_tracks, matched_dets):
            self._observe(self._tracks[ti], dets, index, di, t)
        for di in sorted(set(range(len(dets))) - set(matched_dets)):
            mask = dets.masks[di]
            c = _centroid(mask, index.boxes[di])
            track = _Track(
                uid=self._next_uid,
                group=int(groups[di]),
                last_frame=t,
                mask=mask,
                carried=mask,
                shape=mask,
                shape_frame=t,
                mask_c=c,
                shape_c=c,
            )
            track.observations[t] = (BoxedMask.of(mask), int(dets.category_ids[di]), float(dets.scores[di]))
            self._next_uid += 1
            self._tracks.append(track)

        alive = []
        for track in self._tracks:
            if t - track.last_frame > self.config.max_lost:
                self._finished.append(track)
            else:
                alive.append(track)
        self._tracks = alive

    def _prepare(self, detections: Detections) -> Detections:
        known = np.array([int(c) in self.class_map for c in detections.category_ids], dtype=bool)
        dets = detections.select(known)
        dets = suppress_duplicates(dets, self.config.duplicate_iou)
        dets = canonical_order(dets)
        if len(dets) > 1:
            disjoint = remove_overlaps(dets.masks, dets.scores)
            dets = Detections(disjoint, dets.category_ids, dets.scores)
            dets = dets.select(areas(dets.masks) > 0)
        return dets

    def _advance(self, flow: np.ndarray, flow_back: np.ndarray) -> None:
        """Carry every alive track's mask into the current frame with the flow."""
        if not self._tracks:
            return
        carried = warp_masks(np.stack([tr.carried for tr in self._tracks]), flow_back)
        for track, mask in zip(self._tracks, carried):
            if track.velocity is None and track.last_frame == self._frame - 1:
                # A track seen once: its first velocity guess is the median flow inside it.
                vals = flow[track.mask]
                if len(vals):
                    track.velocity = np.median(vals, axis=0).astype(np.float64)
            track.carried = mask

    def _predictions(self, track: _Track) -> list[tuple[np.ndarray, int]]:
        """The track's mask predicted into the current frame, one per cue, each with the radius
        (pixels) its position is uncertain by."""
        preds = [(track.carried, 0)]
        if self.config.motion:
            r = self.config.align_radius
            # The observed mask moved to where the flow carried it (its centroid's displacement).
            c = _centroid(track.carried)
            if not np.isnan(c).any():
                preds.append((shift_mask(track.mask, *(c - track.mask_c)), r))
            # The whole shape moved at the track's own velocity; its error grows with the time.
            if track.velocity is not None:
                dt = self._frame - track.shape_frame
                preds.append((shift_mask(track.shape, *(track.velocity * dt)), min(r + dt - 1, 3 * r)))
        return preds

    def _affinity(self, index: DetectionIndex, groups: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
        n, m = len(self._tracks), len(index)
        if n == 0 or m == 0:
            return np.zeros((n, m))
        flow_preds, motion_preds, radii, owner = [], [], [], []
        for i, track in enumerate(self._tracks):
            (flow_pred, _), *motion = self._predictions(track)
            flow_preds.append(flow_pred)
            for pred, radius in motion:
                motion_preds.append(pred)
                radii.append(radius)
                owner.append(i)
        # The flow cue is scored on non-occluded pixels (the paper's rule); shifted shapes on all.
        aff = index.iou(flow_preds, valid)
        if motion_preds:
            motion_aff = index.aligned_iou(motion_preds, radii)
            np.maximum.at(aff, np.array(owner), motion_aff)
        same_class = np.array([tr.group for tr in self._tracks])[:, None] == groups[None, :]
        if self.config.motion:
            aff = np.maximum(aff, self._shape_affinity(index, same_class))
        return np.where(same_class, aff, 0.0)

    def _shape_affinity(self, index: DetectionIndex, same_class: np.ndarray) -> np.ndarray:
        """The shape cue: the track's shape moved onto each nearby detection (centroids aligned),
        its IoU there damped by how far the detection is from where the track was expected.

        This links objects whose flow is wrong and whose velocity is not known yet (a fast object
        in its first frames). The expected position is uncertain by a fraction of the object's size,
        more for a track whose velocity only the flow has told so far, and growing while it is lost.
        """
        n, m = same_class.shape
        out = np.zeros((n, m))
        det_c = np.array([_centroid(d, box) for d, box in zip(index.masks, index.boxes)])
        for i, track in enumerate(self._tracks):
            box = bbox(track.shape)
            if box is None:
                continue
            size = max(box[1] - box[0], box[3] - box[2])
            dt = self._frame - track.shape_frame
            c_shape = track.shape_c
            expected = c_shape + (track.velocity * dt if track.velocity is not None else 0.0)
            sigma = (0.15 * size + 2.0 if track.confirmed else 0.5 * size + 5.0) * np.sqrt(dt)
            for j in np.flatnonzero(same_class[i]):
                d = np.linalg.norm(det_c[j] - expected)
                if d > 3 * sigma:
                    continue
                moved = shift_mask(track.shape, *(det_c[j] - c_shape))
                iou = index.aligned_iou([moved], 1, columns=[j])[0, j]
                out[i, j] = iou * np.exp(-0.5 * (d / sigma) ** 2)
        return out

    def _assign(self, affinity: np.ndarray) -> tuple[list[int], list[int]]:
        # Recently seen tracks win ties against long-lost ones.
        recency = np.array([self._frame - tr.last_frame for tr in self._tracks], dtype=np.float64)
        return match(affinity, self.config.tau, tie_break=-recency)

    def _observe(self, track: _Track, dets: Detections, index: DetectionIndex, di: int, t: int) -> None:
        mask = dets.masks[di]
        c = _centroid(mask, index.boxes[di])
        # A partial view (occluded by a neighbour, or much smaller than the track's shape) would
        # bias the velocity through its centroid and the next prediction through its shape: it
        # updates neither. A 1-px boundary error changes a thin object's area by a fifth, hence the
        # loose area test for views that touch nothing.
        area, shape_area = np.count_nonzero(mask), np.count_nonzero(track.shape)
        touching = index.touches_others(di)
        whole = area >= (self.config.whole_fraction if touching else self.config.noise_fraction) * shape_area
        if whole:
            v_new = (c - track.shape_c) / (t - track.shape_frame)
            a = self.config.velocity_smoothing
            track.velocity = (
                v_new if track.velocity is None or not track.confirmed else a * v_new + (1 - a) * track.velocity
            )
            track.shape, track.shape_frame, track.shape_c = mask, t, c
            track.confirmed += 1
        track.mask, track.mask_c = mask, c
        track.carried = mask
        track.last_frame = t
        track.observations[t] = (BoxedMask.of(mask), int(dets.category_ids[di]), float(dets.scores[di]))

    def finish(self) -> TrackedSequence:
        """The tracked sequence: one :class:`TrackedInstances` per frame given to :meth:`update`."""
        if self._shape is None:
            return TrackedSequence([], 0, 0)
        tracks = [tr for tr in self._finished + self._tracks if len(tr.observations) >= self.config.min_hits]
        h, w = self._shape
        # (track, mask, observed?) per frame; interpolated masks only fill what observed ones leave.
        per_frame: list[list[tuple[_Track, BoxedMask, bool]]] = [[] for _ in range(self._frame + 1)]
        for track in tracks:
            for t, (mask, _, _) in track.observations.items():
                per_frame[t].append((track, mask, True))
            if self.config.fill_gaps:
                for t, mask in _interpolate_gaps(track):
                    per_frame[t].append((track, BoxedMask.of(mask), False))

        disjoint: list[list[tuple[_Track, BoxedMask]]] = []
        max_area: dict[int, int] = {}
        for items in per_frame:
            kept = []
            if items:
                priority = [(2.0 if observed else 1.0) + m.area * 1e-9 for _, m, observed in items]
                masks = remove_overlaps(np.stack([m.full() for _, m, _ in items]), np.array(priority))
                for (track, _, _), mask in zip(items, masks):
                    boxed = BoxedMask.of(mask)
                    if boxed.box is not None:
                        kept.append((track, boxed))
                        max_area[track.uid] = max(max_area.get(track.uid, 0), boxed.area)
            disjoint.append(kept)

        # Track ids by size: the largest maximum area first; ties by first frame, then creation.
        live = sorted(
            (tr for tr in tracks if tr.uid in max_area),
            key=lambda tr: (-max_area[tr.uid], min(tr.observations), tr.uid),
        )
        new_id = {tr.uid: i + 1 for i, tr in enumerate(live)}
        category = {tr.uid: _track_category(tr) for tr in live}
        frames = [
            [(mask, new_id[tr.uid], category[tr.uid], _nearest_score(tr, t)) for tr, mask in items]
            for t, items in enumerate(disjoint)
        ]
        return TrackedSequence(frames, h, w)


def _nearest_score(track: _Track, t: int) -> float:
    """Score of the observation at ``t``, or of the nearest one for an interpolated mask."""
    nearest = t if t in track.observations else min(track.observations, key=lambda s: (abs(s - t), s))
    return track.observations[nearest][2]


def _track_category(track: _Track) -> int:
    """The COCO category with the highest total score over the track's observations."""
    totals: dict[int, float] = {}
    for _, cat, score in track.observations.values():
        totals[cat] = totals.get(cat, 0.0) + score
    return max(sorted(totals), key=lambda c: totals[c])


def _interpolate_gaps(track: _Track) -> Iterator[tuple[int, np.ndarray]]:
    """Masks for the frames between two observations: the nearer observed shape, moved along the
    straight line between the two centroids."""
    frames = sorted(track.observations)
    for t0, t1 in zip(frames, frames[1:]):
        if t1 - t0 < 2:
            continue
        m0, m1 = track.observations[t0][0].full(), track.observations[t1][0].full()
        c0, c1 = _centroid(m0), _centroid(m1)
        for t in range(t0 + 1, t1):
            s = (t - t0) / (t1 - t0)
            c = c0 + s * (c1 - c0)
            src, cs = (m0, c0) if s <= 0.5 else (m1, c1)
            yield t, shift_mask(src, *(c - cs))


def track_sequence(
    detections: Iterable[Detections],
    flows: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray | None]],
    config: TrackerConfig = TrackerConfig(),
    class_map: Mapping[int, int] = DEFAULT_CLASS_MAP,
) -> TrackedSequence:
    """Track a whole sequence held in memory.

    Args:
        detections: per frame, ``T`` items.
        flows: per consecutive pair, ``T - 1`` items ``(flow t->t+1, flow t+1->t, valid of t+1)``.
        config: tracker parameters.
        class_map: COCO category id -> class id.

    Returns:
        ``T`` tracked frames.
    """
    tracker = MaskTracker(config, class_map)
    flows = iter(flows)
    for t, dets in enumerate(detections):
        if t == 0:
            tracker.update(dets)
        else:
            try:
                f, b, valid = next(flows)
            except StopIteration:
                raise ValueError(f"flows end before frame {t}: expected one per consecutive frame pair") from None
            tracker.update(dets, f, b, valid)
    return tracker.finish()
