"""Corrections of a finished dataset: the track edits format and ``vis-annotate fix``.

- :mod:`~vis_annotate.fix.edits`: the edit file (``EDITS.json``, versioned), parsed and checked;
- :mod:`~vis_annotate.fix.sequence`: a sequence's tracks as an editable model, the edits applied;
- :mod:`~vis_annotate.fix.apply`: every file made from the tracks rewritten, atomically per sequence;
- :mod:`~vis_annotate.fix.record`: what is recorded, and what a later run does with fixed sequences.
"""

from vis_annotate.fix.edits import FORMAT, OPS, VERSION, EditError, parse_edits, read_edits, tracks_digest
from vis_annotate.fix.record import EditsWouldBeLost, refuse_to_undo

__all__ = [
    "FORMAT",
    "OPS",
    "VERSION",
    "EditError",
    "EditsWouldBeLost",
    "parse_edits",
    "read_edits",
    "refuse_to_undo",
    "tracks_digest",
    "fix",
    "recover",
]


def __getattr__(name: str):
    # fix / recover pull in numpy, cv2 and the writers: only when asked for.
    if name in ("fix", "recover", "FixSummary"):
        from vis_annotate.fix import apply

        return getattr(apply, name)
    raise AttributeError(f"module 'vis_annotate.fix' has no attribute {name!r}")
