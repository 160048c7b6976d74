"""Instance segmentation behind one interface: detections imported from a COCO JSON, or Mask R-CNN.

A :class:`Segmenter` gives the :class:`~vis_annotate.instances.Detections` of frame ``index`` of a
sequence, from the sequence (an importer looks the frame up by name) and the frame's pixels (a
network looks at them). Both keep only the potentially moving COCO classes (person, bicycle, car,
motorcycle, bus, train, truck) scored at least ``min_score``; a batch of frames gets the
detections its frames get one at a time (Mask R-CNN runs the batch in one forward pass).
:func:`build_segmenter` makes one by name.
"""

from __future__ import annotations

import functools
import json
import logging
import math
from collections import defaultdict
from collections.abc import Collection
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
from pycocotools import mask as mask_utils

from vis_annotate import rle
from vis_annotate.classes import MOVING_COCO_IDS
from vis_annotate.instances import Detections
from vis_annotate.models.inference import Runtime
from vis_annotate.models.weights import file_record, load_weights, weights_path

if TYPE_CHECKING:
    from vis_annotate.sources import Sequence

__all__ = ["COCO_CATEGORIES", "Segmenter", "CocoJsonSegmenter", "MaskRCNNSegmenter", "SEGMENTERS", "build_segmenter"]


_NAMES = (
    "person bicycle car motorcycle airplane bus train truck boat traffic_light fire_hydrant _ stop_sign "
    "parking_meter bench bird cat dog horse sheep cow elephant bear zebra giraffe _ backpack umbrella _ _ "
    "handbag tie suitcase frisbee skis snowboard sports_ball kite baseball_bat baseball_glove skateboard "
    "surfboard tennis_racket bottle _ wine_glass cup fork knife spoon bowl banana apple sandwich orange "
    "broccoli carrot hot_dog pizza donut cake chair couch potted_plant bed _ dining_table _ _ toilet _ tv "
    "laptop mouse remote keyboard cell_phone microwave oven toaster sink refrigerator _ book clock vase "
    "scissors teddy_bear hair_drier toothbrush"
)  # "_": an id COCO left unused
#: The COCO detection categories (id -> name) a file's ``categories`` are placed by.
COCO_CATEGORIES: dict[int, str] = {
    i: name.replace("_", " ") for i, name in enumerate(_NAMES.split(), start=1) if name != "_"
}
_COCO_IDS = {name: i for i, name in COCO_CATEGORIES.items()}
_NAME_ALIASES = {"pedestrian": "person", "motorbike": "motorcycle", "bike": "bicycle"}

#: The version of this stage's code, part of every sequence's digest: bump it by hand when a change
#: makes the stage's output differ, so that sequences made before are annotated again on resume.
CODE_VERSION = 3  # 2: polygons of fewer than three points skipped; 3: crowd regions, masks of no pixel

log = logging.getLogger(__name__)


class Segmenter(Protocol):
    """Detections of frames of a sequence, one at a time or a batch at a time."""

    def __call__(self, sequence: Sequence, index: int, rgb: np.ndarray) -> Detections:
        """Detections of frame ``index`` of ``sequence``, whose pixels are ``rgb`` ``[H, W, 3]`` uint8;
        masks ``[N, H, W]`` at the frame's size."""
        ...

    def batch(self, sequence: Sequence, indices: list[int], rgbs: list[np.ndarray]) -> list[Detections]:
        """Detections of frames ``indices`` of ``sequence`` (pixels ``rgbs``), the same as one at a time."""
        ...


