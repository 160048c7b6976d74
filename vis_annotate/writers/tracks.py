"""``OUT/.state/<seq>/tracks.json``: what the tracker knows of each track that no other file keeps.

``{"tracks": [{"id", "category", "coco_category", "frames", "interpolated"}, ...]}``, one entry per
track in id order: ``id`` as written in the MOTS, instance-map and YouTube-VIS files, ``category``
its KITTI-MOTS class id, ``coco_category`` its COCO category id, ``frames`` the 0-based frame
indices whose mask is a matched detection and ``interpolated`` those whose mask was filled in by
gap interpolation or a track's extension past its ends (both sorted; a frame is in at most one).
The viewer and review lists read it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from vis_annotate.classes import DEFAULT_CLASS_MAP, mots_class_id
from vis_annotate.instances import TrackedSequence
from vis_annotate.writers.atomic import write_json

__all__ = ["tracks_summary", "write_tracks"]


def tracks_summary(tracked: TrackedSequence, class_map: Mapping[int, int] = DEFAULT_CLASS_MAP) -> dict[str, Any]:
    """The ``tracks.json`` content of a tracked sequence (layout in the module docstring)."""
    return {
        "tracks": [
            {
                "id": info.track_id,
                "category": mots_class_id(info.category_id, class_map),
                "coco_category": info.category_id,
                "frames": list(info.observed),
                "interpolated": list(info.interpolated),
            }
            for info in tracked.tracks
        ]
    }


def write_tracks(path: str | Path, tracked: TrackedSequence, class_map: Mapping[int, int] = DEFAULT_CLASS_MAP) -> None:
    """Write :func:`tracks_summary` to ``path`` as JSON, atomically."""
    write_json(path, tracks_summary(tracked, class_map))
