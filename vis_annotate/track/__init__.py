"""The tracker: linking instance masks through time (:mod:`.tracker`), from the bottom up.

- :mod:`.config`: every setting (:class:`TrackerConfig`), light to import.
- :mod:`.state`: one followed object (:class:`Track`, its observations and motion cues).
- :mod:`.appearance`: what an object looks like (the colour histogram of its mask).
- :mod:`.matching`: the box pre-filter and scores of a frame's detections, the one-to-one
  assignment, canonical order, duplicate suppression.
- :mod:`.extend`: a track's motion at its ends, and its extension past them.
- :mod:`.finish`: the offline finish (gap filling, extension, ``min_hits``, disjoint masks, ids by size).
- :mod:`.review`: the review list of the doubtful decisions.
- :mod:`.tracker`: :class:`MaskTracker`, which uses all of them.
"""

from vis_annotate import lazy_face

__getattr__, __all__ = lazy_face(
    __name__,
    {
        "config": ["TrackerConfig", "tracker_fields"],
        "state": ["Observation", "Cue", "Track", "boundary_variants"],
        "appearance": ["colour_histogram", "similarity"],
        "matching": ["DetectionIndex", "match", "canonical_order", "suppress_duplicates"],
        "tracker": ["MaskTracker", "track_sequence"],
        "finish": ["finish_tracks", "interpolate_gaps"],
        "extend": ["EndMotion", "end_motion", "extrapolate"],
        "review": ["KINDS", "Link", "ReviewRules", "review_list"],
    },
)