class CocoJsonSegmenter:
    """Detections of any off-the-shelf segmenter, imported from a COCO dataset-style JSON.

    ``images[]`` carry a unique ``id`` and ``file_name`` ``<seq>/<frame file>`` (and optionally the
    frame file's ``height`` and ``width``); ``annotations[]`` carry ``image_id``, ``category_id``,
    ``segmentation`` (RLE with compressed or uncompressed counts, or polygons) and
    optionally ``score`` (in [0, 1]; 1.0 when absent). Crowd regions (``iscrowd`` set) and masks
    that cover no pixel are skipped with a warning. Masks are in the pixels of the frame files, and
    are then cropped and resized (nearest) as the frames are, or in the pixels of the frames as
    written to ``image/`` (a segmenter run on those), and are then taken as they are. A mask of any
    other size is an error, never stretched.

    ``category_id`` is a COCO id, unless the file has ``categories[]`` that name its ids (a
    segmenter's own label map, 1 = car, 2 = person): then each id means the COCO category of its
    name (:data:`COCO_CATEGORIES`, or ``pedestrian`` / ``motorbike``), and a name that is no COCO
    category is refused where an annotation uses it.

    Args:
        path: the JSON file.
        min_score: detections scored below are dropped.
        classes: COCO category ids to keep.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is empty, not valid JSON, or lacks the COCO fields, or two images
            share an id or a file name (names file and entry).
    """

    def __init__(self, path: str | Path, *, min_score: float = 0.5, classes: Collection[int] = MOVING_COCO_IDS):
        self.path = Path(path)
        self.min_score = min_score
        self.classes = frozenset(int(c) for c in classes)
        if not self.path.is_file():
            raise FileNotFoundError(f"detections file {self.path} does not exist")
        text = self.path.read_text(errors="replace")
        if not text.strip():
            raise ValueError(
                f"{self.path}: the file is empty (expected a COCO JSON object with 'images' and 'annotations')"
            )
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{self.path}: not valid JSON ({e})") from None
        if not isinstance(data, dict) or not isinstance(data.get("images"), list) or "annotations" not in data:
            raise ValueError(f"{self.path}: expected a COCO dataset JSON object with 'images' and 'annotations' lists")
        self._images = self._read_images(data["images"])
        ids = {img["id"] for img in self._images.values()}
        self._anns: dict[object, list[dict]] = defaultdict(list)
        if not isinstance(data["annotations"], list):
            raise ValueError(f"{self.path}: 'annotations' must be a list, got {type(data['annotations']).__name__}")
        to_coco = self._category_map(data.get("categories"))
        crowds = 0
        for ann in data["annotations"]:
            self._check_annotation(ann, ids)
            if ann.get("iscrowd"):
                crowds += 1
                continue
            if to_coco is not None:
                ann = self._to_coco(ann, to_coco)
            self._anns[ann["image_id"]].append(ann)
        if crowds:
            log.warning(
                "%s: %d annotation(s) with iscrowd set skipped: a crowd region is many objects, not one to track",
                self.path,
                crowds,
            )
        if not self._images:
            raise ValueError(f"{self.path}: lists no images (expected entries with file_name '<seq>/<frame file>')")
        self._sequence: Sequence | None = None
        self._frame_names: list[str] = []

    def _read_images(self, images: list) -> dict[str, dict]:
        """The image entries by file name, checked."""
        by_name: dict[str, dict] = {}
        by_id: dict[object, str] = {}
        for img in images:
            if not isinstance(img, dict) or "file_name" not in img:
                raise ValueError(f"{self.path}: an entry of 'images' has no 'file_name': {str(img)[:200]}")
            name = str(img["file_name"])
            if name in by_name:
                raise ValueError(f"{self.path}: file_name {name!r} is listed twice (expected '<seq>/<frame file>')")
            image_id = img.get("id")
            if not isinstance(image_id, int | str) or isinstance(image_id, bool):
                raise ValueError(f"{self.path}: image {name!r} has no 'id' (an integer), got {image_id!r}")
            if image_id in by_id:
                raise ValueError(
                    f"{self.path}: images {by_id[image_id]!r} and {name!r} share the id {image_id!r} "
                    "(every image needs its own id)"
                )
            for key in ("height", "width"):
                value = img.get(key)
                if key in img and not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                    raise ValueError(f"{self.path}: image {name!r}: {key} must be a positive integer, got {value!r}")
            by_id[image_id] = name
            by_name[name] = img
        return by_name

    def _category_map(self, categories: object) -> dict[int, int | str] | None:
        """The file's category id -> COCO id (or the name no COCO category has), None when the file
        names no categories (its ids are COCO's)."""
        if categories is None or categories == []:
            return None
        if not isinstance(categories, list) or not all(isinstance(c, dict) and "id" in c for c in categories):
            raise ValueError(f"{self.path}: 'categories' must be a list of objects with an 'id' and a 'name'")
        if not any("name" in c for c in categories):
            return None  # ids without names: nothing says they are not COCO's
        to_coco: dict[int, int | str] = {}
        for c in categories:
            if c["id"] in to_coco:
                raise ValueError(f"{self.path}: category id {c['id']!r} is listed twice in 'categories'")
            name = " ".join(str(c.get("name", "")).lower().replace("_", " ").split())
            name = _NAME_ALIASES.get(name, name)
            to_coco[c["id"]] = _COCO_IDS.get(name, str(c.get("name", "")))
        return to_coco

    def _to_coco(self, ann: dict, to_coco: dict[int, int | str]) -> dict:
        """``ann`` with its category id the COCO id of its category's name."""
        cat = ann["category_id"]
        if cat not in to_coco:
            raise ValueError(
                f"{self.path}: annotation {ann.get('id')}: category_id {cat} is not in 'categories' "
                f"(which lists {sorted(to_coco)})"
            )
        coco = to_coco[cat]
        if isinstance(coco, str):
            raise ValueError(
                f"{self.path}: annotation {ann.get('id')}: category {cat} {coco!r} is no COCO category, so the "
                "file's label map cannot be placed (name the categories as COCO does: person, car, truck, ...)"
            )
        return {**ann, "category_id": coco}

    def _check_annotation(self, ann: object, ids: set) -> None:
        if not isinstance(ann, dict) or "image_id" not in ann or "segmentation" not in ann or "category_id" not in ann:
            raise ValueError(f"{self.path}: annotation {str(ann)[:200]} lacks image_id, category_id or segmentation")
        if ann["image_id"] not in ids:
            raise ValueError(f"{self.path}: annotation {ann.get('id')} refers to unknown image_id {ann['image_id']}")
        cat, score = ann["category_id"], ann.get("score", 1.0)
        if not (_is_number(cat) and int(cat) == cat and _is_number(score) and 0.0 <= score <= 1.0):
            raise ValueError(
                f"{self.path}: annotation {ann.get('id')}: category_id must be an integer and score a number "
                f"in [0, 1], got {cat!r} and {score!r}"
            )

    def example_names(self, k: int) -> list[str]:
        """The first ``k`` image file names of the file (for error messages)."""
        return sorted(self._images)[:k]

    def has(self, file_name: str) -> bool:
        """Whether the JSON lists the frame ``<seq>/<frame name>`` (a frame it does not list has no
        detections)."""
        return file_name in self._images

    def __call__(self, sequence: Sequence, index: int, rgb: np.ndarray) -> Detections:
        """Detections of frame ``index`` of ``sequence``, whose pixels (cropped and resized) are ``rgb``."""
        if sequence is not self._sequence:  # frame_names lists every frame: once per sequence
            self._sequence, self._frame_names = sequence, sequence.frame_names
        file_name = f"{sequence.name}/{self._frame_names[index]}"
        written = rgb.shape[:2]
        size = self._size_of(file_name, sequence.source_size, written)
        dets = self.lookup(file_name, *size)
        if size == written:
            return dets
        return Detections(sequence.options.transform_masks(dets.masks), dets.category_ids, dets.scores)

    def _size_of(self, file_name: str, source: tuple[int, int], written: tuple[int, int]) -> tuple[int, int]:
        """The (H, W) the image's masks are in: the image entry's, else its first RLE's, when it is
        the frame file's (``source``) or the written frame's; else ``source``, which
        :meth:`lookup` then names as expected."""
        img = self._images.get(file_name, {})
        if "height" in img and "width" in img:
            size = (img["height"], img["width"])
        else:
            rles = [a["segmentation"] for a in self._anns.get(img.get("id"), []) if isinstance(a["segmentation"], dict)]
            size = tuple(rles[0].get("size", ())) if rles else source
        return size if size in (source, written) else source

    def batch(self, sequence: Sequence, indices: list[int], rgbs: list[np.ndarray]) -> list[Detections]:
        """Detections of frames ``indices`` of ``sequence``, looked up one by one."""
        return [self(sequence, i, rgb) for i, rgb in zip(indices, rgbs)]

    def lookup(self, file_name: str, height: int, width: int) -> Detections:
        """Detections of the image ``file_name`` (``<seq>/<frame name>``) of ``height`` x ``width``
        pixels: masks ``[N, height, width]``.

        Raises:
            ValueError: a segmentation cannot be decoded, or a mask or the image entry is not of
                that size (names file, annotation and frame).
        """
        img = self._images.get(file_name)
        if img is None:
            return Detections.empty(height, width)
        if (img.get("height", height), img.get("width", width)) != (height, width):
            raise ValueError(
                f"{self.path}: image {file_name!r} is {img.get('width', width)}x{img.get('height', height)} "
                f"but the frame is {width}x{height} (was the file made for other frames?)"
            )
        anns = [
            a
            for a in self._anns.get(img["id"], [])
            if int(a["category_id"]) in self.classes and float(a.get("score", 1.0)) >= self.min_score
        ]
        anns = [a for a in anns if not self._no_polygon(a, file_name)]
        decoded = [(a, self._decode(a, file_name, height, width)) for a in anns]
        kept = [(a, m) for a, m in decoded if m.any()]
        if len(kept) < len(decoded):
            empty = [a.get("id") for a, m in decoded if not m.any()]
            log.warning("%s: annotation(s) %s of %s skipped: their masks cover no pixel", self.path, empty, file_name)
        if not kept:
            return Detections.empty(height, width)
        return Detections(
            masks=np.stack([m for _, m in kept]),
            category_ids=np.array([int(a["category_id"]) for a, _ in kept], dtype=np.int64),
            scores=np.array([float(a.get("score", 1.0)) for a, _ in kept], dtype=np.float32),
        )

    def _no_polygon(self, ann: dict, file_name: str) -> bool:
        """Whether the annotation is polygons none of which has 3 points (it covers no pixel): it is
        then skipped, with a warning that names the file, the annotation and the frame."""
        seg = ann["segmentation"]
        if not isinstance(seg, list):
            return False
        try:
            kept, short = _polygons(seg)
        except ValueError:
            return False  # malformed: _decode names it
        if kept:
            return False
        log.warning(
            "%s: annotation %s of %s skipped: %s",
            self.path,
            ann.get("id"),
            file_name,
            f"none of its {short} polygon(s) has 3 points" if short else "an empty list of polygons",
        )
        return True

    def _decode(self, ann: dict, file_name: str, height: int, width: int) -> np.ndarray:
        """The ``[height, width]`` bool mask of an annotation of the frame ``file_name``; polygons
        of fewer than 3 points are dropped with a warning (:meth:`_no_polygon` skips an
        annotation left with none)."""
        seg = ann["segmentation"]
        where = f"{self.path}: annotation {ann.get('id')} of {file_name}"
        try:
            if isinstance(seg, dict):
                mask = rle.decode(seg)
            elif isinstance(seg, list):
                polygons, short = _polygons(seg)
                if short:
                    log.warning("%s: %d of its %d polygons have fewer than 3 points: dropped", where, short, len(seg))
                mask = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polygons, height, width)))
            else:
                raise ValueError("segmentation must be an RLE object or a list of polygons")
        except ValueError as e:
            raise ValueError(f"{where}: cannot decode its segmentation: {e} (fix or remove the annotation)") from None
        if mask.shape != (height, width):
            raise ValueError(
                f"{where}: mask is {mask.shape[1]}x{mask.shape[0]} but the frame is {width}x{height} "
                "(masks are in the pixels of the frame files, or of the frames written to image/)"
            )
        return mask.astype(bool)


