"""The track edits format (``EDITS.json``, version 1): corrections of a finished dataset as data.

::

    {
      "format": "vis-annotate-edits",
      "version": 1,
      "base": {"seq0000": "3f9a0c5d1e2b4a67"},              optional
      "edits": [
        {"op": "merge", "sequence": "seq0000", "track": 5, "into": 2, "from": 14},
        {"op": "split", "sequence": "seq0000", "track": 3, "frame": 20, "new_track": 13},
        {"op": "swap", "sequence": "seq0000", "track": 1, "with": 4, "from": 17},
        {"op": "set_class", "sequence": "seq0000", "track": 4, "category": "truck"},
        {"op": "delete_track", "sequence": "seq0000", "track": 7},
        {"op": "delete_detection", "sequence": "seq0000", "track": 6, "frame": 3},
        {"op": "accept", "sequence": "seq0000", "track": 2, "frame": 9, "kind": "near_tau"}
      ]
    }

Track ids and frames are those the viewer shows: the ids of the dataset the file was made for, and
0-based frame indices (the MOTS file's). Edits of a sequence apply in the file's order:

- ``merge``: track ``track``'s frames from ``from`` on (all of them without ``from``) join track
  ``into``, which keeps its class; the two must not both hold a frame of what moves.
- ``split``: track ``track``'s frames from ``frame`` on become a new track, which later edits of the
  file call ``new_track`` (default: one more than the largest id in use).
- ``swap``: tracks ``track`` and ``with`` exchange their frames from ``from`` on (an id switch at a
  crossing: one edit instead of two splits and two merges).
- ``set_class``: the track's category, a COCO category id or name (``car``, ``truck``, ``person``,
  ...) that the run's class map keeps.
- ``delete_track``: the track is removed from every frame.
- ``delete_detection``: the track's mask in ``frame`` is removed.
- ``accept``: the review entry of ``track`` at ``frame`` (of ``kind``, or every kind there) was
  reviewed and nothing is to change.

Any edit may name the review entry it answers, ``"entry": {"kind": ..., "track": ..., "frame": ...}``
(``track`` defaults to the edit's); which entries each kind settles is in :mod:`vis_annotate.fix.sequence`.
``base`` maps a sequence to the digest of its MOTS file when the edits were made
(:func:`tracks_digest`; the viewer writes it): a file made for another state of the sequence (before
an earlier fix, or a new run) is refused instead of editing the wrong tracks.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["FORMAT", "VERSION", "OPS", "Edit", "EditFile", "EditError", "parse_edits", "read_edits", "tracks_digest"]

FORMAT = "vis-annotate-edits"
VERSION = 1

# op -> (required fields, optional fields) besides "op", "sequence" and "entry"; all ints but category/kind.
OPS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "merge": (("track", "into"), ("from",)),
    "split": (("track", "frame"), ("new_track",)),
    "swap": (("track", "with", "from"), ()),
    "set_class": (("track", "category"), ()),
    "delete_track": (("track",), ()),
    "delete_detection": (("track", "frame"), ()),
    "accept": (("track", "frame"), ("kind",)),
}
_TEXT_FIELDS = {"kind"}


class EditError(ValueError):
    """A bad edit file or edit: one line naming the file and, for an edit, its index."""


@dataclass(frozen=True)
class Edit:
    """One edit: ``op``, its sequence and its fields (``fields["track"]``, ...), as in the file.

    Attributes:
        index: 0-based position in the file's ``edits`` list (messages name it).
        op: a key of :data:`OPS`.
        sequence: the sequence name.
        fields: the op's fields (ints, and the ``category`` / ``kind`` strings).
        entry: the review entry it answers, ``{"kind", "track", "frame"}``, or None.
    """

    index: int
    op: str
    sequence: str
    fields: Mapping[str, Any]
    entry: Mapping[str, Any] | None = None

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]

    def get(self, key: str, default: Any = None) -> Any:
        return self.fields.get(key, default)

    def to_json(self) -> dict[str, Any]:
        out = {"op": self.op, "sequence": self.sequence, **self.fields}
        if self.entry is not None:
            out["entry"] = dict(self.entry)
        return out


@dataclass(frozen=True)
class EditFile:
    """A parsed edit file.

    Attributes:
        path: where it was read from (for messages; ``<request>`` for a body).
        sha256: hex digest of its bytes: what ``manifest.json`` records and what makes a second
            application a no-op.
        edits: in file order.
        base: sequence -> :func:`tracks_digest` the edits were made against (may be empty).
    """

    path: str
    sha256: str
    edits: tuple[Edit, ...]
    base: Mapping[str, str]

    def sequences(self) -> list[str]:
        """The sequences the file edits, sorted."""
        return sorted({e.sequence for e in self.edits})

    def of(self, sequence: str) -> list[Edit]:
        """The edits of one sequence, in file order."""
        return [e for e in self.edits if e.sequence == sequence]


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_int(where: str, key: str, value: Any, minimum: int) -> None:
    if not _is_int(value):
        raise EditError(f"{where}: field {key!r} must be an integer, got {value!r}")
    if value < minimum:
        raise EditError(f"{where}: field {key!r} must be at least {minimum}, got {value}")


def _parse_edit(path: str, i: int, raw: Any) -> Edit:
    where = f"{path}: edit {i}"
    if not isinstance(raw, Mapping):
        raise EditError(f"{where}: expected an object, got {type(raw).__name__}")
    op = raw.get("op")
    if op not in OPS:
        raise EditError(f"{where}: op {op!r} is not one of {', '.join(OPS)}")
    where = f"{path}: edit {i} ({op})"
    sequence = raw.get("sequence")
    if not isinstance(sequence, str) or not sequence:
        raise EditError(f"{where}: field 'sequence' must be a sequence name, got {sequence!r}")
    required, optional = OPS[op]
    unknown = sorted(set(raw) - {"op", "sequence", "entry", *required, *optional})
    if unknown:
        raise EditError(f"{where}: unknown field(s) {', '.join(map(repr, unknown))}")
    fields: dict[str, Any] = {}
    for key in required + optional:
        if key not in raw:
            if key in required:
                raise EditError(f"{where}: field {key!r} is missing")
            continue
        value = raw[key]
        if key == "category":
            if not (_is_int(value) or isinstance(value, str)):
                raise EditError(f"{where}: field 'category' must be a COCO category id or name, got {value!r}")
        elif key in _TEXT_FIELDS:
            if not isinstance(value, str):
                raise EditError(f"{where}: field {key!r} must be a string, got {value!r}")
        else:
            _check_int(where, key, value, 0 if key in ("from", "frame") else 1)
        fields[key] = value
    entry = raw.get("entry")
    if entry is not None:
        if not isinstance(entry, Mapping) or not isinstance(entry.get("kind"), str):
            raise EditError(f"{where}: field 'entry' must be {{'kind', 'frame'[, 'track']}}, got {entry!r}")
        _check_int(f"{where}: entry", "frame", entry.get("frame"), 0)
        track = entry.get("track", fields["track"])
        _check_int(f"{where}: entry", "track", track, 1)
        entry = {"kind": entry["kind"], "track": track, "frame": entry["frame"]}
    return Edit(i, op, sequence, fields, entry)


def parse_edits(data: bytes, path: str = "<edits>") -> EditFile:
    """Parse and check an edit file's bytes against the format (module docstring).

    Checks what the file alone can tell: the header, each edit's op, fields and their types.
    Whether its sequences, tracks and frames exist is checked against the dataset when it is applied.

    Raises:
        EditError: one line naming ``path`` and, for a bad edit, its index.
    """
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise EditError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, Mapping) or doc.get("format") != FORMAT:
        raise EditError(f"{path}: not a vis-annotate edit file (expected \"format\": \"{FORMAT}\")")
    if doc.get("version") != VERSION:
        raise EditError(f"{path}: edit file version {doc.get('version')!r}; this vis-annotate reads version {VERSION}")
    raw_edits = doc.get("edits")
    if not isinstance(raw_edits, list):
        raise EditError(f"{path}: field 'edits' must be a list")
    base = doc.get("base") or {}
    if not isinstance(base, Mapping) or not all(isinstance(v, str) for v in base.values()):
        raise EditError(f"{path}: field 'base' must map sequence names to digests")
    edits = tuple(_parse_edit(path, i, raw) for i, raw in enumerate(raw_edits))
    return EditFile(path, hashlib.sha256(data).hexdigest(), edits, dict(base))


def read_edits(path: str | Path) -> EditFile:
    """:func:`parse_edits` of a file.

    Raises:
        EditError: the file cannot be read or is not a valid edit file.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise EditError(f"{path}: cannot read the edit file ({e.strerror or e})") from None
    return parse_edits(data, str(path))


def tracks_digest(mots_path: str | Path) -> str:
    """The first 16 hex digits of the SHA-256 of a sequence's MOTS file: its tracks as written
    (ids, classes and masks), the ``base`` of an edit file."""
    return hashlib.sha256(Path(mots_path).read_bytes()).hexdigest()[:16]
