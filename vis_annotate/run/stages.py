"""The stages a run's configuration asks for: its segmenter and flow method, one per process.

Models are built once per process and configuration (on the device and in the precision the
configuration names), and shared by the sequences the process annotates. :func:`check_setup`
builds them before the first sequence starts, so what would fail every sequence (weights that do
not load, a device that is not there, a detections file that names none of the input's frames)
fails the run at once, with one message. :func:`describe` records what produces each stage's
output.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vis_annotate.config import RunConfig
from vis_annotate.flow.config import flow_fields
from vis_annotate.flow.methods import FlowMethod, build_flow
from vis_annotate.models.config import segment_fields
from vis_annotate.models.weights import file_record
from vis_annotate.run.weights import missing_weights

if TYPE_CHECKING:
    from vis_annotate.models.segment import Segmenter
    from vis_annotate.run.plan import PlannedSequence

__all__ = [
    "segmenter",
    "flow_method",
    "describe",
    "check_setup",
    "single_threaded",
    "opencv_single_threaded",
]

log = logging.getLogger(__name__)

_CACHE: dict[str, Any] = {}

# The settings each stage is built from: runs that differ elsewhere (a new --tau) share its copy.
_MODEL_FIELDS = ("device", "precision")
_SEGMENT_FIELDS = (*(f.name for f in segment_fields()), "class_map")
_FLOW_FIELDS = tuple(f.name for f in flow_fields())


def _per_process(kind: str, cfg: RunConfig, fields: tuple[str, ...], build: Callable[[RunConfig], Any]) -> Any:
    """``build(cfg)``, once per process and value of the ``fields`` it is built from.

    Called for every frame a sequence reads: the key is made from the ``fields`` alone (plain
    values), not from :meth:`RunConfig.to_dict`, whose deep copy of the whole configuration was
    most of the lookup's time (0.07 of 0.08 ms).
    """
    key = [kind, {f: getattr(cfg, f) for f in fields}]
    if "detections" in fields and cfg.segmenter == "coco-json" and Path(cfg.detections).is_file():
        st = Path(cfg.detections).stat()  # a rewritten file is read again
        key.append([st.st_size, st.st_mtime_ns])
    cache_key = json.dumps(key, sort_keys=True, default=str)
    if cache_key not in _CACHE:
        _CACHE[cache_key] = build(cfg)
    return _CACHE[cache_key]


def _build_segmenter(cfg: RunConfig) -> Segmenter:
    from vis_annotate.models.segment import build_segmenter

    classes = cfg.class_map.keys()
    if cfg.segmenter == "coco-json":
        return build_segmenter("coco-json", path=cfg.detections, min_score=cfg.min_score, classes=classes)
    return build_segmenter(
        cfg.segmenter,
        weights=cfg.segmenter_weights,
        model=cfg.segmenter_model,
        min_score=cfg.min_score,
        classes=classes,
        device=cfg.device,
        precision=cfg.precision,
    )


def _build_flow(cfg: RunConfig) -> FlowMethod:
    if cfg.flow == "dis":
        return build_flow("dis", preset=cfg.dis_preset)
    return build_flow(
        cfg.flow,
        weights=cfg.raft_weights,
        model=cfg.raft_model,
        weights_name=cfg.raft_weights_name,
        iters=cfg.raft_iters,
        device=cfg.device,
        precision=cfg.precision,
    )


def segmenter(cfg: RunConfig) -> Segmenter:
    """The run's segmenter (this process's copy)."""
    return _per_process("segment", cfg, _SEGMENT_FIELDS + _MODEL_FIELDS, _build_segmenter)


def flow_method(cfg: RunConfig) -> FlowMethod:
    """The run's flow method (this process's copy)."""
    return _per_process("flow", cfg, _FLOW_FIELDS + _MODEL_FIELDS, _build_flow)


def describe(cfg: RunConfig) -> dict[str, dict]:
    """What produces each stage's output, for ``done.json`` and ``manifest.json``.

    ``segment``: the detections file and its hash, or the Mask R-CNN model, its weights file and
    hash, score and mask thresholds; the classes kept. ``flow``: the DIS preset, or the RAFT model,
    its weights file and hash and its iterations. A model's record adds the device, the dtype and
    the batch size. Files are hashed once per process (:func:`vis_annotate.models.weights.file_record`).

    Raises:
        ValueError, FileNotFoundError: a stage cannot be built, or a cached weights file does not
            match the hash in its name.
    """
    batch = {"batch_size": cfg.batch_size}
    if cfg.segmenter == "coco-json":
        segment = {
            "method": "coco-json",
            "detections": file_record(cfg.detections),
            "min_score": cfg.min_score,
            "classes": sorted(cfg.class_map),
        }
    else:
        segment = segmenter(cfg).describe() | batch
    if cfg.flow == "dis":
        flow = {"method": "dis", "preset": cfg.dis_preset}
    else:
        flow = flow_method(cfg).describe() | batch
    return {"segment": segment, "flow": flow}


def check_setup(cfg: RunConfig, sequences: Sequence[PlannedSequence]) -> None:
    """Build the stages, and check an imported detections file names frames of ``sequences``.

    The device and precision are checked first, then every weights file the stages need is looked
    for, and all that are missing are named in one error, before any model is built.

    Raises:
        ValueError, FileNotFoundError: with the file and what is wrong.
    """
    if cfg.runs_models:  # where the models would run first: a machine without the device needs no weights
        from vis_annotate.models.inference import Runtime

        Runtime.resolve(cfg.device, cfg.precision)
    if missing := missing_weights(cfg):
        raise FileNotFoundError("; ".join(missing) + " (weights are never downloaded)")
    flow_method(cfg)
    detect = segmenter(cfg)
    if cfg.segmenter != "coco-json" or not sequences:
        return
    listed = [(p.sequence, names) for p in sequences if p.sequence is not None and (names := _frame_names(p.sequence))]
    unmatched = [(seq, names) for seq, names in listed if not any(detect.has(f"{seq.name}/{f}") for f in names)]
    if listed and len(unmatched) == len(listed):
        example, names = unmatched[0]
        raise ValueError(
            f"{cfg.detections}: no image entry matches a frame of the input: expected file_name like "
            f"'{example.name}/{names[0]}', found e.g. {detect.example_names(3)}"
        )
    for seq, _ in unmatched:
        log.warning("%s: no detections listed for any frame of %s", cfg.detections, seq.name)


def _frame_names(seq) -> list[str] | None:
    """The sequence's frame names; None for a sequence whose frames cannot be listed (a damaged
    video): it fails on its own when it is annotated, naming the file, and the others go on."""
    try:
        return seq.frame_names
    except ValueError:
        return None


@contextlib.contextmanager
def opencv_single_threaded() -> Iterator[None]:
    """OpenCV on one thread while the block runs (the thread count before is restored after).

    The stages of a sequence run on threads of their own (:mod:`vis_annotate.run.sequence`), so the
    cores are busy without OpenCV's pool: DIS on two threads is at most about 1.4x faster than on
    one, for up to twice the CPU time, which the stages running beside it need
    (``docs/BENCHMARKS.md``).
    """
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def single_threaded(cfg: RunConfig) -> None:
    """One OpenCV (and torch) thread in this process: for worker processes that share the cores."""
    import cv2

    cv2.setNumThreads(1)
    if cfg.runs_models:
        import torch

        torch.set_num_threads(1)
