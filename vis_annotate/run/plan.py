"""The plan of a run: the input's sequences, what each is made from, and which are done.

A command builds the plan once (:func:`build_plan`) and passes it down: ``run`` annotates the
plan's pending sequences of its shard and merges from it, ``status`` reports it and ``merge``
writes the dataset files from it. Each sequence's input digest (its frame files and the
detections file) is computed once, when first asked for, and travels with it to worker processes.

The state of a sequence lives in ``OUT/.state/<seq>/``:

- ``done.json``: written last, when every file of the sequence is written; it holds the digest of
  the configuration and of the inputs. The sequence is *done* for a plan whose configuration and
  inputs give the same digests (a different configuration or a changed frame redoes it).
- ``failed.json``: the error of the last attempt (removed when it succeeds): *failed*.
- neither (or a stale ``done.json``): *pending*.
- ``lock.json``: while a run writes the sequence (:mod:`vis_annotate.run.lock`).

``OUT/.state/run.json`` records the configuration of the last run started in OUT, so ``status``
and ``merge`` need no options but the output folder (:func:`recorded_config`).

A sequence whose name cannot be one line of ``train.txt`` fails (its own sequence only), and an
output folder that is the input or holds it is refused before anything is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from vis_annotate import __version__
from vis_annotate.config import RunConfig
from vis_annotate.run.shards import assign, frame_weights
from vis_annotate.run.weights import weights_hashes
from vis_annotate.sources import Sequence, build_source
from vis_annotate.writers.split import unfit_for_a_line

__all__ = [
    "STATE",
    "RUN_RECORD",
    "PlannedSequence",
    "RunPlan",
    "SEQUENCE_LOCK",
    "build_plan",
    "recorded_config",
    "run_record",
    "sequence_done",
    "sequence_folders",
    "state_dir",
]

STATE = ".state"
RUN_RECORD = "run.json"
SEQUENCE_LOCK = "lock.json"


def state_dir(output: str | Path, name: str) -> Path:
    """``OUT/.state/<name>``: the resume state of one sequence."""
    return Path(output) / STATE / name


def sequence_folders(output: str | Path, name: str) -> list[Path]:
    """The folders that hold only files of the sequence ``name`` (``OUT/mots/`` holds every sequence's)."""
    out = Path(output)
    folders = [out / sub / name for sub in ("image", "segmentation", "instances", "flow_f", "flow_b")]
    return [*folders, state_dir(out, name)]


@dataclass(eq=False)
class PlannedSequence:
    """One sequence of the input, as a run sees it.

    Attributes:
        name: the sequence name (the folder name in every output path).
        sequence: the source's sequence, or None when the source cannot list it (a bad cam.txt,
            say): annotating it then fails with ``error``, without stopping the others.
        error: why the sequence cannot be listed, else None.
        extra_inputs: what besides the frames its outputs are made from (the detections file's
            size and modification time), the same for every sequence of a run.
    """

    name: str
    sequence: Sequence | None
    error: str | None = None
    extra_inputs: list = field(default_factory=list)

    @cached_property
    def frames_digest(self) -> str | None:
        """The source's fingerprint of the frame files (None when the sequence cannot be listed)."""
        return None if self.sequence is None else self.sequence.fingerprint()

    @cached_property
    def inputs_digest(self) -> str | None:
        """A short hash of the frames' fingerprint and the extra inputs (None when not listed)."""
        if self.frames_digest is None:
            return None
        return hashlib.sha1(json.dumps([self.frames_digest, *self.extra_inputs]).encode()).hexdigest()[:12]

    def get(self) -> Sequence:
        """The source's sequence.

        Raises:
            ValueError: the source cannot list it (``error``).
        """
        if self.sequence is None:
            raise ValueError(self.error)
        return self.sequence


@dataclass(eq=False)
class RunPlan:
    """The sequences of a run's whole input and this shard's share of them.

    Attributes:
        cfg: the run's configuration.
        sequences: every sequence of the input, sorted by name.
        shard: ``(K, N)``: this shard is K of N; it takes the sequences :func:`vis_annotate.run.shards.assign`
            gives it (balanced by frame count, the same on every machine).
        todo: this shard's sequences to annotate (not done with this configuration, or all with ``force``).
        skipped: this shard's sequences already done with this configuration.
    """

    cfg: RunConfig
    sequences: list[PlannedSequence]
    shard: tuple[int, int]
    todo: list[PlannedSequence]
    skipped: list[PlannedSequence]
    frames: dict[str, int] = field(default_factory=dict)
    """The frame count each sequence of the input was assigned by (empty for a run of one shard)."""

    def state(self, planned: PlannedSequence) -> str:
        """``done``, ``failed`` or ``pending``, from the sequence's markers as they are now."""
        return "done" if self.is_done(planned) else "failed" if self.failure(planned) else "pending"

    def is_done(self, planned: PlannedSequence) -> bool:
        """Whether the sequence's outputs were made with this configuration from these inputs."""
        return sequence_done(self.cfg, planned)

    def failure(self, planned: PlannedSequence) -> str | None:
        """The recorded error of the sequence's last failed attempt, else None."""
        failed = _marker(state_dir(self.cfg.output, planned.name) / "failed.json")
        return None if failed is None else str(failed.get("error"))

    def states(self) -> dict[str, list[str]]:
        """Names of the whole input's sequences (all shards) by state: done, failed, pending."""
        result: dict[str, list[str]] = {"done": [], "failed": [], "pending": []}
        for planned in self.sequences:
            result[self.state(planned)].append(planned.name)
        return result


def sequence_done(cfg: RunConfig, planned: PlannedSequence) -> bool:
    """Whether the sequence's outputs were made with the configuration ``cfg`` from its inputs as
    they are now (its ``done.json`` says so).

    Raises:
        ValueError: an unreadable ``done.json`` (names it).
    """
    done = _marker(state_dir(cfg.output, planned.name) / "done.json")
    if planned.inputs_digest is None or done is None:
        return False
    return done.get("config") == cfg.sequence_digest() and done.get("inputs") == planned.inputs_digest


def _marker(path: Path) -> dict | None:
    """A marker's content, None when there is none.

    Raises:
        ValueError: the file is not a JSON object (names it: delete it to redo the sequence).
    """
    if not path.is_file():
        return None
    try:
        content = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); delete it to annotate the sequence again") from None
    if not isinstance(content, dict):
        raise ValueError(f"{path}: expected a JSON object; delete it to annotate the sequence again")
    return content


