"""The state of one followed object: its observations, its motion, its predictions.

A :class:`Track` is carried into each new frame by the flow (:meth:`Track.advance`), predicted
there by its motion cues (:meth:`Track.motion_cues`, each a :class:`Cue`, scored grown and shrunk
by a pixel a side: :func:`boundary_variants`) and takes the detection matched to it
(:meth:`Track.observe`, an :class:`Observation`). Everything that uses a track (the tracker, its
offline finish, the review list) imports it from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vis_annotate.masks import BoxedMask
from vis_annotate.track.config import TrackerConfig

__all__ = ["Observation", "Cue", "Track", "boundary_variants"]


@dataclass(frozen=True)
class Observation:
    """A detection matched to a track in one frame.

    Attributes:
        mask: the detection's mask (disjoint from the frame's other detections).
        category: its COCO category id.
        score: its confidence.
    """

    mask: BoxedMask
    category: int
    score: float


@dataclass(frozen=True)
class Cue:
    """One motion cue's prediction of a track in the current frame.

    Attributes:
        name: what moved the mask there (``"median flow"``, ``"velocity"``).
        mask: the predicted mask.
        radius: pixels its position is uncertain by: it is aligned to each detection by up to this.
    """

    name: str
    mask: BoxedMask
    radius: int


class Track:
    """One object followed through the frames.

    It starts on a detection that no track matched; :meth:`advance` carries it into each new frame
    with the flow and :meth:`observe` takes the detection matched to it there. In the frames
    without a match it is lost.

    Args:
        uid: creation number (ids are reassigned by size at the end).
        group: class id; detections of other class ids never link.
        t: the frame it starts in.
        first: the detection it starts on.

    Attributes:
        observations: frame -> the detection matched there.
        last_frame: the last frame it was observed in.
        mask: the last observation's mask, and ``mask_c`` its ``[2]`` centroid (x, y).
        carried: ``mask`` carried by the flow into the current frame.
        shape: the last observation that looked whole (not occluded or cut off), seen in
            ``shape_frame``, and ``shape_c`` its centroid.
        velocity: ``[2]`` (x, y) pixels per frame, None until known.
        confirmed: velocity updates from two whole observations (not from the flow).
        colours: ``[colour_levels**3]`` colour histogram of its views
            (:func:`~vis_annotate.track.appearance.colour_histogram`, a running mean), None while
            no frame was given.
        hidden_frame: the last frame it was lost in with its prediction behind a nearer detection
            (-1: never).
    """

    #: Weight of a new view in :attr:`colours`: a few views decide it, and one view (a sliver at an
    #: occluder's edge, a car/truck blend) does not.
    COLOUR_WEIGHT = 0.3

    def __init__(self, uid: int, group: int, t: int, first: Observation, colours: np.ndarray | None = None):
        c = first.mask.centroid()
        self.uid, self.group = uid, group
        self.observations: dict[int, Observation] = {t: first}
        self.last_frame = t
        self.mask, self.mask_c = first.mask, c
        self.carried = first.mask
        self.shape, self.shape_frame, self.shape_c = first.mask, t, c
        self.velocity: np.ndarray | None = None
        self.confirmed = 0
        self.colours = colours
        self.hidden_frame = -1

    @property
    def first_frame(self) -> int:
        """The first frame it was observed in."""
        return min(self.observations)

    def size(self) -> int:
        """The longer side of its last whole shape's box, pixels."""
        y0, y1, x0, x1 = self.shape.box
        return max(y1 - y0, x1 - x0)

    def add_colours(self, colours: np.ndarray | None) -> None:
        """Take a view's colour histogram into :attr:`colours`."""
        if colours is None:
            return
        a = self.COLOUR_WEIGHT
        self.colours = colours if self.colours is None else a * colours + (1 - a) * self.colours

    def advance(self, carried: BoxedMask, flow: np.ndarray, t: int) -> None:
        """Move into frame ``t``: ``carried`` is the mask warped by the flow; a track seen once (in
        the frame before) takes its first velocity guess from the median flow ``[H, W, 2]`` inside it."""
        if self.velocity is None and self.last_frame == t - 1 and self.mask.box is not None:
            y0, y1, x0, x1 = self.mask.box
            self.velocity = np.median(flow[y0:y1, x0:x1][self.mask.crop], axis=0).astype(np.float64)
        self.carried = carried

    def motion_cues(self, t: int, config: TrackerConfig) -> list[Cue]:
        """The motion cues' predictions of the track in frame ``t`` (the flow warp is :attr:`carried`)."""
        r = config.align_radius
        cues = []
        c = self.carried.centroid()
        if not np.isnan(c).any():
            moved = self.mask.shifted(*(c - self.mask_c))
            cues += [Cue("median flow", m, r) for m in boundary_variants(moved, config)]
        if self.velocity is not None:
            dt = t - self.shape_frame
            radius = min(r + config.align_growth * (dt - 1), config.align_growth_limit * r)
            moved = self.shape.shifted(*(self.velocity * dt))
            cues += [Cue("velocity", m, radius) for m in boundary_variants(moved, config)]
        return cues

    def expected_position(self, t: int, config: TrackerConfig) -> tuple[np.ndarray, float]:
        """Where the shape cue expects the track's centroid in frame ``t`` (``[2]`` x, y), and by
        how many pixels (sigma) that may be off."""
        y0, y1, x0, x1 = self.shape.box
        size = max(y1 - y0, x1 - x0)
        dt = t - self.shape_frame
        expected = self.shape_c + (self.velocity * dt if self.velocity is not None else 0.0)
        if self.confirmed:
            sigma = config.shape_spread * size + config.shape_spread_px
        else:
            sigma = config.shape_spread_unconfirmed * size + config.shape_spread_unconfirmed_px
        return expected, sigma * np.sqrt(dt)

    def observe(
        self, obs: Observation, t: int, touching: bool, config: TrackerConfig, colours: np.ndarray | None = None
    ) -> None:
        """Take ``obs`` as the track's detection in frame ``t``; ``touching``: it touches another
        detection or the image border (so it may be partial); ``colours``: its colour histogram."""
        self.add_colours(colours)
        c = obs.mask.centroid()
        # A partial view (occluded by a neighbour, or much smaller than the track's shape) would
        # bias the velocity through its centroid and the next prediction through its shape: it
        # updates neither.
        fraction = config.whole_fraction if touching else config.noise_fraction
        if obs.mask.area >= fraction * self.shape.area:
            v_new = (c - self.shape_c) / (t - self.shape_frame)
            a = config.velocity_smoothing
            self.velocity = (
                v_new if self.velocity is None or not self.confirmed else a * v_new + (1 - a) * self.velocity
            )
            self.shape, self.shape_frame, self.shape_c = obs.mask, t, c
            self.confirmed += 1
        self.mask, self.mask_c = obs.mask, c
        self.carried = obs.mask
        self.last_frame = t
        self.observations[t] = obs


def boundary_variants(mask: BoxedMask, config: TrackerConfig) -> list[BoxedMask]:
    """``mask``, and grown and shrunk by ``config.boundary_px`` on each side of its box when its box's
    shorter side is at most ``config.boundary_max_side`` pixels (where a pixel can decide the IoU)."""
    if mask.box is None or not config.boundary_px:
        return [mask]
    h, w = mask.crop.shape
    if min(h, w) > config.boundary_max_side:
        return [mask]
    b = 2 * config.boundary_px
    return [mask, mask.resized(h + b, w + b), mask.resized(h - b, w - b)]
