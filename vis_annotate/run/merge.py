"""The dataset-wide files: ``youtube_vis.json``, ``coco_instances.json``, ``train.txt`` / ``val.txt``
and ``manifest.json``.

They describe the sequences whose files are on disk and done, never more:

- :func:`merge` writes them once no sequence of the input is pending, from the sequences done at
  that moment whose files are all there (a sequence marked done whose files are missing is
  marked pending again, and nothing is merged); ``manifest.json`` is written last.
- :func:`retract` removes them before a run rewrites a sequence they list; ``merge`` removes
  them when no sequence is done, or when it fails half way.

Both hold ``OUT/.state/merge-lock.json`` (:mod:`vis_annotate.run.lock`) while they look and write, so
shards that finish together merge one after the other.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Collection, Iterable
from pathlib import Path

from vis_annotate.fix.record import edits_log
from vis_annotate.run.lock import wait_for
from vis_annotate.run.plan import STATE, RunPlan, run_record, sequence_folders, state_dir
from vis_annotate.sources import eigen_test_sequences
from vis_annotate.writers.atomic import sync_to_disk, write_json
from vis_annotate.writers.coco_instances import coco_instances
from vis_annotate.writers.split import split_sequences, write_split
from vis_annotate.writers.ytvis import merge_ytvis
from vis_annotate.writers.ytvis_classes import relabel

__all__ = ["DATASET_FILES", "merge", "retract", "write_annotation_files", "empty_sequences", "dataset_warnings"]

log = logging.getLogger(__name__)

#: In the order they are written; ``manifest.json``, which lists the sequences, last.
DATASET_FILES = ("youtube_vis.json", "coco_instances.json", "train.txt", "val.txt", "manifest.json")
MERGE_LOCK = "merge-lock.json"
#: Seconds to wait for another process's merge (it reads every sequence's part and writes the files).
MERGE_WAIT_S = 600.0


def _remove(out: Path) -> None:
    """Remove the dataset-wide files (``manifest.json`` last: until then it says what to remove)."""
    for name in DATASET_FILES:
        (out / name).unlink(missing_ok=True)


def _listed(out: Path) -> set[str] | None:
    """The sequences the dataset-wide files describe (``manifest.json``), None when it cannot tell."""
    manifest = out / "manifest.json"
    if not any((out / name).exists() for name in DATASET_FILES):
        return set()
    try:
        return set(json.loads(manifest.read_text())["sequences"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def retract(output: str | Path, names: Collection[str]) -> None:
    """Remove the dataset-wide files of ``output`` if they describe any of ``names`` (sequences
    about to be rewritten), or if what they describe cannot be told."""
    out = Path(output)
    with wait_for(out / STATE / MERGE_LOCK, MERGE_WAIT_S):
        listed = _listed(out)
        if listed is None or listed & set(names):
            log.info("%s: dataset files removed while sequences they list are rewritten (merged again after)", out)
            _remove(out)


def _missing(out: Path, name: str, stems: list[str]) -> Path | None:
    """The first file of a done sequence that is not on disk, else None (one listing per folder)."""
    mots = out / "mots" / f"{name}.txt"
    if not mots.is_file():
        return mots
    image, segmentation, instances, flow_f, flow_b, state = sequence_folders(out, name)
    expected = {
        image: [f"{s}.jpg" for s in stems] + ["cam.txt"],
        segmentation: [f"{s}.npy" for s in stems],
        instances: [f"{s}.png" for s in stems],
        flow_f: [f"{s}.flo" for s in stems[:-1]],
        flow_b: [f"{s}.flo" for s in stems[:-1]],
        state: ["tracks.json"],
    }
    for folder, files in expected.items():
        present = set(os.listdir(folder)) if folder.is_dir() else set()
        for file in files:
            if file not in present:
                return folder / file
    return None


def _part_on_disk(out: Path, name: str) -> dict | None:
    """The YouTube-VIS part of a done sequence whose files are all on disk; else None, after
    marking it pending (its ``done.json`` removed) with a warning that names the missing file."""
    state = state_dir(out, name)
    try:
        part = json.loads((state / "ytvis.json").read_text())
        stems = [f[len(name) + 1 :].removesuffix(".jpg") for f in part["video"]["file_names"]]
        missing = _missing(out, name, stems)
    except (OSError, ValueError, KeyError, TypeError) as e:
        missing = f"{state / 'ytvis.json'} ({e})"
    if missing is None:
        return part
    log.warning("%s: missing, though %s was marked done: it is annotated again by the next run", missing, name)
    (state / "done.json").unlink(missing_ok=True)
    return None


def merge(plan: RunPlan) -> bool:
    """Write the dataset-wide files once no sequence is pending; returns whether it did.

    Failed sequences are left out of train.txt / val.txt and youtube_vis.json and listed in
    ``manifest.json``. Its ``stages`` lists what produced the sequences' stages (models, weights
    hashes, device; each distinct record once, each sequence's own in its entry under ``sequences``).
    With no sequence done (or one whose files are missing) the files are removed.

    Raises:
        LockedError: another process kept merging for :data:`MERGE_WAIT_S` seconds.
        OutputError: the files cannot be written (none of them is left then).
    """
    out = Path(plan.cfg.output)
    with wait_for(out / STATE / MERGE_LOCK, MERGE_WAIT_S):
        states = plan.states()
        if states["pending"]:
            log.info("%d sequence(s) still pending: dataset files not merged yet", len(states["pending"]))
            return False
        if not states["done"]:
            log.warning("no sequence is done: dataset files not written")
            _remove(out)
            return False
        parts = {name: _part_on_disk(out, name) for name in states["done"]}
        if None in parts.values():
            _remove(out)
            return False
        try:
            _write(plan, out, parts, states["failed"])
        except BaseException:
            _remove(out)
            raise
    return True


def write_annotation_files(out: Path, parts: Iterable[dict], scheme: str) -> dict[str, int]:
    """``youtube_vis.json`` (in the class list ``scheme``, ``--ytvis-classes``) and
    ``coco_instances.json`` (COCO ids) of the sequences' YouTube-VIS ``parts``; returns the tracks
    the class list left out, per COCO class name. ``merge`` and ``vis-annotate fix`` write them here."""
    ytvis = merge_ytvis(parts)
    relabelled, dropped = relabel(ytvis, scheme)
    write_json(out / "youtube_vis.json", relabelled)
    write_json(out / "coco_instances.json", coco_instances(ytvis))
    return dropped


def _write(plan: RunPlan, out: Path, parts: dict[str, dict], failed_names: list[str]) -> None:
    cfg, done = plan.cfg, sorted(parts)
    # The old manifest goes first: a merge killed before its new one must not leave it vouching
    # for the files being rewritten.
    (out / "manifest.json").unlink(missing_ok=True)
    dropped = write_annotation_files(out, parts.values(), cfg.ytvis_classes)
    held_out = sorted(eigen_test_sequences(done)) if cfg.exclude_eigen_test else []
    train, val = split_sequences(done, cfg.val_fraction, held_out=held_out)
    write_split(out, train, val)
    sequences = {n: json.loads((state_dir(out, n) / "done.json").read_text()) for n in done}
    failed_names = set(failed_names)
    failed = {p.name: plan.failure(p) for p in plan.sequences if p.name in failed_names}
    manifest = run_record(cfg) | {
        "stages": _distinct(s.get("stages") for s in sequences.values()),
        "sequences": sequences,
        "failed": failed,
        "split": {
            "train": train,
            "val": val,
            "held_out": held_out,  # the Eigen test drives' cameras, with exclude_eigen_test
            "rule": "stable hash of the drive name, see vis_annotate.writers.split",
        },
        "ytvis_classes": {"scheme": cfg.ytvis_classes, "dropped": dropped},
        "totals": {
            "sequences": len(done),
            "frames": sum(s["frames"] for s in sequences.values()),
            "tracks": sum(s["tracks"] for s in sequences.values()),
        },
        "edits": edits_log(out),  # what `vis-annotate fix` applied (each sequence's own in its entry)
    }
    manifest["warnings"] = dataset_warnings(sequences, val)
    sync_to_disk(out)
    write_json(out / "manifest.json", manifest)


def empty_sequences(output: str | Path, names: Iterable[str]) -> list[str]:
    """The sequences of ``names`` whose ``done.json`` counts no track (a segmenter that found
    nothing, or detections that were all filtered out): a success on disk, but nothing to train on."""
    empty = []
    for name in names:
        try:
            stats = json.loads((state_dir(output, name) / "done.json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(stats, dict) and stats.get("tracks", 1) == 0:
            empty.append(name)
    return sorted(empty)


def dataset_warnings(sequences: dict[str, dict], val: list[str]) -> list[str]:
    """What a user should know of the merged dataset: sequences without tracks, an empty val.txt."""
    warnings = []
    for name, stats in sorted(sequences.items()):
        if stats.get("tracks", 1) == 0:
            detections = sum(stats.get("detections_per_coco_category", {}).values())
            warnings.append(
                f"{name}: no tracks in {stats.get('frames', '?')} frames ({detections} detections kept): "
                "no instances to train on"
            )
    if sequences and not val:
        warnings.append(
            f"val.txt is empty ({len(sequences)} sequence(s), too few for --val-fraction): insta-dm train runs "
            "without validation"
        )
    return warnings


def _distinct(records: Iterable[dict | None]) -> list[dict]:
    """What produced the sequences' stages, each record once (shards on other machines may differ
    in device; sequences of earlier versions have none)."""
    distinct: list[dict] = []
    for record in records:
        if record is not None and record not in distinct:
            distinct.append(record)
    return distinct
