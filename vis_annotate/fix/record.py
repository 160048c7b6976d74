"""Where a fix records itself, and what a later run must know of it (light: no numpy).

- ``OUT/.state/<seq>/done.json``'s ``edits``: each edit file applied to the sequence (its SHA-256,
  time, the sequence's edits, old -> new track ids). A file whose SHA-256 is listed there is not
  applied to that sequence again: applying a file twice changes nothing the second time.
- ``OUT/.state/edits.json``: every application, dataset-wide, which ``manifest.json`` lists under
  ``edits`` (the run's merge copies it too, so a later merge keeps the record).
- A run that would annotate a fixed sequence again (``--force``, other options or changed frames)
  refuses, naming the edits (:func:`refuse_to_undo`), unless told to discard them.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["EDITS_LOG", "applied_edits", "edits_log", "refuse_to_undo", "EditsWouldBeLost"]

EDITS_LOG = "edits.json"


class EditsWouldBeLost(ValueError):
    """A run would annotate sequences corrected by ``vis-annotate fix`` again."""


def applied_edits(out: str | Path, name: str) -> list[dict[str, Any]]:
    """The edit files applied to a sequence (``done.json``'s ``edits``), [] when none or no done.json."""
    path = Path(out) / ".state" / name / "done.json"
    try:
        return list(json.loads(path.read_text()).get("edits") or [])
    except (OSError, ValueError, AttributeError):
        return []


def edits_log(out: str | Path) -> list[dict[str, Any]]:
    """Every fix applied in ``out`` (``.state/edits.json``), oldest first; [] when none."""
    path = Path(out) / ".state" / EDITS_LOG
    try:
        log = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    return log if isinstance(log, list) else []


def refuse_to_undo(out: str | Path, names: Iterable[str], discard: bool = False) -> list[str]:
    """Check that a run about to annotate ``names`` again undoes no fix.

    Args:
        out: the output folder.
        names: the sequences the run would write.
        discard: the user asked to annotate them anyway: their fix records are removed from
            ``done.json`` (the run rewrites it) and the names returned.

    Returns:
        The fixed sequences among ``names`` (annotated again only with ``discard``).

    Raises:
        EditsWouldBeLost: some are fixed and ``discard`` is False (one line naming them and the files).
    """
    fixed = {name: applied_edits(out, name) for name in names}
    fixed = {name: edits for name, edits in fixed.items() if edits}
    if fixed and not discard:
        first = sorted(fixed)[0]
        files = sorted({e.get("file", "?") for e in fixed[first]})
        more = f" and {len(fixed) - 1} other sequence(s) were" if len(fixed) > 1 else " was"
        raise EditsWouldBeLost(
            f"{out}: {first}{more} corrected by `vis-annotate fix` ({', '.join(files)}); annotating them again "
            "would drop the corrections: run without --force and with the options of the first run to keep them, "
            "or pass --discard-edits (then apply the edits again only if the tracks stay the same)"
        )
    return sorted(fixed)
