"""What the viewer shows of a sequence, as small JSON: tracks, their frames, masks as polygons, review.

Tracks come from the id maps (``instances/<seq>/*.png``: what the dataset holds). When the run
left ``.state/<seq>/tracks.json`` (the frames where the tracker matched a detection and the
frames it filled by gap interpolation), each track's frames are split into those two kinds;
without it the frames are only known as "seen". The review list is
``manifest["sequences"][seq]["review"]``: entries ``{"kind", "track", "frame", "doubt",
"message", "detail"}``, worst doubt first.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vis_annotate.instances import frame_runs
from vis_annotate.render import class_name, track_color

__all__ = ["mask_polygons", "read_tracks_file", "review_entries", "track_summaries"]

log = logging.getLogger(__name__)


def mask_polygons(mask: np.ndarray, tolerance: float = 0.5) -> list[list[int]]:
    """The outline of a mask as polygons through its edge pixels, for an SVG path drawn with the
    even-odd fill rule (outer boundaries and holes are both listed).

    Vertices are pixel indices (u, v), simplified to within ``tolerance`` pixels of the traced
    boundary; pixel (u, v)'s centre is at (u + 0.5, v + 0.5) in an SVG whose ``viewBox`` is the
    frame, ``0 0 W H`` (the viewer adds the half pixel).

    Args:
        mask: ``[H, W]`` bool.
        tolerance: largest distance of the simplified outline from the traced one, in pixels.

    Returns:
        Polygons ``[u0, v0, u1, v1, ...]``.
    """
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    return [cv2.approxPolyDP(c, tolerance, True).reshape(-1).tolist() for c in contours]


def read_tracks_file(path: Path, n_frames: int) -> dict[int, dict[str, list[int]]] | None:
    """``.state/<seq>/tracks.json`` as ``{track id: {"frames": [...], "interpolated": [...]}}``;
    None when the file does not exist.

    Raises:
        ValueError: the file is not valid JSON, lacks a field, or lists a frame outside
            ``0..n_frames-1``; the message names the file and the track.
    """
    if not path.is_file():
        return None
    try:
        tracks = json.loads(path.read_text())["tracks"]
        out = {}
        for track in tracks:
            tid = int(track["id"])
            entry = {key: sorted(int(t) for t in track.get(key, [])) for key in ("frames", "interpolated")}
            bad = [t for t in entry["frames"] + entry["interpolated"] if not 0 <= t < n_frames]
            if bad:
                raise ValueError(f"track {tid} lists frame {bad[0]}, the sequence has {n_frames} frames")
            out[tid] = entry
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: expected {{'tracks': [{{'id', 'frames', 'interpolated'}}, ...]}} ({e!r})") from None
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return out


_REVIEW_FIELDS = {"kind": str, "track": int, "frame": int, "doubt": float, "message": str}


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _has_type(value: Any, kind: type) -> bool:
    if kind is str:
        return isinstance(value, str)
    return _is_number(value) and (kind is float or float(value).is_integer())


def review_entries(manifest_path: Path, sequence: Mapping[str, Any], name: str, n_frames: int) -> list[dict] | None:
    """The review list of a sequence, checked and sorted worst doubt first (ties: in the list's order,
    which the tracker gives by the numbers behind the doubts);
    None when the manifest has none for it (a run from before review lists existed).

    Args:
        manifest_path: ``manifest.json``, for messages.
        sequence: ``manifest["sequences"][name]``.
        name: the sequence.
        n_frames: its number of frames.

    Raises:
        ValueError: an entry lacks a field, has one of the wrong type, a frame out of range or a
            doubt outside [0, 1]; the message names the file and the entry.
    """
    review = sequence.get("review")
    if review is None:
        return None
    where = f"{manifest_path}: sequences.{name}.review"
    if not isinstance(review, list):
        raise ValueError(f"{where}: expected a list of entries, got {type(review).__name__}")
    out = []
    for i, entry in enumerate(review):
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where}[{i}]: expected an object, got {type(entry).__name__}")
        item: dict[str, Any] = {}
        for key, kind in _REVIEW_FIELDS.items():
            value = entry.get(key)
            if not _has_type(value, kind):
                raise ValueError(f"{where}[{i}]: field {key!r} must be {kind.__name__}, got {value!r}")
            item[key] = kind(value)
        if not 0 <= item["frame"] < n_frames:
            raise ValueError(f"{where}[{i}]: frame {item['frame']} outside 0..{n_frames - 1}")
        if not 0.0 <= item["doubt"] <= 1.0:
            raise ValueError(f"{where}[{i}]: doubt {item['doubt']} outside [0, 1]")
        detail = entry.get("detail") or {}
        if not isinstance(detail, Mapping):
            raise ValueError(f"{where}[{i}]: field 'detail' must be an object, got {detail!r}")
        item["detail"] = {str(k): v for k, v in detail.items() if _is_number(v)}
        out.append(item)
    return sorted(out, key=lambda e: -e["doubt"])  # stable: equal doubts keep the list's order (by their numbers)


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def track_summaries(
    seen: Mapping[int, set[int]],
    classes: Mapping[int, int],
    tracks_file: Mapping[int, Mapping[str, list[int]]] | None,
    review: list[dict] | None,
) -> list[dict]:
    """One record per track of the id maps, ordered by id.

    Args:
        seen: track id -> frames where the id maps hold it.
        classes: track id -> KITTI-MOTS class id.
        tracks_file: :func:`read_tracks_file`'s result, or None.
        review: :func:`review_entries`' result, or None.

    Returns:
        ``{"id", "class", "class_name", "color", "length", "first", "last", "matched",
        "interpolated", "flagged"}`` per track; frame sets as :func:`runs`. Without a tracks file
        every seen frame counts as matched and ``interpolated`` is None (unknown).
    """
    flagged: dict[int, set[int]] = {}
    for entry in review or []:
        flagged.setdefault(entry["track"], set()).add(entry["frame"])
    stale = set(tracks_file or {}) ^ set(seen)
    if tracks_file is not None and stale:
        log.warning("tracks.json and the id maps disagree on tracks %s: the id maps win", sorted(stale)[:10])
    out = []
    for tid in sorted(seen):
        frames = seen[tid]
        known = tracks_file.get(tid) if tracks_file is not None else None
        interpolated = frames & set(known["interpolated"]) if known is not None else None
        out.append(
            {
                "id": tid,
                "class": classes[tid],
                "class_name": class_name(classes[tid]),
                "color": _hex(track_color(tid)),
                "length": len(frames),
                "first": min(frames),
                "last": max(frames),
                "matched": frame_runs(frames - (interpolated or set())),
                "interpolated": None if interpolated is None else frame_runs(interpolated),
                "flagged": sorted(flagged.get(tid, ())),
            }
        )
    return out
