"""``vis-annotate fix OUT --edits EDITS.json``: apply track edits to a finished dataset and rewrite
everything made from the tracks, in agreement.

Per edited sequence: ``instances/<seq>/*.png`` (only the frames whose ids change),
``segmentation/<seq>/*.npy`` (only frames whose masks change), ``mots/<seq>.txt``,
``.state/<seq>/ytvis.json``, ``tracks.json`` and ``done.json`` (track counts, the review list without
the entries the edits settled, the edits applied). Then ``youtube_vis.json`` (in the class list the
dataset was merged with), ``coco_instances.json`` and ``manifest.json`` (with the edit files under
``edits``), and the viewer's data when ``OUT/viewer`` exists. Frames,
flows and the split do not depend on tracks and stay.

How it stays safe:

- **Checked first.** Every edit is applied in memory to every sequence it names, and every such
  sequence's lock is taken, before anything is written; a bad edit is one line naming the file and
  the edit's index, a sequence a run is writing one line naming it, and nothing is written.
- **Atomic per sequence.** A sequence's new files are written to ``.state/<seq>/fix-staging/``;
  then ``.state/<seq>/fix-commit.json`` lists the moves onto the final names (the commit point),
  the moves are made (``done.json`` last) and the journal removed. A kill before the journal leaves
  the sequence as it was (its staging folder is removed by the next fix or run); a kill after it
  is completed by the next ``fix`` or ``run`` (:func:`recover`) before they read anything.
  ``manifest.json``, ``youtube_vis.json`` and ``coco_instances.json`` are set aside before the first
  sequence is committed and written again after the last one, so they never describe a sequence
  half way.
- **Idempotent.** A sequence's ``done.json`` lists the SHA-256 of each edit file applied to it;
  applying the same file again leaves that sequence alone (and writes nothing when no sequence is
  left to edit). A kill between two sequences is finished by applying the file again.
- **Not undone by a later run.** A fixed sequence keeps its ``done.json`` configuration and input
  digests, so ``vis-annotate run`` with the same options keeps it; a run that would annotate it
  again refuses unless given ``--discard-edits`` (:mod:`vis_annotate.fix.record`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vis_annotate.classes import DEFAULT_CLASS_MAP
from vis_annotate.fix.edits import EditError, EditFile, read_edits, tracks_digest
from vis_annotate.fix.record import EDITS_LOG, applied_edits, edits_log
from vis_annotate.fix.sequence import SequenceTracks, read_json, read_sequence
from vis_annotate.run.lock import LockedError, acquire, wait_for
from vis_annotate.run.merge import write_annotation_files
from vis_annotate.run.sequence import track_stats
from vis_annotate.writers.atomic import write_json
from vis_annotate.writers.instadm import segmentation_stack, write_segmentation
from vis_annotate.writers.instance_map import instance_map, read_instance_map, write_instance_map
from vis_annotate.writers.mots import write_mots
from vis_annotate.writers.tracks import write_tracks
from vis_annotate.writers.ytvis import ytvis_sequence

__all__ = ["FixSummary", "fix", "recover"]

log = logging.getLogger(__name__)

STATE = ".state"
STAGING = "fix-staging"
JOURNAL = "fix-commit.json"
SET_ASIDE = "fix-manifest.json"  # manifest.json while a fix commits sequences
_MERGE_LOCK = "merge-lock.json"
_SEQUENCE_LOCK = "lock.json"
_MERGE_WAIT_S = 600.0


@dataclass
class FixSummary:
    """What a fix did.

    Attributes:
        fixed: sequence -> number of its edits applied now.
        already: sequences this file had been applied to before (left alone).
        ids: sequence -> {track id before: after} of the sequences fixed now.
        dataset_files: whether ``manifest.json``, ``youtube_vis.json`` and ``coco_instances.json``
            were written.
        viewer: whether the viewer's data was written again.
    """

    fixed: dict[str, int] = field(default_factory=dict)
    already: list[str] = field(default_factory=list)
    ids: dict[str, dict[int, int]] = field(default_factory=dict)
    dataset_files: bool = False
    viewer: bool = False


# ---------- commit and recovery ----------


def _move(src: Path, dst: Path) -> None:
    os.replace(src, dst)


def _roll_forward(out: Path, journal: Path) -> None:
    """Make the moves a committed journal lists (those not made yet), then remove it and the staging folder."""
    moves = read_json(journal)["moves"]
    for staged, final in moves:
        src = out / staged
        if src.exists():
            (out / final).parent.mkdir(parents=True, exist_ok=True)
            _move(src, out / final)
    journal.unlink()
    shutil.rmtree(journal.parent / STAGING, ignore_errors=True)


def recover(out: str | Path) -> list[str]:
    """Finish the fixes a kill interrupted after their commit point, and remove uncommitted staging.

    Returns:
        The sequences whose committed fix was completed now.
    """
    state = Path(out) / STATE
    if not state.is_dir():
        return []
    done = []
    for journal in sorted(state.glob(f"*/{JOURNAL}")):
        log.warning("%s: completing the fix a kill interrupted", journal.parent.name)
        _roll_forward(Path(out), journal)
        record = applied_edits(out, journal.parent.name)[-1]  # the committed done.json's newest
        _log_applied(Path(out), record["file"], record["sha256"], journal.parent.name, len(record["edits"]))
        done.append(journal.parent.name)
    for staging in state.glob(f"*/{STAGING}"):
        if not (staging.parent / JOURNAL).exists():
            shutil.rmtree(staging, ignore_errors=True)
    return done


# ---------- one sequence ----------


def _edited(out: Path, name: str, edit_file: EditFile, class_map: Mapping[int, int]) -> SequenceTracks:
    """The sequence with the file's edits applied in memory.

    Raises:
        EditError: a bad edit, or the file was made for another state of the sequence.
    """
    base = edit_file.base.get(name)
    if base is not None:
        now = tracks_digest(out / "mots" / f"{name}.txt")
        if now != base:
            raise EditError(
                f"{edit_file.path}: made for another state of {name} (its tracks were {base}, now {now}: "
                "fixed or annotated again since); export the edits again from the viewer of the dataset as it is"
            )
    seq = read_sequence(out, name, class_map)
    for edit in edit_file.of(name):
        seq.apply(edit, edit_file.path)
    return seq


def _commit_sequence(out: Path, seq: SequenceTracks, edit_file: EditFile, class_map: Mapping[int, int]) -> dict:
    """Stage the sequence's new files, commit them (journal), move them; returns old -> new ids."""
    name, stems = seq.name, seq.stems
    state = out / STATE / name
    staging = state / STAGING
    shutil.rmtree(staging, ignore_errors=True)
    tracked, new_id, review = seq.finish()
    moves: list[tuple[Path, Path]] = []

    def stage(rel: str, final: Path) -> Path:
        path = staging / rel
        moves.append((path, final))
        return path

    for t, stem in enumerate(stems):
        frame = tracked[t]
        png = out / "instances" / name / f"{stem}.png"
        if not np.array_equal(instance_map(frame, class_map), read_instance_map(png)):
            write_instance_map(stage(f"instances/{stem}.png", png), frame, class_map)
        npy = out / "segmentation" / name / f"{stem}.npy"
        stack = segmentation_stack(frame)
        try:
            same = np.array_equal(np.load(npy), stack)
        except (OSError, ValueError):
            same = False
        if not same:
            write_segmentation(stage(f"segmentation/{stem}.npy", npy), frame)
    write_mots(stage("mots.txt", out / "mots" / f"{name}.txt"), tracked, class_map)
    write_tracks(stage("tracks.json", state / "tracks.json"), tracked, class_map)
    write_json(stage("ytvis.json", state / "ytvis.json"), ytvis_sequence(name, stems, seq.height, seq.width, tracked))
    done = read_json(state / "done.json")
    ids = {str(old): new for old, new in sorted(new_id.items())}
    record = {
        "file": edit_file.path,
        "sha256": edit_file.sha256,
        "applied": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "edits": [e.to_json() for e in edit_file.of(name)],
        "ids": ids,
        "review_settled": len(seq.settled),
    }
    done |= track_stats(tracked, class_map) | {"review": review, "edits": [*done.get("edits", []), record]}
    write_json(stage("done.json", state / "done.json"), done)  # last in the list: moved last

    journal = {"moves": [[str(a.relative_to(out)), str(b.relative_to(out))] for a, b in moves]}
    write_json(state / JOURNAL, journal)  # the commit point
    _roll_forward(out, state / JOURNAL)
    return {old: new for old, new in new_id.items()}


