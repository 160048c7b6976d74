"""KITTI-MOTS txt: one line per object per frame.

``<frame> <obj_id> <class_id> <height> <width> <rle>`` with ``frame`` the 0-based index in the
sorted frame list, ``obj_id = class_id * 1000 + track_id`` and ``rle`` the COCO compressed RLE
counts of the object's mask. Masks of one frame must not overlap (TrackEval rejects them).

The object id is also the pixel value of the id maps (``instances/<seq>/<frame>.png``): it is
made by :func:`object_id` and read by :func:`split_object_id`, here only.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TypeVar

import numpy as np
from pycocotools import mask as mask_utils

from vis_annotate import rle
from vis_annotate.classes import DEFAULT_CLASS_MAP, mots_class_id
from vis_annotate.instances import TrackedInstances
from vis_annotate.writers.atomic import atomic_path

IdArray = TypeVar("IdArray", int, np.ndarray)

__all__ = ["OBJECT_ID_BASE", "MotsObject", "object_id", "split_object_id", "mots_lines", "write_mots", "read_mots"]

#: KITTI-MOTS object ids are ``class_id * OBJECT_ID_BASE + track_id``, track ids 1..999.
OBJECT_ID_BASE = 1000


def object_id(class_id: int, track_id: int) -> int:
    """KITTI-MOTS object id ``class_id * 1000 + track_id``.

    Raises:
        ValueError: a track id outside 1..999, which the encoding cannot hold.
    """
    if not 1 <= track_id < OBJECT_ID_BASE:
        raise ValueError(
            f"track id {track_id} does not fit the KITTI-MOTS encoding, which holds tracks 1..999 a sequence "
            "(split the video, or drop short tracks with a higher --min-hits)"
        )
    return class_id * OBJECT_ID_BASE + track_id


def split_object_id(ids: IdArray) -> tuple[IdArray, IdArray]:
    """The class ids and track ids of KITTI-MOTS object ids (one id, or an array of any shape).

    Background (0) gives class 0 and track 0.
    """
    return ids // OBJECT_ID_BASE, ids % OBJECT_ID_BASE


def mots_lines(
    frame_index: int, instances: TrackedInstances, class_map: Mapping[int, int] = DEFAULT_CLASS_MAP
) -> list[str]:
    """The KITTI-MOTS lines of one frame (no trailing newlines).

    Raises:
        ValueError: two masks overlap (KITTI-MOTS's masks are disjoint: TrackEval refuses the file),
            or a track id the encoding cannot hold.
    """
    _, h, w = instances.masks.shape
    taken = np.zeros((h, w), bool)
    lines = []
    for mask, tid, cat in zip(instances.boxed(), instances.track_ids, instances.category_ids):
        if mask.box is None:
            continue
        win = taken[mask.box[0] : mask.box[1], mask.box[2] : mask.box[3]]
        if win[mask.crop].any():
            raise ValueError(f"frame {frame_index}: instance masks overlap (KITTI-MOTS masks are disjoint)")
        win |= mask.crop
        cls = mots_class_id(int(cat), class_map)
        # The compressed counts of the mask's runs (pycocotools' encoding, from the crop).
        counts = mask_utils.frPyObjects({"size": [h, w], "counts": mask.runs()}, h, w)["counts"].decode("ascii")
        lines.append(f"{frame_index} {object_id(cls, int(tid))} {cls} {h} {w} {counts}")
    return lines


def write_mots(
    path: str | Path,
    frames: Iterable[TrackedInstances],
    class_map: Mapping[int, int] = DEFAULT_CLASS_MAP,
) -> None:
    """Write one sequence's KITTI-MOTS txt (an empty file when there are no objects).

    Raises:
        ValueError: overlapping masks (names the file and the frame), or a track id the encoding
            cannot hold (names the file).
    """
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        for t, instances in enumerate(frames):
            try:
                lines = mots_lines(t, instances, class_map)
            except ValueError as e:
                raise ValueError(f"{path}: {e}") from None
            f.write("".join(line + "\n" for line in lines))


class MotsObject:
    """One line of a KITTI-MOTS file, decoded lazily."""

    __slots__ = ("frame", "object_id", "class_id", "height", "width", "counts")

    def __init__(self, frame: int, object_id: int, class_id: int, height: int, width: int, counts: str):
        self.frame = frame
        self.object_id = object_id
        self.class_id = class_id
        self.height = height
        self.width = width
        self.counts = counts

    @property
    def track_id(self) -> int:
        return split_object_id(self.object_id)[1]

    def mask(self) -> np.ndarray:
        """``[H, W]`` bool mask."""
        return rle.decode({"size": [self.height, self.width], "counts": self.counts})


def read_mots(path: str | Path) -> list[MotsObject]:
    """Parse a KITTI-MOTS txt file.

    Raises:
        ValueError: a line does not have the six fields of the format, or its mask is not an RLE of
            its size (names file and line).
    """
    objects = []
    with open(path) as f:
        for lineno, line in enumerate(f, 1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != 6:
                raise ValueError(f"{path}:{lineno}: expected 6 space-separated fields, got {len(fields)}")
            try:
                t, oid, cls, h, w = (int(x) for x in fields[:5])
            except ValueError:
                raise ValueError(f"{path}:{lineno}: the first five fields must be integers") from None
            try:  # pycocotools takes a bad string without a word (and can loop forever on it)
                rle.runs({"size": [h, w], "counts": fields[5]})
            except ValueError as e:
                raise ValueError(f"{path}:{lineno}: the mask is not an RLE of {h}x{w} ({e})") from None
            objects.append(MotsObject(t, oid, cls, h, w, fields[5]))
    return objects