def _is_number(value: object) -> bool:
    """Whether ``value`` is a finite JSON number (not a string, a bool or null)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _polygons(seg: list) -> tuple[list[list[float]], int]:
    """COCO polygons ``[[x0, y0, x1, y1, ...], ...]``, checked (pycocotools trusts them, and takes
    a first polygon of 2 points for a box): those of at least 3 points, and how many had fewer
    (they enclose no area; segmenters write them for objects a pixel or two across).

    Raises:
        ValueError: not a list of lists of x, y pairs of finite numbers.
    """
    polygons, short = [], 0
    for polygon in seg:
        try:
            xy = [float(v) for v in polygon]
        except (TypeError, ValueError):
            raise ValueError(f"a polygon must be a list of numbers, got {str(polygon)[:80]}") from None
        if len(xy) % 2 or not all(math.isfinite(v) for v in xy):
            raise ValueError(f"a polygon needs x, y pairs of finite numbers; got {len(xy)} numbers")
        if len(xy) < 6:
            short += 1
        else:
            polygons.append(xy)
    return polygons, short


class MaskRCNNSegmenter:
    """torchvision Mask R-CNN (ResNet-50 FPN, v1 or v2), from local weights only, on a batch of
    frames at a time.

    Frames are resized as torchvision does by default (shorter side 800 px, longer side at most
    1333 px: 832x256 runs at 1333x410); detections and masks come back at the frames' size.

    Args:
        weights: a ``state_dict`` file, or None for the COCO_V1 weights' file in the torch hub
            cache (see :mod:`vis_annotate.models.weights`).
        model: ``v1`` (``maskrcnn_resnet50_fpn``) or ``v2`` (``maskrcnn_resnet50_fpn_v2``).
        min_score: detections scored below are dropped.
        mask_threshold: soft masks are binarised at this probability (strictly above).
        classes: COCO category ids to keep.
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (see :class:`~vis_annotate.models.inference.Runtime`).
        precision: ``fp32``, or ``fp16`` (CUDA autocast).

    Raises:
        FileNotFoundError: the weights file is missing.
        ValueError: an unknown model, the file is not this model's weights, or the device or
            precision is not available.
    """

    def __init__(
        self,
        weights: str | Path | None = None,
        *,
        model: str = "v2",
        min_score: float = 0.5,
        mask_threshold: float = 0.5,
        classes: Collection[int] = MOVING_COCO_IDS,
        device: str = "auto",
        precision: str = "fp32",
    ):
        import torch
        from torchvision.models import detection

        builders = {
            "v1": (detection.maskrcnn_resnet50_fpn, detection.MaskRCNN_ResNet50_FPN_Weights.COCO_V1),
            "v2": (detection.maskrcnn_resnet50_fpn_v2, detection.MaskRCNN_ResNet50_FPN_V2_Weights.COCO_V1),
        }
        if model not in builders:
            raise ValueError(f"unknown Mask R-CNN model {model!r}: expected one of {sorted(builders)}")
        self.runtime = Runtime.resolve(device, precision)
        builder, entry = builders[model]
        self.weights = weights_path(weights, entry, what="Mask R-CNN", option="--segmenter-weights")
        self._cached = weights is None
        # torchvision drops boxes scored at or below box_score_thresh before its NMS and mask head.
        # Just under min_score, the head runs only on the boxes kept (>= min_score in float32), and
        # they are those its default 0.05 and a filter after would keep: NMS never lets a lower score
        # suppress a higher one. weights_backbone=None: the v1 builder would otherwise download weights.
        below = float(np.nextafter(np.float32(min_score), np.float32(-np.inf)))
        net = builder(
            weights=None, weights_backbone=None, num_classes=len(entry.meta["categories"]), box_score_thresh=below
        )
        others = {
            f"Mask R-CNN {name}: pass --segmenter-model {name}": functools.partial(
                other, weights=None, weights_backbone=None, num_classes=len(other_entry.meta["categories"])
            )
            for name, (other, other_entry) in builders.items()
            if name != model
        }
        load_weights(net, self.weights, what=f"Mask R-CNN {model}", others=others)
        self.net = net.eval().to(self.runtime.device)
        self.model = builder.__name__
        self.min_score = min_score
        self.mask_threshold = mask_threshold
        self.classes = frozenset(int(c) for c in classes)
        self._class_ids = torch.tensor(sorted(self.classes), device=self.runtime.device)

    def __call__(self, sequence: Sequence, index: int, rgb: np.ndarray) -> Detections:
        """Detections of the frame ``rgb`` (the network needs no more of the sequence)."""
        return self.predict([rgb])[0]

    def batch(self, sequence: Sequence, indices: list[int], rgbs: list[np.ndarray]) -> list[Detections]:
        """Detections of frames ``indices`` of ``sequence``, in one forward pass."""
        return self.predict(rgbs)

    def predict(self, rgbs: list[np.ndarray]) -> list[Detections]:
        """Detections of RGB frames ``[H, W, 3]`` uint8 of one size, at their resolution, in one
        forward pass (the batch is what the caller gives)."""
        if not rgbs:
            return []
        images = self.runtime.images(rgbs)
        with self.runtime.inference():
            outputs = self.net(list(images))
        return [self._kept(out) for out in outputs]

    def _kept(self, out: dict) -> Detections:
        """The network's output for one image, filtered and binarised on the device, then moved to numpy."""
        labels, scores = out["labels"], out["scores"].float()
        keep = (labels[:, None] == self._class_ids).any(dim=1) & (scores >= self.min_score)
        masks = out["masks"][keep, 0] > self.mask_threshold
        return Detections(masks.cpu().numpy(), labels[keep].cpu().numpy().astype(np.int64), scores[keep].cpu().numpy())

    def describe(self) -> dict:
        """What produces the detections: model, weights file and hash, thresholds, classes, device, dtype."""
        return {
            "method": "maskrcnn",
            "model": self.model,
            "weights": file_record(self.weights, cached=self._cached),
            "min_score": self.min_score,
            "mask_threshold": self.mask_threshold,
            "classes": sorted(self.classes),
            **self.runtime.describe(),
        }


SEGMENTERS = ("coco-json", "maskrcnn")


def build_segmenter(name: str, **options) -> Segmenter:
    """Segmenter by name: ``coco-json`` (options of :class:`CocoJsonSegmenter`, ``path`` first) or
    ``maskrcnn`` (options of :class:`MaskRCNNSegmenter`)."""
    if name == "coco-json":
        return CocoJsonSegmenter(**options)
    if name == "maskrcnn":
        return MaskRCNNSegmenter(**options)
    raise ValueError(f"unknown segmenter {name!r}: expected one of {SEGMENTERS}")
