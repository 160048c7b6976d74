"""One finished sequence's tracks as an editable model, the edits applied to it, and the tracked
sequence and review list that come out.

A sequence is read back from what the run wrote: the id maps ``instances/<seq>/*.png`` (masks,
track and class ids), ``.state/<seq>/ytvis.json`` (frame names, size, each track's COCO category
and score), ``.state/<seq>/tracks.json`` (which frames were matched and which interpolated) and
``done.json`` (the review list).

Ids after a fix: the tracks are numbered again by size, as the tracker's finish numbers them
(track 1 has the largest maximum area over its frames; ties: the earlier first frame, then the
smaller id before the fix), so a fixed dataset keeps the contract of every dataset we write. The
old -> new ids are recorded with the edits (``done.json``'s ``edits``).

Which review entries an edit settles (they leave the list; the others follow their masks to the
new ids):

- ``accept``: the entries of ``track`` at ``frame`` (of ``kind`` when given);
- ``merge``: the entries at the frames that moved, and the ``short_track`` entries of both tracks;
- ``split`` and ``swap``: the entries at the first frame that moved (the link that was wrong);
- ``set_class``: the track's ``class_change`` entries;
- ``delete_track``: all of the track's entries; ``delete_detection``: the track's entries at that frame;
- any edit's ``entry``: that entry.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vis_annotate.classes import COCO_NAMES, DEFAULT_CLASS_MAP, mots_class_id
from vis_annotate.fix.edits import Edit, EditError
from vis_annotate.instances import TrackedSequence, TrackInfo, frame_runs
from vis_annotate.masks import BoxedMask
from vis_annotate.writers.mots import split_object_id

__all__ = ["Cell", "SequenceTracks", "read_sequence"]


@dataclass
class Cell:
    """A track's mask in one frame.

    Attributes:
        mask: the mask.
        observed: a matched detection (False: filled in by gap interpolation).
        origin: the id of the track that held it before the edits (review entries follow it).
    """

    mask: BoxedMask
    observed: bool
    origin: int


@dataclass
class _Track:
    category: int  # COCO category id
    score: float  # mean detection score of its frames
    cells: dict[int, Cell] = field(default_factory=dict)


def _frames_text(frames: Sequence[int]) -> str:
    """``frame 3``, ``frames 0-4``, ``frames 0-4, 6-16`` (runs of consecutive frames)."""
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in frame_runs(frames))
    return f"frame {text}" if len(frames) == 1 else f"frames {text}"


@dataclass
class SequenceTracks:
    """The tracks of one sequence while it is edited.

    Attributes:
        name: the sequence.
        stems: frame stems in order (``T`` of them).
        height, width: frame size.
        tracks: id -> track, ids as the edits name them (those of the dataset, then new ones).
        review: the review list before the edits (``done.json``'s).
        class_map: COCO category -> KITTI-MOTS class id (the run's).
    """

    name: str
    stems: list[str]
    height: int
    width: int
    tracks: dict[int, _Track]
    review: list[dict[str, Any]]
    class_map: Mapping[int, int] = field(default_factory=lambda: dict(DEFAULT_CLASS_MAP))
    settled: set[int] = field(default_factory=set)  # indices into review

    # ---------- applying ----------

    def apply(self, edit: Edit, where: str) -> None:
        """Apply one edit (its sequence is this one).

        Raises:
            EditError: ``"<where>: edit <i> (<op>): <what is wrong>"``: an unknown track, a frame out
                of range, tracks that overlap in time, a review entry that is not listed.
        """
        prefix = f"{where}: edit {edit.index} ({edit.op}): {self.name}"
        try:
            getattr(self, f"_{edit.op}")(edit)
            if edit.entry is not None:
                self.settled |= self._entries(edit.entry["track"], edit.entry["frame"], edit.entry["kind"])
        except _Bad as e:
            raise EditError(f"{prefix}: {e}") from None

    def _track(self, tid: int) -> _Track:
        if tid not in self.tracks:
            ids = sorted(self.tracks)
            listed = ", ".join(map(str, ids[:12])) + (" ..." if len(ids) > 12 else "")
            raise _Bad(f"has no track {tid} (its tracks: {listed or 'none'})")
        return self.tracks[tid]

    def _frame(self, t: int) -> int:
        if not 0 <= t < len(self.stems):
            raise _Bad(f"frame {t} is out of range (the sequence has frames 0..{len(self.stems) - 1})")
        return t

    def _moved(self, tid: int, start: int | None) -> dict[int, Cell]:
        track = self._track(tid)
        if start is not None:
            self._frame(start)
        moved = {t: c for t, c in track.cells.items() if start is None or t >= start}
        if not moved:
            raise _Bad(f"track {tid} has no frame from {start} on (it is in {_frames_text(track.cells)})")
        return moved

    def _entries_at(self, cells: Mapping[int, Cell], kinds: set[str] | None = None) -> set[int]:
        """Review entries at the cells' (origin, frame)."""
        at = {(c.origin, t) for t, c in cells.items()}
        return {
            i
            for i, e in enumerate(self.review)
            if (e["track"], e["frame"]) in at and (kinds is None or e["kind"] in kinds)
        }

    def _entries_of(self, track: _Track, kinds: set[str] | None = None) -> set[int]:
        origins = {c.origin for c in track.cells.values()}
        return {i for i, e in enumerate(self.review) if e["track"] in origins and (kinds is None or e["kind"] in kinds)}

    def _entries(self, tid: int, t: int, kind: str | None) -> set[int]:
        found = {
            i
            for i, e in enumerate(self.review)
            if e["track"] == tid and e["frame"] == t and (kind is None or e["kind"] == kind)
        }
        if not found:
            what = f"{kind} entry" if kind else "entry"
            raise _Bad(f"the review list has no {what} of track {tid} at frame {t}")
        return found

    def _merge(self, edit: Edit) -> None:
        source, target = edit["track"], edit["into"]
        if source == target:
            raise _Bad(f"merges track {source} into itself")
        into = self._track(target)
        moved = self._moved(source, edit.get("from"))
        both = sorted(set(moved) & set(into.cells))
        if both:
            raise _Bad(
                f"tracks {source} and {target} overlap in time (both in {_frames_text(both)}, {len(both)} frame(s)): "
                "split one of them first, or merge from a later frame"
            )
        self.settled |= self._entries_at(moved) | self._entries_of(into, {"short_track"})
        self.settled |= self._entries_of(self.tracks[source], {"short_track"})
        n_into, n_moved = len(into.cells), len(moved)
        into.score = (into.score * n_into + self.tracks[source].score * n_moved) / (n_into + n_moved)
        for t, cell in moved.items():
            into.cells[t] = cell
            del self.tracks[source].cells[t]
        if not self.tracks[source].cells:
            del self.tracks[source]

    def _split(self, edit: Edit) -> None:
        tid, t = edit["track"], self._frame(edit["frame"])
        track = self._track(tid)
        moved = self._moved(tid, t)
        if len(moved) == len(track.cells):
            raise _Bad(f"track {tid} starts at frame {min(track.cells)}: a split at frame {t} leaves nothing before it")
        new = edit.get("new_track", max(self.tracks) + 1)
        if new in self.tracks:
            raise _Bad(f"new_track {new} is an id in use")
        first = min(moved)
        self.settled |= self._entries_at({first: moved[first]}) | self._entries_of(track, {"short_track"})
        self.tracks[new] = _Track(track.category, track.score, moved)
        for t_ in moved:
            del track.cells[t_]

    def _swap(self, edit: Edit) -> None:
        a, b, t = edit["track"], edit["with"], self._frame(edit["from"])
        if a == b:
            raise _Bad(f"swaps track {a} with itself")
        ta, tb = self._track(a), self._track(b)
        ma = {s: c for s, c in ta.cells.items() if s >= t}
        mb = {s: c for s, c in tb.cells.items() if s >= t}
        if not ma and not mb:
            raise _Bad(f"neither track {a} nor track {b} has a frame from {t} on")
        for moved in (ma, mb):
            if moved:
                first = min(moved)
                self.settled |= self._entries_at({first: moved[first]})
        for s in ma:
            del ta.cells[s]
        for s in mb:
            del tb.cells[s]
        ta.cells.update(mb)
        tb.cells.update(ma)
        for tid in (a, b):
            if not self.tracks[tid].cells:
                del self.tracks[tid]

    def _set_class(self, edit: Edit) -> None:
        track = self._track(edit["track"])
        track.category = self._category(edit["category"])
        self.settled |= self._entries_of(track, {"class_change"})

    def _category(self, value: int | str) -> int:
        if isinstance(value, str):
            by_name = {name: cid for cid, name in COCO_NAMES.items()}
            if value not in by_name:
                raise _Bad(f"category {value!r} is not a COCO category name ({', '.join(by_name)})")
            value = by_name[value]
        if value not in self.class_map:
            kept = ", ".join(f"{cid} {COCO_NAMES.get(cid, '?')}" for cid in sorted(self.class_map))
            raise _Bad(f"COCO category {value} is not among the run's classes ({kept})")
        return value

    def _delete_track(self, edit: Edit) -> None:
        track = self._track(edit["track"])
        self.settled |= self._entries_of(track)
        del self.tracks[edit["track"]]

    def _delete_detection(self, edit: Edit) -> None:
        tid, t = edit["track"], self._frame(edit["frame"])
        track = self._track(tid)
        if t not in track.cells:
            raise _Bad(f"track {tid} has no mask in frame {t} (it is in {_frames_text(track.cells)})")
        self.settled |= self._entries_at({t: track.cells[t]})
        del track.cells[t]
        if not track.cells:
            del self.tracks[tid]

    def _accept(self, edit: Edit) -> None:
        self.settled |= self._entries(edit["track"], self._frame(edit["frame"]), edit.get("kind"))

    # ---------- the result ----------

    def finish(self) -> tuple[TrackedSequence, dict[int, int], list[dict[str, Any]]]:
        """The tracked sequence after the edits, ids renumbered by size (module docstring).

        Returns:
            The tracked sequence (every frame of a track carries its category and score), the new id
            of each edited track id, and the review list: entries not settled, on their new ids,
            worst doubt first.
        """
        stats = {
            tid: (-max(c.mask.area for c in tr.cells.values()), min(tr.cells), tid) for tid, tr in self.tracks.items()
        }
        order = sorted(self.tracks, key=lambda tid: stats[tid])
        new_id = {tid: i + 1 for i, tid in enumerate(order)}
        frames: list[list[tuple[BoxedMask, int, int, float]]] = [[] for _ in self.stems]
        infos = []
        for tid in order:
            track = self.tracks[tid]
            for t, cell in sorted(track.cells.items()):
                frames[t].append((cell.mask, new_id[tid], track.category, track.score))
            observed = tuple(t for t, c in sorted(track.cells.items()) if c.observed)
            interpolated = tuple(t for t, c in sorted(track.cells.items()) if not c.observed)
            infos.append(TrackInfo(new_id[tid], track.category, observed, interpolated))
        tracked = TrackedSequence(frames, self.height, self.width, infos)
        return tracked, new_id, self._review(new_id)

    def _review(self, new_id: Mapping[int, int]) -> list[dict[str, Any]]:
        owner: dict[tuple[int, int], int] = {}  # (origin, frame) -> new id
        share: dict[int, dict[int, int]] = {}  # origin -> new id -> frames
        for tid, track in self.tracks.items():
            for t, cell in track.cells.items():
                owner[(cell.origin, t)] = new_id[tid]
                counts = share.setdefault(cell.origin, {})
                counts[new_id[tid]] = counts.get(new_id[tid], 0) + 1
        out = []
        for i, entry in enumerate(self.review):
            if i in self.settled:
                continue
            tid = owner.get((entry["track"], entry["frame"]))
            if tid is None and entry["track"] in share:  # its frame deleted: the track that holds most of it
                tid = min(share[entry["track"]].items(), key=lambda kv: (-kv[1], kv[0]))[0]
            if tid is None:
                continue
            entry = {**entry, "track": tid}
            if entry["kind"] == "fragment" and (entry := _fragment_renamed(entry, owner)) is None:
                continue
            out.append(entry)
        # Stable: entries of equal doubt keep the order the review gave them (module track.review).
        return sorted(out, key=lambda e: -e["doubt"])


def _fragment_renamed(entry: dict[str, Any], owner: Mapping[tuple[int, int], int]) -> dict[str, Any] | None:
    """A ``fragment`` entry with the earlier track it names (``detail.after``, in its message too)
    by its id after the edits; None when the edits deleted that track or joined the two."""
    detail = entry["detail"]
    old = detail["after"]
    new = owner.get((old, entry["frame"] - detail["gap"]))  # where the earlier track was last seen
    if new is None or new == entry["track"]:
        return None
    message = entry["message"].replace(f"after track {old} was", f"after track {new} was", 1)
    return {**entry, "message": message, "detail": {**detail, "after": new}}


class _Bad(Exception):
    """What is wrong with an edit (without where: :meth:`SequenceTracks.apply` adds it)."""


def read_json(path: Path) -> Any:
    """A JSON file of a finished output; a ValueError naming the file if it cannot be read."""
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise ValueError(f"{path}: cannot read it ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def read_sequence(out: str | Path, name: str, class_map: Mapping[int, int] = DEFAULT_CLASS_MAP) -> SequenceTracks:
    """Read a finished sequence's tracks (module docstring).

    Raises:
        ValueError: a file is missing or unreadable, or the id maps and the YouTube-VIS part
            disagree on the tracks (names the file).
    """
    out = Path(out)
    state = out / ".state" / name
    part = read_json(state / "ytvis.json")
    done = read_json(state / "done.json")
    try:
        video = part["video"]
        stems = [f[len(name) + 1 :].removesuffix(".jpg") for f in video["file_names"]]
        height, width = int(video["height"]), int(video["width"])
        by_track = {int(a["track_id"]): a for a in part["annotations"]}
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{state / 'ytvis.json'}: not a YouTube-VIS part of vis-annotate ({e!r})") from None
    interpolated: dict[int, set[int]] = {}
    tracks_path = state / "tracks.json"
    if tracks_path.is_file():
        for entry in read_json(tracks_path).get("tracks", []):
            interpolated[int(entry["id"])] = set(entry.get("interpolated", []))
    tracks: dict[int, _Track] = {}
    for t, stem in enumerate(stems):
        path = out / "instances" / name / f"{stem}.png"
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if ids is None or ids.ndim != 2 or ids.dtype != np.uint16:
            raise ValueError(f"{path}: missing, or not a 16-bit id map")
        if ids.shape != (height, width):
            raise ValueError(f"{path}: {ids.shape[1]}x{ids.shape[0]}, the sequence is {width}x{height}")
        for value in np.unique(ids[ids > 0]):
            _, tid = split_object_id(int(value))
            if tid not in by_track:
                raise ValueError(f"{path}: track {tid} is not in {state / 'ytvis.json'}")
            ann = by_track[tid]
            track = tracks.setdefault(tid, _Track(int(ann["category_id"]), float(ann.get("score") or 1.0)))
            observed = t not in interpolated.get(tid, set())
            track.cells[t] = Cell(BoxedMask.of(ids == value), observed, tid)
    review = [dict(e) for e in done.get("review") or []]
    for tid, track in tracks.items():
        mots_class_id(track.category, class_map)  # a category the run's map does not hold: KeyError
    return SequenceTracks(name, stems, height, width, tracks, review, dict(class_map))