# ---------- the dataset ----------


def _base_manifest(out: Path) -> tuple[dict, Path]:
    for path in (out / "manifest.json", out / STATE / SET_ASIDE):
        if path.is_file():
            return read_json(path), path
    raise FileNotFoundError(
        f"{out}: no manifest.json: `vis-annotate fix` edits a finished dataset (run, or merge, it first)"
    )


def _log_applied(out: Path, file: str, sha256: str, name: str, count: int) -> None:
    """Add a sequence just committed to ``.state/edits.json``'s entry of its edit file (a new entry
    when there is none, or when that sequence is in it already: the file applied again after a run
    discarded it). Written sequence by sequence, so that a fix stopped half way lists what it did."""
    history = edits_log(out)
    entry = next((e for e in reversed(history) if e.get("sha256") == sha256), None)
    if entry is None or name in (entry.get("sequences") or {}):
        entry = {"file": file, "sha256": sha256, "applied": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "sequences": {}}
        history.append(entry)
    entry["sequences"] = {**(entry.get("sequences") or {}), name: count}
    write_json(out / STATE / EDITS_LOG, history, indent=2)


def _write_dataset_files(out: Path, manifest: dict) -> None:
    names = sorted(manifest.get("sequences") or {})
    parts = [read_json(out / STATE / n / "ytvis.json") for n in names]
    # The class list the dataset was merged with (a manifest older than the option: COCO ids).
    scheme = (manifest.get("ytvis_classes") or {}).get("scheme") or "coco"
    dropped = write_annotation_files(out, parts, scheme)
    sequences = {n: read_json(out / STATE / n / "done.json") for n in names}
    manifest = manifest | {
        "sequences": sequences,
        "edits": edits_log(out),
        "ytvis_classes": {"scheme": scheme, "dropped": dropped},
    }
    totals = dict(manifest.get("totals") or {})
    totals["tracks"] = sum(s.get("tracks", 0) for s in sequences.values())
    manifest["totals"] = totals
    write_json(out / "manifest.json", manifest)


