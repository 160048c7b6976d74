"""YouTube-VIS class lists, for users who train VIS models on ``youtube_vis.json``.

``youtube_vis.json`` keeps the COCO category ids the detections came with (person 1, bicycle 2,
car 3, motorcycle 4, bus 6, train 7, truck 8) unless the run asks for a YouTube-VIS class list
(``--ytvis-classes 2019`` or ``2021``): then its ``categories`` are that list's 40 classes and each
track's category is the list's counterpart of its COCO class. COCO classes the list lacks
(bicycle and bus in both) have no counterpart: their tracks are left out of that file and counted
in ``manifest.json`` (``ytvis_classes.dropped``). The other files keep every track.

The lists are the benchmarks' own (YouTube-VIS 2019 and 2021 ``categories``, ids 1..40).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

from vis_annotate.classes import COCO_NAMES

__all__ = ["YTVIS_CLASS_LISTS", "SCHEMES", "COCO_TO_YTVIS", "relabel"]

_2019 = (
    "person giant_panda lizard parrot skateboard sedan ape dog snake monkey hand rabbit duck cat cow fish train "
    "horse turtle bear motorbike giraffe leopard fox deer owl surfboard airplane truck zebra tiger elephant "
    "snowboard boat shark mouse frog eagle earless_seal tennis_racket"
).split()
_2021 = (
    "airplane bear bird boat car cat cow deer dog duck earless_seal elephant fish flying_disc fox frog giant_panda "
    "giraffe horse leopard lizard monkey motorbike mouse parrot person rabbit shark skateboard snake snowboard "
    "squirrel surfboard tennis_racket tiger train truck turtle whale zebra"
).split()

#: Scheme -> category id -> name (ids 1..40, as the benchmarks number them).
YTVIS_CLASS_LISTS: dict[str, dict[int, str]] = {
    "2019": dict(enumerate(_2019, 1)),
    "2021": dict(enumerate(_2021, 1)),
}
#: What ``--ytvis-classes`` accepts: ``coco`` keeps the COCO ids.
SCHEMES = ("coco", "2019", "2021")

# COCO name -> the class list's name (2019 calls a car "sedan"; both call a motorcycle "motorbike").
_NAMES = {
    "2019": {"person": "person", "car": "sedan", "motorcycle": "motorbike", "train": "train", "truck": "truck"},
    "2021": {"person": "person", "car": "car", "motorcycle": "motorbike", "train": "train", "truck": "truck"},
}
#: Scheme -> COCO category id -> the list's category id (COCO classes without one are absent).
COCO_TO_YTVIS: dict[str, dict[int, int]] = {
    scheme: {
        coco_id: {name: cid for cid, name in YTVIS_CLASS_LISTS[scheme].items()}[names[coco_name]]
        for coco_id, coco_name in COCO_NAMES.items()
        if coco_name in names
    }
    for scheme, names in _NAMES.items()
}


def relabel(dataset: Mapping[str, Any], scheme: str) -> tuple[dict[str, Any], dict[str, int]]:
    """``dataset`` (a :func:`~vis_annotate.writers.ytvis.merge_ytvis` result, COCO ids) in the
    class list ``scheme``; returns it and the number of tracks left out per COCO class name.

    Annotation ids are numbered again 1.. in order, so the file stays dense.

    Raises:
        ValueError: an unknown scheme.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"--ytvis-classes must be one of {SCHEMES}, got {scheme!r}")
    if scheme == "coco":
        return dict(dataset), {}
    to_list = COCO_TO_YTVIS[scheme]
    kept, dropped = [], Counter()
    for ann in dataset["annotations"]:
        if ann["category_id"] not in to_list:
            dropped[COCO_NAMES.get(ann["category_id"], str(ann["category_id"]))] += 1
            continue
        kept.append({**ann, "id": len(kept) + 1, "category_id": to_list[ann["category_id"]]})
    categories = [
        {"id": cid, "name": name, "supercategory": "object"} for cid, name in YTVIS_CLASS_LISTS[scheme].items()
    ]
    return {**dataset, "annotations": kept, "categories": categories}, dict(sorted(dropped.items()))
