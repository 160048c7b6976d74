"""Run configuration: a dataset preset from ``pipelines/NAME.toml`` with command-line overrides.

The resolved :class:`RunConfig` is frozen and recorded in ``OUT/.state/run.json`` before any work
starts (``status`` and ``merge`` read it back from there) and in ``manifest.json``. The tracker's
settings are one :class:`~vis_annotate.track.config.TrackerConfig` inside it, set by the preset's
``[track]`` table; the segment and flow settings are declared once, in
:class:`~vis_annotate.models.config.SegmentConfig` and :class:`~vis_annotate.flow.config.FlowConfig`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from vis_annotate.classes import DEFAULT_CLASS_MAP
from vis_annotate.flow.config import FlowConfig
from vis_annotate.flow.occlusion import OCCLUSION_RULES
from vis_annotate.models.config import SegmentConfig
from vis_annotate.models.inference import PRECISIONS, check_device_name
from vis_annotate.track.config import TrackerConfig

__all__ = ["RunConfig", "code_versions", "describe_preset", "load_preset", "preset_names", "resolve_config"]


#: The options that name a weights file, whose path the digests leave out (what the file holds counts).
_WEIGHTS_FILES = ("raft_weights", "segmenter_weights")


@dataclass(frozen=True, kw_only=True)
class RunConfig(SegmentConfig, FlowConfig):
    """Everything that decides what ``vis-annotate run`` writes.

    Fields group by stage; ``None`` for height/width keeps the frames' own size. The segment and
    flow settings are the fields of :class:`~vis_annotate.models.config.SegmentConfig` and
    :class:`~vis_annotate.flow.config.FlowConfig` (their defaults, help and checks are there), held
    flat as ``run.json`` and the digests have them; the tracker's are one
    :class:`~vis_annotate.track.config.TrackerConfig` under ``tracker``.
    """

    dataset: str
    input: str
    output: str
    # source (see vis_annotate.sources.build_source)
    reader: str = "folder"
    height: int | None = None
    width: int | None = None
    crop_bottom: float = 0.0
    every: int = 1
    drop_static_frames: bool = False
    camera: str | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    fov: float | None = None
    # segment and flow: the fields of SegmentConfig and FlowConfig
    # where the models (Mask R-CNN, RAFT) run, see vis_annotate.models.inference
    device: str = "auto"
    precision: str = "fp32"
    batch_size: int = 4
    # occlusion + track
    occlusion: str = "instadm"
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    # write
    val_fraction: float = 0.1
    exclude_eigen_test: bool = False
    ytvis_classes: str = "coco"  # youtube_vis.json's categories: COCO ids, or YouTube-VIS 2019 / 2021's
    jpeg_quality: int = 95
    class_map: dict[int, int] = field(default_factory=lambda: dict(DEFAULT_CLASS_MAP))

    def __post_init__(self) -> None:
        SegmentConfig.__post_init__(self)
        FlowConfig.__post_init__(self)
        if self.occlusion not in OCCLUSION_RULES:
            raise ValueError(f"--occlusion must be one of {OCCLUSION_RULES}, got {self.occlusion!r}")
        if (self.height is None) != (self.width is None):
            raise ValueError("give both --height and --width, or neither")
        _check_source_options(self)
        _check_ranges(self)
        check_device_name(self.device)
        if self.precision not in PRECISIONS:
            raise ValueError(f"--precision must be one of {PRECISIONS}, got {self.precision!r}")
        if not (isinstance(self.batch_size, int) and self.batch_size >= 1):
            raise ValueError(f"--batch-size must be a whole number of frames >= 1, got {self.batch_size!r}")
        if self.segmenter == "coco-json" and not self.detections:
            raise ValueError(f"dataset {self.dataset!r} imports detections: pass --detections FILE (COCO JSON)")
        if self.segmenter != "coco-json" and self.detections:
            raise ValueError(
                f"--detections {self.detections} would be unused: the segmenter is {self.segmenter} "
                "(leave out --segmenter to import the file)"
            )

    @property
    def runs_models(self) -> bool:
        """Whether a stage runs a torch model (Mask R-CNN or RAFT): ``device``, ``precision`` and
        ``batch_size`` matter only then."""
        return self.segmenter == "maskrcnn" or self.flow == "raft"

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON-ready values (the tracker's settings nested under ``tracker``)."""
        return dataclasses.asdict(self)

    _SOURCE_KEYS = (
        "height",
        "width",
        "crop_bottom",
        "every",
        "drop_static_frames",
        "camera",
        "fx",
        "fy",
        "cx",
        "cy",
        "fov",
    )

    def source_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`vis_annotate.sources.build_source` (besides the reader, the input
        and the cache folder)."""
        return {k: getattr(self, k) for k in self._SOURCE_KEYS}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RunConfig:
        """The configuration :meth:`to_dict` gave (read back from JSON, whose keys are strings).

        Raises:
            ValueError: a key this version does not know, or a value out of range.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        if unknown := sorted(set(values) - known):
            raise ValueError(f"unknown run configuration keys {unknown}")
        values = dict(values)
        if "tracker" in values:
            values["tracker"] = _tracker_config(values["tracker"], "the recorded configuration")
        if "class_map" in values:
            values["class_map"] = {int(k): int(v) for k, v in values["class_map"].items()}
        return cls(**values)

    def sequence_digest(self) -> str:
        """A short hash of the fields that decide a sequence's files (equal digests, equal files).

        Left out: where the data lives (``input``, ``output``, ``detections``, a weights file's path:
        shards may mount a shared file system at different paths; the input files and the weights
        are hashed separately, :mod:`vis_annotate.run.weights`), the preset's name, the
        dataset-wide ``val_fraction``, ``exclude_eigen_test`` and ``ytvis_classes`` (only :func:`~vis_annotate.run.runner.merge`
        uses them), where the models run and how many frames they take at once (``device``,
        ``batch_size``: shards on a CPU and on a GPU resume each other's work; a batch gives what
        its frames give one at a time, to float rounding), and the options of stages this run does
        not use. ``precision`` counts when a model runs: float16 gives other masks and flows.
        """
        how = {
            "input", "output", "detections", "dataset", "val_fraction", "exclude_eigen_test", "ytvis_classes",
            "device", "batch_size",
        }  # fmt: skip
        return _digest(self, set(self.to_dict()) - self._unused() - how, code_versions())

    def flow_digest(self) -> str:
        """A short hash of the fields that decide the flows, and of the flow code's version (RAFT's
        weights by what the file holds, in the flow cache's key, not by its path)."""
        keys = {"height", "width", "flow", *FlowConfig.METHOD_FIELDS[self.flow]}
        if self.flow == "raft":
            keys.add("precision")  # float16 gives other flows
        return _digest(self, keys, {k: v for k, v in code_versions().items() if k in ("source", "flow")})

    def _unused(self) -> set[str]:
        """The settings of the segmenter and flow method this run does not use (and ``precision``
        when no model runs)."""
        unused = {
            k
            for stage, method in ((FlowConfig, self.flow), (SegmentConfig, self.segmenter))
            for other, keys in stage.METHOD_FIELDS.items()
            if other != method
            for k in keys
        }
        if not self.runs_models:
            unused.add("precision")
        return unused


