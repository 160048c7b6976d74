"""Per-frame instance id maps: ``instances/<seq>/<frame>.png``.

A single-channel 16-bit PNG whose pixel is ``class_id * 1000 + track_id`` (the KITTI-MOTS object
id, class ids from :mod:`vis_annotate.classes`), 0 for background: the same encoding as the
KITTI-MOTS png format and :mod:`vis_annotate.writers.mots`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from vis_annotate.classes import DEFAULT_CLASS_MAP, mots_class_id
from vis_annotate.instances import TrackedInstances
from vis_annotate.writers.atomic import write_bytes
from vis_annotate.writers.mots import object_id

__all__ = ["instance_map", "write_instance_map", "read_instance_map"]

# An id map is mostly 0 with a few flat regions: PNG's row filters gain nothing there but cost
# most of the encoding time.
_PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]


def instance_map(instances: TrackedInstances, class_map: Mapping[int, int] = DEFAULT_CLASS_MAP) -> np.ndarray:
    """The id map of one frame.

    Args:
        instances: tracked instances, masks ``[M, H, W]``, pairwise disjoint.
        class_map: COCO category id -> KITTI-MOTS class id.

    Returns:
        ``[H, W]`` uint16, ``class_id * 1000 + track_id`` inside each mask, 0 elsewhere.

    Raises:
        ValueError: two masks overlap (a pixel can hold one id only).
    """
    ids = np.zeros(instances.masks.shape[1:], dtype=np.uint16)
    for mask, tid, cat in zip(instances.boxed(), instances.track_ids, instances.category_ids):
        if mask.box is None:
            continue
        win = ids[mask.box[0] : mask.box[1], mask.box[2] : mask.box[3]]
        if win[mask.crop].any():
            raise ValueError("instance masks overlap; resolve overlaps before writing an id map")
        win[mask.crop] = object_id(mots_class_id(int(cat), class_map), int(tid))
    return ids


def write_instance_map(
    path: str | Path, instances: TrackedInstances, class_map: Mapping[int, int] = DEFAULT_CLASS_MAP
) -> None:
    """Write one frame's id map (see :func:`instance_map`) as a 16-bit PNG, atomically.

    Args:
        path: the ``.png`` file.
        instances: tracked instances, masks ``[M, H, W]``, pairwise disjoint.
        class_map: COCO category id -> KITTI-MOTS class id.
    """
    try:
        ids = instance_map(instances, class_map)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    ok, buf = cv2.imencode(".png", ids, _PNG_FAST)
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode the id map as PNG")
    write_bytes(path, buf)


def read_instance_map(path: str | Path) -> np.ndarray:
    """Read an id map written by :func:`write_instance_map`.

    Returns:
        ``[H, W]`` uint16.

    Raises:
        ValueError: the file is missing, unreadable, or not a single-channel 16-bit PNG.
    """
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if ids is None:
        raise ValueError(f"{path}: cannot read the instance id map (missing or not an image)")
    if ids.ndim != 2 or ids.dtype != np.uint16:
        raise ValueError(f"{path}: expected a single-channel 16-bit PNG, got {ids.dtype} {ids.shape}")
    return ids
