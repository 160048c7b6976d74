"""``coco_instances.json``: the tracks as an image-level COCO instances file, beside ``youtube_vis.json``.

Every frame is an image (``file_name`` ``<seq>/<stem>.jpg`` under ``image/``, as in
``youtube_vis.json``), every track's mask in a frame is an annotation with a compressed RLE
``segmentation``, ``area``, ``[x, y, w, h]`` ``bbox``, ``iscrowd`` 0 and the COCO category id of
its track. Extension fields readers ignore tie it to the videos: images carry ``video_id`` and
``frame_index``, annotations ``track_id`` (as in the MOTS and instance-map files) and ``score``.
``pycocotools.coco.COCO`` reads it as it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pycocotools import mask as mask_utils

__all__ = ["coco_instances"]


def coco_instances(ytvis: Mapping[str, Any]) -> dict[str, Any]:
    """The COCO instances dataset of a YouTube-VIS dataset with COCO category ids (a
    :func:`~vis_annotate.writers.ytvis.merge_ytvis` result): images numbered 1.. video by video,
    frame by frame; annotations 1.. in image order, then in the video's annotation order."""
    images, image_ids = [], {}
    for video in ytvis["videos"]:
        for t, file_name in enumerate(video["file_names"]):
            image_ids[video["id"], t] = len(images) + 1
            images.append(
                {
                    "id": len(images) + 1,
                    "file_name": file_name,
                    "height": video["height"],
                    "width": video["width"],
                    "video_id": video["id"],
                    "frame_index": t,
                }
            )
    per_image: dict[int, list[dict[str, Any]]] = {}
    for ann in ytvis["annotations"]:
        for t, seg in enumerate(ann["segmentations"]):
            if seg is None:
                continue
            h, w = seg["size"]
            rle = mask_utils.frPyObjects(dict(seg), h, w)
            image_id = image_ids[ann["video_id"], t]
            per_image.setdefault(image_id, []).append(
                {
                    "image_id": image_id,
                    "category_id": ann["category_id"],
                    "segmentation": {"size": [h, w], "counts": rle["counts"].decode("ascii")},
                    "area": ann["areas"][t],
                    "bbox": ann["bboxes"][t],
                    "iscrowd": 0,
                    "track_id": ann.get("track_id"),
                    "score": ann.get("score"),
                }
            )
    annotations = []
    for image_id in sorted(per_image):
        for ann in per_image[image_id]:
            annotations.append({"id": len(annotations) + 1, **ann})
    return {
        "info": {"description": "vis-annotate: every frame of youtube_vis.json as an image"},
        "licenses": [],
        "images": images,
        "annotations": annotations,
        "categories": list(ytvis["categories"]),
    }