def _check_source_options(cfg: RunConfig) -> None:
    """The source options' own checks (ValueError), before any work starts."""
    from vis_annotate.sources import CameraSpec, FrameOptions
    from vis_annotate.sources.kitti import KITTI_CAMERAS

    if cfg.camera is not None and cfg.camera not in KITTI_CAMERAS:
        raise ValueError(f"--camera must be one of {KITTI_CAMERAS}, got {cfg.camera!r}")
    FrameOptions(crop_bottom=cfg.crop_bottom, every=cfg.every)
    CameraSpec(fx=cfg.fx, fy=cfg.fy, cx=cfg.cx, cy=cfg.cy, fov=cfg.fov)


def _check_ranges(cfg: RunConfig) -> None:
    """Numbers out of range, refused before any work (ValueError): a bad --val-fraction would
    otherwise fail the merge, after every sequence is annotated."""
    if not 0.0 <= cfg.val_fraction < 1.0:
        raise ValueError(f"--val-fraction must be in [0, 1), got {cfg.val_fraction}")
    from vis_annotate.writers.ytvis_classes import SCHEMES

    if cfg.ytvis_classes not in SCHEMES:
        raise ValueError(f"--ytvis-classes must be one of {SCHEMES}, got {cfg.ytvis_classes!r}")
    if not 0 <= cfg.jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality must be in 0..100, got {cfg.jpeg_quality}")
    _check_class_map(cfg.class_map)


#: The largest class id whose object ids (``class_id * 1000 + track_id``) fit the uint16 id maps.
MAX_CLASS_ID = 64


def _check_class_map(class_map: dict[int, int]) -> None:
    """A preset's ``[classes]`` (COCO category id -> class id), refused before any work: a COCO id
    the writers do not know fails the merge after every sequence, class 0 is the id maps'
    background and 10 KITTI-MOTS's ignore region."""
    from vis_annotate.classes import COCO_NAMES

    unknown = sorted(set(class_map) - set(COCO_NAMES))
    if unknown:
        raise ValueError(
            f"[classes] maps COCO categories {unknown}, which are not among the moving classes kept "
            f"({', '.join(f'{k} {v}' for k, v in COCO_NAMES.items())})"
        )
    bad = {k: v for k, v in class_map.items() if not 1 <= v <= MAX_CLASS_ID or v == 10}
    if bad:
        raise ValueError(
            f"[classes] gives class ids {bad}: a class id must be in 1..{MAX_CLASS_ID} and not 10 "
            "(0 is the id maps' background, 10 KITTI-MOTS's ignore region, and larger ids overflow the uint16 id maps)"
        )