def _extra_inputs(cfg: RunConfig) -> list:
    """What every sequence's outputs are made from besides its frames: the detections file, and
    the weights files of the models (a file rewritten in place, say by fine-tuning, is new input)."""
    hashes = weights_hashes(cfg)
    if cfg.segmenter == "coco-json" and cfg.detections:
        path = Path(cfg.detections)
        if not path.is_file():
            raise FileNotFoundError(f"detections file {path} does not exist")
        st = path.stat()
        return [st.st_size, st.st_mtime_ns, *hashes]
    return hashes


def build_plan(cfg: RunConfig, shard: tuple[int, int] = (0, 1), *, force: bool = False) -> RunPlan:
    """The plan of a run: list the input once, and decide what this shard annotates.

    Args:
        cfg: the run's configuration.
        shard: ``(K, N)``, see :class:`RunPlan`.
        force: annotate this shard's sequences even when they are done.

    Raises:
        FileNotFoundError, ValueError: the input or the detections file cannot be read, or the
            output folder is the input or holds it.
    """
    _check_folders(cfg)
    # Sequences cache the frames they keep (static frames dropped, say) under OUT/.state.
    source = build_source(cfg.reader, cfg.input, cache_dir=Path(cfg.output) / STATE, **cfg.source_options())
    extra = _extra_inputs(cfg)
    sequences = []
    for name in source.names():
        if unfit := unfit_for_a_line(name):
            sequences.append(PlannedSequence(name, None, f"{cfg.input}: sequence {name!r} {unfit} (rename it)", extra))
            continue
        try:
            sequences.append(PlannedSequence(name, source.sequence(name), extra_inputs=extra))
        except ValueError as e:
            sequences.append(PlannedSequence(name, None, str(e), extra))
    plan = RunPlan(cfg, sequences, shard, [], [])
    mine = sequences
    if shard[1] > 1:
        weights = frame_weights([p.sequence for p in sequences])
        plan.frames = {p.name: w for p, w in zip(sequences, weights)}
        mine = [p for p, k in zip(sequences, assign(weights, shard[1])) if k == shard[0]]
    for planned in mine:
        (plan.skipped if not force and plan.is_done(planned) else plan.todo).append(planned)
    return plan


def _check_folders(cfg: RunConfig) -> None:
    """An output folder that is the input, or holds it, would be read while it is written.

    Raises:
        ValueError: naming both folders.
    """
    source, out = Path(cfg.input).resolve(), Path(cfg.output).resolve()
    if source == out or out in source.parents:
        raise ValueError(
            f"{out}: the output folder is the input {source} or holds it (choose an output folder outside the input)"
        )


def run_record(cfg: RunConfig, shard: tuple[int, int] | None = None, jobs: int | None = None) -> dict:
    """Configuration, versions and environment of a run, recorded before it starts (``run.json``,
    and ``manifest.json`` without ``shard`` and ``jobs``)."""
    import cv2
    import pycocotools

    versions = {
        "vis_annotate": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "pycocotools": getattr(pycocotools, "__version__", "unknown"),
    }
    if cfg.runs_models:
        import torch
        import torchvision

        versions |= {"torch": torch.__version__, "torchvision": torchvision.__version__}
    record: dict = {
        "config": cfg.to_dict(),
        "config_digest": cfg.sequence_digest(),
        "versions": versions,
        "host": platform.node(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if shard is not None:
        record["shard"] = f"{shard[0]}/{shard[1]}"
    if jobs is not None:
        record["jobs"] = jobs
    return record


def recorded_config(output: str | Path) -> RunConfig:
    """The configuration of the last run started in ``output`` (``OUT/.state/run.json``), its
    output folder set to ``output``.

    Raises:
        FileNotFoundError: ``output`` holds no run.
        ValueError: the record cannot be read back.
    """
    path = Path(output) / STATE / RUN_RECORD
    if not path.is_file():
        raise FileNotFoundError(
            f"{output} holds no vis-annotate run ({path} is missing): start one with `vis-annotate run`"
        )
    try:
        cfg = RunConfig.from_dict(json.loads(path.read_text())["config"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: cannot read the run's configuration back ({e})") from None
    return dataclasses.replace(cfg, output=str(Path(output).resolve()))  # OUT may have moved since
