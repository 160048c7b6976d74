"""Synthetic datasets on disk: frames, cam.txt, COCO-JSON detections, KITTI-MOTS ground truth, and
for the 3D driving scenes depth, camera poses and object motion.

The driving presets (``driving``...) add, next to ``OUT/gt/<seq>.txt``::

    OUT/gt/depth/<seq>/<stem>.npy   float32 [H, W] depth Z per frame, m; 0 = none (the sky)
    OUT/gt/poses/<seq>.txt          KITTI odometry format: line t holds the first three rows of
                                    T_w_c(t), the pose of camera t in the frame of camera 0
                                    (12 numbers, row-major)
    OUT/gt/objects/<seq>.json       per tracked object: track id, category, box size, its pose
                                    T_w_o per frame and its motion between frames (below)

``objects/<seq>.json`` holds ``{"sequence", "frames", "stems", "conventions", "objects": [...]}``;
each object has ``track_id`` (as in ``<seq>.txt``), ``category_id`` (COCO: car 3, person 1),
``category``, ``kind`` (``ahead``, ``oncoming``, ``crossing``, ``turning``, ``parked``, ``walking``,
``standing``), ``size`` ``[width, height, length]`` (m, along the object's x, y, z),
``visible_frames`` (the frames it is in the ground truth), and lists of 3x4 row-major matrices
(12 numbers): ``T_w_o`` per frame (object frame: origin at the box centre, x right, y down, z
forward, into the camera-0 frame); for each pair ``t -> t + 1`` ``T_o_onext`` (its pose at t + 1 in
its own frame at t), ``obj_pose_1to2`` (the paper's ``P^k_{1->2}``, in camera t + 1: applied after
the ego-motion it moves the object's points to their true place) and ``obj_pose_2to1``
(``P^k_{2->1}``, in camera t); see :func:`~vis_annotate.synth.driving.sequence.object_motions`.
"""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from vis_annotate import rle
from vis_annotate.classes import COCO_NAMES
from vis_annotate.instances import Detections
from vis_annotate.progress import Progress
from vis_annotate.synth.driving.presets import DRIVING_PRESETS, DrivingConfig
from vis_annotate.synth.driving.sequence import DriveSequence, object_motions, render_drive
from vis_annotate.synth.driving.world import kitti_intrinsics
from vis_annotate.synth.rectangles.presets import PRESETS, SynthConfig
from vis_annotate.synth.rectangles.sequence import render_sequence
from vis_annotate.synth.sequence import check_size
from vis_annotate.synth.settings import STATIC_COCO_NAMES, DetectionNoise, as_noise
from vis_annotate.writers.atomic import write_json
from vis_annotate.writers.mots import write_mots

__all__ = ["SynthInfo", "generate"]

_ENCODINGS = ("rle", "rle_list", "polygon")
# Noisy frames barely compress: Huffman-only PNG is faster and smaller than the default deflate.
_PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]


@dataclass(frozen=True)
class SynthInfo:
    """What :func:`generate` wrote (the same as ``OUT/synth.json``).

    Attributes:
        root: the output folder.
        preset: name of the preset the config started from.
        seed: base seed.
        sequences: sequence names.
        frames, height, width: frames per sequence and frame size.
        config: the config used (preset plus overrides): a :class:`SynthConfig` (2D videos) or a
            :class:`DrivingConfig` (3D driving scenes).
        stats: counts over all sequences: ``tracks``, ``gt_masks``, ``detections``,
            ``false_detections``.
    """

    root: Path
    preset: str
    seed: int
    sequences: tuple[str, ...]
    frames: int
    height: int
    width: int
    config: SynthConfig | DrivingConfig
    stats: dict[str, int] = field(default_factory=dict)


def _polygons(mask: np.ndarray) -> list[list[float]] | None:
    """COCO polygons that rasterise (pycocotools) exactly to ``mask``, or None (holes, odd shapes).

    The outline is traced on the mask upsampled 2x, so its vertices sit on pixel corners.
    """
    up = np.repeat(np.repeat(mask.astype(np.uint8), 2, axis=0), 2, axis=1)
    contours, hierarchy = cv2.findContours(up, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours or (hierarchy[0][:, 3] >= 0).any():
        return None
    polygons = [((c.reshape(-1, 2) + 0.5) / 2).ravel().tolist() for c in contours]
    if any(len(p) < 6 for p in polygons):
        return None
    h, w = mask.shape
    drawn = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polygons, h, w)))
    return polygons if np.array_equal(drawn.astype(bool), mask) else None


def _segmentation(mask: np.ndarray, encoding: str) -> dict | list:
    """``mask`` ``[H, W]`` as a COCO segmentation of the given encoding (polygons may fall back)."""
    if encoding == "polygon":
        polygons = _polygons(mask)
        if polygons is not None:
            return polygons
    if encoding == "rle_list":
        return rle.encode_uncompressed(mask)
    return rle.encode(mask)