def code_versions() -> dict[str, int]:
    """The version of each stage's code (each stage module's ``CODE_VERSION``, bumped by hand when
    the stage's output changes): part of the sequence digest, so that a resumed run annotates again
    the sequences older code made."""
    from vis_annotate import writers
    from vis_annotate.flow import methods, occlusion
    from vis_annotate.models import segment
    from vis_annotate.sources import sequence
    from vis_annotate.track import tracker

    stages = {
        "source": sequence,
        "segment": segment,
        "flow": methods,
        "occlusion": occlusion,
        "track": tracker,
        "write": writers,
    }
    return {name: module.CODE_VERSION for name, module in stages.items()}


def _digest(cfg: RunConfig, keys: set[str], code: dict[str, int]) -> str:
    d = cfg.to_dict()
    # Whether a weights file is named counts, not its path (digests of runs naming none unchanged).
    d |= {k: "a file" for k in _WEIGHTS_FILES if d[k] is not None}
    values = {k: d[k] for k in sorted(keys)} | {"code": code}
    return hashlib.sha1(json.dumps(values, default=str).encode()).hexdigest()[:12]


def preset_names() -> list[str]:
    """Names of the presets shipped in ``pipelines/``."""
    return sorted(
        p.name.removesuffix(".toml")
        for p in resources.files("vis_annotate.pipelines").iterdir()
        if p.name.endswith(".toml")
    )


def _preset_file(name: str):
    entry = resources.files("vis_annotate.pipelines") / f"{name}.toml"
    if not entry.is_file():
        raise ValueError(f"unknown dataset preset {name!r}: expected one of {preset_names()}")
    return entry


def describe_preset(name: str) -> str:
    """The preset's one-line ``description``."""
    return str(tomllib.loads(_preset_file(name).read_text()).get("description", ""))


def load_preset(name: str) -> dict[str, Any]:
    """The preset ``pipelines/NAME.toml`` flattened to :class:`RunConfig` field names; its
    ``[track]`` table is a dict under ``tracker`` (names of :class:`TrackerConfig` fields).

    Raises:
        ValueError: no such preset (lists the ones there are), or a key it does not know.
    """
    entry = _preset_file(name)
    raw = tomllib.loads(entry.read_text())
    flat: dict[str, Any] = {}
    renames = {
        ("source", "reader"): "reader",
        ("segment", "method"): "segmenter",
        ("segment", "model"): "segmenter_model",
        ("flow", "method"): "flow",
        ("occlusion", "rule"): "occlusion",
    }
    fields = {f.name for f in dataclasses.fields(RunConfig)} - {"tracker"}
    for section, values in raw.items():
        if not isinstance(values, dict):
            continue
        if section == "classes":
            flat["class_map"] = {int(k): int(v) for k, v in values.items()}
            continue
        if section == "track":
            _tracker_config(values, f"preset {entry}")  # unknown keys and bad values name the file
            flat["tracker"] = dict(values)
            continue
        for key, value in values.items():
            name_ = renames.get((section, key), key)
            if name_ not in fields:
                raise ValueError(f"preset {entry}: unknown key [{section}] {key}")
            flat[name_] = value
    return flat


def _tracker_config(values: dict[str, Any], where: str) -> TrackerConfig:
    known = {f.name for f in dataclasses.fields(TrackerConfig)}
    if unknown := sorted(set(values) - known):
        raise ValueError(f"{where}: unknown tracker settings {unknown}, expected some of {sorted(known)}")
    try:
        return TrackerConfig(**values)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def resolve_config(dataset: str, input: str | Path, output: str | Path, **overrides: Any) -> RunConfig:
    """The preset of ``dataset`` with every override that is not None applied.

    Overrides are :class:`RunConfig` or :class:`TrackerConfig` field names (``tau=0.6``); a
    tracker setting overrides the preset's ``[track]`` value. ``detections`` makes the segmenter
    ``coco-json`` (the file's detections are imported) unless ``segmenter`` is given too, which
    then must be ``coco-json``.
    """
    values = load_preset(dataset)
    if overrides.get("detections") and overrides.get("segmenter") is None:
        values["segmenter"] = "coco-json"  # a detections file given means imported detections
    tracker = values.pop("tracker", {})
    tracker_keys = {f.name for f in dataclasses.fields(TrackerConfig)}
    for key, value in overrides.items():
        if value is not None:
            (tracker if key in tracker_keys else values)[key] = value
    if values.get("detections"):
        values["detections"] = str(Path(values["detections"]).resolve())
    return RunConfig(
        dataset=dataset,
        input=str(Path(input).resolve()),
        output=str(Path(output).resolve()),
        tracker=TrackerConfig(**tracker),
        **values,
    )