def fix(out: str | Path, edits: str | Path, *, check: bool = False, viewer: bool = True) -> FixSummary:
    """Apply an edit file to the finished dataset ``out`` (module docstring).

    Args:
        out: the dataset (a run's output folder, merged).
        edits: the edit file (:mod:`vis_annotate.fix.edits`).
        check: only check the edits against the dataset; write nothing.
        viewer: write the viewer's data again when ``out/viewer`` exists.

    Raises:
        EditError: a bad edit file or edit (nothing written).
        FileNotFoundError, ValueError: not a finished dataset, or one of its files is unreadable.
        LockedError: a run is writing one of the sequences.
    """
    out = Path(out)
    if not check:
        recover(out)
    edit_file = read_edits(edits)
    manifest, manifest_path = _base_manifest(out)
    names = set(manifest.get("sequences") or {})
    for edit in edit_file.edits:
        if edit.sequence not in names:
            listed = ", ".join(sorted(names)[:8]) + (" ..." if len(names) > 8 else "")
            raise EditError(
                f"{edit_file.path}: edit {edit.index} ({edit.op}): sequence {edit.sequence!r} is not in the dataset "
                f"({manifest_path.name} lists {listed or 'none'})"
            )
    recorded = (manifest.get("config") or {}).get("class_map") or DEFAULT_CLASS_MAP
    class_map = {int(k): int(v) for k, v in recorded.items()}
    summary = FixSummary()
    todo = []
    for name in edit_file.sequences():
        if any(r.get("sha256") == edit_file.sha256 for r in applied_edits(out, name)):
            summary.already.append(name)
        else:
            _edited(out, name, edit_file, class_map)  # every edit checked before anything is written
            todo.append(name)
    if check:
        summary.fixed = {n: len(edit_file.of(n)) for n in todo}
        return summary
    if not todo and manifest_path.name == "manifest.json":
        return summary

    with wait_for(out / STATE / _MERGE_LOCK, _MERGE_WAIT_S), contextlib.ExitStack() as locks:
        for name in todo:  # every lock before anything is written: a busy sequence stops the fix whole
            try:
                locks.enter_context(acquire(out / STATE / name / _SEQUENCE_LOCK))
            except LockedError as e:
                raise LockedError(f"{name}: a run is writing it ({e}); fix it once the run is done") from None
        if manifest_path.name == "manifest.json":
            write_json(out / STATE / SET_ASIDE, manifest)
            # The manifest first: it says the dataset is whole.
            for file in ("manifest.json", "youtube_vis.json", "coco_instances.json"):
                (out / file).unlink(missing_ok=True)
        for name in todo:
            seq = _edited(out, name, edit_file, class_map)
            summary.ids[name] = _commit_sequence(out, seq, edit_file, class_map)
            summary.fixed[name] = len(edit_file.of(name))
            _log_applied(out, edit_file.path, edit_file.sha256, name, summary.fixed[name])
        _write_dataset_files(out, manifest)
        (out / STATE / SET_ASIDE).unlink(missing_ok=True)
        summary.dataset_files = True

    if viewer and (out / "viewer" / "index.html").is_file():
        from vis_annotate.viewer import write_viewer

        write_viewer(out)
        summary.viewer = True
    return summary