def _coco_annotations(
    detections: list[Detections],
    encodings: tuple[float, float, float],
    rng: np.random.Generator,
    image_ids: list[int],
    first_id: int,
) -> list[dict]:
    """COCO annotations of a sequence's detections, numbered from ``first_id``; each encoding is
    drawn by ``rng`` with the weights ``encodings`` (compressed RLE, uncompressed RLE, polygons)."""
    weights = np.asarray(encodings, float) / sum(encodings)
    annotations = []
    for image_id, dets in zip(image_ids, detections):
        for mask, category, score in zip(dets.masks, dets.category_ids, dets.scores):
            x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
            annotations.append(
                {
                    "id": first_id + len(annotations),
                    "image_id": image_id,
                    "category_id": int(category),
                    "segmentation": _segmentation(mask, str(rng.choice(_ENCODINGS, p=weights))),
                    "area": int(mask.sum()),
                    "bbox": [x, y, w, h],
                    "score": float(score),
                    "iscrowd": 0,
                }
            )
    return annotations


def _write_frames(folder: Path, images: list[np.ndarray], K: np.ndarray) -> list[str]:
    """Write the PNG frames (``[H, W, 3]`` RGB) and cam.txt of a sequence; returns the frame file names."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for t, image in enumerate(images):
        names.append(f"{t:06d}.png")
        cv2.imwrite(str(folder / names[-1]), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), _PNG_FAST)
    np.savetxt(folder / "cam.txt", K, fmt="%.6f")
    return names


def _rows(T: np.ndarray) -> list[list[float]]:
    """``[N, 4, 4]`` poses as N lists of the 12 numbers of their first three rows (9 significant digits)."""
    return [[float(f"{v:.9g}") for v in row] for row in T[:, :3].reshape(len(T), 12)]


def _write_drive_truth(gt: Path, seq: DriveSequence, stems: list[str]) -> None:
    """Depth maps, camera poses and object motion of a driving sequence (module docstring)."""
    depth = gt / "depth" / seq.name
    depth.mkdir(parents=True, exist_ok=True)
    for stem, frame in zip(stems, seq.depth):
        np.save(depth / f"{stem}.npy", frame)
    (gt / "poses").mkdir(exist_ok=True)
    np.savetxt(gt / "poses" / f"{seq.name}.txt", seq.T_w_c[:, :3].reshape(len(seq.T_w_c), 12), fmt="%.12e")
    visible: dict[int, list[int]] = {}
    for t, frame in enumerate(seq.gt):
        for tid in frame.track_ids.tolist():
            visible.setdefault(tid, []).append(t)
    objects = []
    for obj in sorted((o for o in seq.objects if o.track_id), key=lambda o: o.track_id):
        T_o_onext, obj_pose_1to2, obj_pose_2to1 = object_motions(seq.T_w_c, obj.T_w_o)
        objects.append(
            {
                "track_id": obj.track_id,
                "category_id": obj.category,
                "category": COCO_NAMES[obj.category],
                "kind": obj.kind,
                "size": [round(v, 4) for v in obj.size],
                "visible_frames": visible[obj.track_id],
                "T_w_o": _rows(obj.T_w_o),
                "T_o_onext": _rows(T_o_onext),
                "obj_pose_1to2": _rows(obj_pose_1to2),
                "obj_pose_2to1": _rows(obj_pose_2to1),
            }
        )
    conventions = {
        "frames": "camera: x right, y down, z forward; world = camera 0; object: origin at the box centre",
        "T_w_o": "per frame t: T_w_o(t) maps object points into the world (camera-0) frame",
        "T_o_onext": "per pair t -> t+1: inv(T_w_o(t)) T_w_o(t+1), the object's pose at t+1 in its frame at t",
        "obj_pose_1to2": "per pair: inv(T_w_c(t+1)) T_w_o(t+1) inv(T_w_o(t)) T_w_c(t+1), the paper's P^k_{1->2}",
        "obj_pose_2to1": "per pair: inv(T_w_c(t)) T_w_o(t) inv(T_w_o(t+1)) T_w_c(t), the paper's P^k_{2->1}",
        "matrices": "first three rows of the 4x4 matrix, row-major (12 numbers), metres",
    }
    (gt / "objects").mkdir(exist_ok=True)
    write_json(
        gt / "objects" / f"{seq.name}.json",
        {
            "sequence": seq.name,
            "frames": len(seq.images),
            "stems": stems,
            "conventions": conventions,
            "objects": objects,
        },
    )


def _prepare(out: Path, overwrite: bool) -> None:
    """Create ``out``; remove (only with ``overwrite``) what an earlier :func:`generate` wrote there."""
    owned = [out / "input", out / "gt", out / "detections.json", out / "synth.json"]
    existing = [p for p in owned if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{out} already holds a synthetic dataset ({existing[0].name}); pass --overwrite (overwrite=True) to replace it")
    for path in existing:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()
    out.mkdir(parents=True, exist_ok=True)


def generate(
    out: str | Path,
    *,
    preset: str = "noisy",
    sequences: int = 3,
    frames: int = 40,
    height: int = 256,
    width: int = 832,
    seed: int = 0,
    overwrite: bool = False,
    progress: bool = False,
    **overrides: Any,
) -> SynthInfo:
    """Write a synthetic dataset: frames, COCO-JSON detections, KITTI-MOTS ground truth (and for
    the driving presets depth, camera poses and object motion).

    Args:
        out: output folder (layout in the package and module docstrings).
        preset: starting config: a 2D preset (``clean``, ``noisy``, ``fast``, ``crowded``) or a 3D
            driving preset (``driving``, ``driving-clean``, ``driving-dense``, ``driving-static``).
        sequences: number of sequences (``seq0000``...).
        frames: frames per sequence.
        height, width: frame size.
        seed: base seed; the same arguments give byte-identical files.
        overwrite: replace a synthetic dataset already in ``out`` (only the paths written here).
        progress: show the frames rendered (:mod:`vis_annotate.progress`: a bar on a terminal,
            periodic lines otherwise).
        **overrides: fields of the preset's config (:class:`SynthConfig` or :class:`DrivingConfig`)
            replacing the preset's; fields of its :class:`DetectionNoise` (``miss_rate=0.2``)
            replace those of its ``noise``.

    Returns:
        What was written; also saved as ``OUT/synth.json``.

    Raises:
        ValueError: an unknown preset or config field, or an invalid value.
        FileExistsError: ``out`` already holds a dataset and ``overwrite`` is False.
    """
    driving = preset in DRIVING_PRESETS
    if not driving and preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}, expected one of {sorted(PRESETS) + sorted(DRIVING_PRESETS)}")
    base = DRIVING_PRESETS[preset] if driving else PRESETS[preset]
    noise_fields = {f.name for f in dataclasses.fields(DetectionNoise)}
    known = {f.name for f in dataclasses.fields(base)} | noise_fields
    if unknown := sorted(set(overrides) - known):
        raise ValueError(f"unknown {type(base).__name__} fields {unknown}, expected some of {sorted(known)}")
    if noise := {k: overrides.pop(k) for k in noise_fields & set(overrides)}:
        overrides["noise"] = dataclasses.replace(as_noise(overrides.get("noise", base.noise)), **noise)
    cfg = dataclasses.replace(base, **overrides)
    if sequences < 1:
        raise ValueError(f"expected at least 1 sequence, got {sequences}")
    check_size(frames, height, width)
    out = Path(out)
    _prepare(out, overwrite)
    images, annotations, names = [], [], []
    stats = {"tracks": 0, "gt_masks": 0, "detections": 0, "false_detections": 0}
    shown = Progress(sequences * frames, f"synth {preset}", "frame", enabled=progress, start_line=driving)
    for index in range(sequences):
        if driving:  # ray casting takes a while: count each frame
            seq = render_drive(
                cfg, frames=frames, height=height, width=width, seed=seed, index=index, on_frame=shown.update
            )
        else:
            seq = render_sequence(cfg, frames=frames, height=height, width=width, seed=seed, index=index)
            shown.update(frames)
        names.append(seq.name)
        files = _write_frames(out / "input" / seq.name, seq.images, kitti_intrinsics(height, width))
        write_mots(out / "gt" / f"{seq.name}.txt", seq.gt)
        if driving:
            _write_drive_truth(out / "gt", seq, [Path(f).stem for f in files])
        ids = list(range(len(images) + 1, len(images) + 1 + frames))
        images += [
            {"id": i, "file_name": f"{seq.name}/{f}", "height": height, "width": width} for i, f in zip(ids, files)
        ]
        rng = np.random.default_rng([seed, index, 2])
        annotations += _coco_annotations(seq.detections, cfg.noise.encodings, rng, ids, len(annotations) + 1)
        stats["tracks"] += len({tid for frame in seq.gt for tid in frame.track_ids.tolist()})
        stats["gt_masks"] += sum(len(g) for g in seq.gt)
        stats["detections"] += sum(len(d) for d in seq.detections)
        stats["false_detections"] += sum(int((d == 0).sum()) for d in seq.detection_tracks)
    shown.close()
    categories = [{"id": i, "name": n} for i, n in sorted({**COCO_NAMES, **STATIC_COCO_NAMES}.items())]
    write_json(out / "detections.json", {"images": images, "annotations": annotations, "categories": categories})
    info = SynthInfo(out, preset, seed, tuple(names), frames, height, width, cfg, stats)
    write_json(
        out / "synth.json",
        {
            "preset": preset,
            "seed": seed,
            "sequences": sequences,
            "frames": frames,
            "height": height,
            "width": width,
            "names": names,
            "config": dataclasses.asdict(cfg),
            "stats": stats,
        },
        indent=2,
    )
    return info
