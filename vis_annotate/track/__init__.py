"""The tracker: linking instance masks through time (:mod:`.tracker`), its settings
(:mod:`.config`), the offline finish (:mod:`.finish`) and the review list of its doubtful
decisions (:mod:`.review`)."""

from vis_annotate import lazy_face

__getattr__, __all__ = lazy_face(
    __name__,
    {
        "config": ["TrackerConfig", "tracker_fields"],
        "tracker": [
            "Observation",
            "Cue",
            "Track",
            "MaskTracker",
            "track_sequence",
            "match",
            "canonical_order",
            "suppress_duplicates",
        ],
        "finish": ["finish_tracks", "interpolate_gaps"],
        "review": ["KINDS", "Link", "ReviewRules", "review_list"],
    },
)
