"""Offline extension of a track past its ends: the frames before its first detection and after
its last, where the object is often still there (a far car not yet big enough for the segmenter,
one going behind a parked car, a car missed in a run that ends the sequence).

Once every frame is linked, the motion at each end of a track is known from its views there
(:class:`EndMotion`): a straight-line fit of the centroid and of the log of the size (the square
root of the area: a car approaching the camera grows by a constant factor a frame) over the end's
few views. :func:`extrapolate` moves the end's view on at that motion for ``extend_frames``
frames; the finish (:mod:`vis_annotate.track.finish`) writes those masks below the observed ones,
like the filled gaps.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from vis_annotate.masks import BoxedMask
from vis_annotate.track.config import TrackerConfig
from vis_annotate.track.state import Track

__all__ = ["EndMotion", "end_motion", "extrapolate"]


@dataclass(frozen=True)
class EndMotion:
    """A track's motion at one end, fitted over its views there.

    Attributes:
        t: the end's frame (the first or the last view).
        mask: the view there.
        centroid: ``[2]`` (x, y) fitted centroid at ``t``.
        velocity: ``[2]`` pixels a frame, None from a single view.
        log_size: fitted log of the size (square root of the area) at ``t``.
        scale_rate: change of ``log_size`` a frame (0 from a single view).
    """

    t: int
    mask: BoxedMask
    centroid: np.ndarray
    velocity: np.ndarray | None
    log_size: float
    scale_rate: float

    def at(self, t: int) -> tuple[np.ndarray, float]:
        """Centroid ``[2]`` and log size expected in frame ``t``."""
        dt = t - self.t
        c = self.centroid + (self.velocity * dt if self.velocity is not None else 0.0)
        return c, self.log_size + self.scale_rate * dt


def end_motion(track: Track, last: bool, views: int) -> EndMotion:
    """The motion at ``track``'s last end (``last``) or first, fitted over up to ``views`` views."""
    frames = sorted(track.observations)
    frames = frames[-views:] if last else frames[:views]
    t = frames[-1] if last else frames[0]
    masks = [track.observations[s].mask for s in frames]
    c = np.array([m.centroid() for m in masks])
    s = np.log(np.sqrt(np.array([max(m.area, 1) for m in masks], dtype=np.float64)))
    if len(frames) < 2:
        return EndMotion(t, masks[0], c[0], None, float(s[0]), 0.0)
    dt = np.array(frames, dtype=np.float64) - t
    A = np.stack([np.ones_like(dt), dt], axis=1)
    (c0, v), *_ = np.linalg.lstsq(A, c, rcond=None)
    (s0, rate), *_ = np.linalg.lstsq(A, s, rcond=None)
    return EndMotion(t, track.observations[t].mask, c0, v, float(s0), float(rate))


def extrapolate(track: Track, frames: int, config: TrackerConfig) -> Iterator[tuple[int, BoxedMask]]:
    """``(frame, mask)`` for up to ``extend_frames`` frames before ``track``'s first view and after
    its last (within ``frames``): the end's view scaled and moved at the end's fitted motion
    (``extend_views`` views), until the mask leaves the image. A track seen once is not extended."""
    k = config.extend_frames
    if k < 1:
        return
    for last in (False, True):
        end = end_motion(track, last, config.extend_views)
        if end.velocity is None:
            continue
        for step in range(1, k + 1):
            t = end.t + step if last else end.t - step
            if not 0 <= t < frames:
                break
            c, log_size = end.at(t)
            mask = end.mask.scaled(float(np.exp(log_size - end.log_size)))
            mask = mask.shifted(*(c - mask.centroid()))
            if mask.box is None:
                break
            yield t, mask
