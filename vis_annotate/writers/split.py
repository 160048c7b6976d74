"""Deterministic train/val split of sequence names, and the ``train.txt`` / ``val.txt`` files.

How a name is assigned:

0. A name in the caller's ``held_out`` set goes to neither file (test drives: training or
   validating on them leaks the test set; the caller records the set in ``manifest.json``).
1. Its *group* is a KITTI drive's name without its camera suffix ``_00`` .. ``_03``
   (``2011_09_26_drive_0001_sync_02`` and ``..._sync_03`` form the group
   ``2011_09_26_drive_0001_sync``), so both cameras of a drive land in the same split, as in
   SC-SfMLearner's preparation. Other names are their own group (``clip_01`` and ``clip_02`` are
   two clips).
2. The group goes to val when ``u < val_fraction``, where ``u`` in [0, 1) is the first 8 bytes
   of ``sha256(f"{seed}:{group}")`` read as a big-endian integer and divided by 2**64.
   The decision depends on the group name and the seed only: shards agree without
   coordination, and adding or removing sequences never moves the others.
3. Two fixes keep both files useful, and only these depend on the whole list: if every group
   drew val, the group with the largest ``u`` goes to train; if ``val_fraction > 0``, there
   are at least two groups and none drew val, the group with the smallest ``u`` goes to val.

Both lists come back sorted by name.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Collection, Iterable, Sequence
from pathlib import Path

from vis_annotate.writers.atomic import write_bytes

__all__ = ["split_group", "split_sequences", "unfit_for_a_line", "write_split", "read_split"]

_CAMERA_SUFFIX = re.compile(r"(_drive_\d{4}_sync)_0[0-3]$")


def split_group(name: str) -> str:
    """The group of a sequence name: a KITTI drive's name without its ``_00`` .. ``_03`` camera
    suffix; any other name itself."""
    return _CAMERA_SUFFIX.sub(r"\1", name)


def unfit_for_a_line(name: str) -> str | None:
    """Why ``name`` cannot be one line of a split file (the loader strips each line's last
    character and nothing else), or None when it can."""
    if not name:
        return "is empty"
    if "\n" in name or "\r" in name:
        return "holds a line break"
    if name != name.strip():
        return "starts or ends with white space"
    return None


def _draw(group: str, seed: int) -> float:
    digest = hashlib.sha256(f"{seed}:{group}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64


def split_sequences(
    names: Iterable[str], val_fraction: float = 0.1, *, seed: int = 0, held_out: Collection[str] = ()
) -> tuple[list[str], list[str]]:
    """Split sequence names into train and val (rules in the module docstring).

    Args:
        names: sequence names, in any order.
        val_fraction: expected fraction of groups in val, in [0, 1).
        seed: changes every draw; keep the default to reproduce published splits.
        held_out: names kept out of both lists (rule 0); names not in ``names`` are ignored.

    Returns:
        ``(train, val)``, each sorted. ``train`` is non-empty when a name is not held out; ``val``
        is non-empty when there are two or more groups left and ``val_fraction > 0``.

    Raises:
        ValueError: ``val_fraction`` out of range, or a name is repeated or unfit for a line.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    names = sorted(names)
    for name in names:
        if unfit := unfit_for_a_line(name):
            raise ValueError(f"sequence name {name!r} {unfit}: it cannot be written as one line of a split file")
    repeated = sorted({a for a, b in zip(names, names[1:]) if a == b})
    if repeated:
        raise ValueError(f"sequence names given more than once: {repeated}")
    held_out = set(held_out)
    names = [n for n in names if n not in held_out]

    draws = {group: _draw(group, seed) for group in {split_group(n) for n in names}}
    val_groups = {g for g, u in draws.items() if u < val_fraction}
    if draws and len(val_groups) == len(draws):
        val_groups.discard(max(draws, key=lambda g: (draws[g], g)))
    if val_fraction > 0 and len(draws) >= 2 and not val_groups:
        val_groups.add(min(draws, key=lambda g: (draws[g], g)))

    train = [n for n in names if split_group(n) not in val_groups]
    val = [n for n in names if split_group(n) in val_groups]
    return train, val


def write_split(out_root: str | Path, train: Sequence[str], val: Sequence[str]) -> None:
    """Write ``train.txt`` and ``val.txt`` under ``out_root``: one name a line, each ending in a newline.

    The official loader drops the last character of every line, so the final line needs its
    newline too. An empty list gives an empty file.
    """
    out_root = Path(out_root)
    for file_name, names in (("train.txt", train), ("val.txt", val)):
        write_bytes(out_root / file_name, "".join(f"{n}\n" for n in names).encode("utf-8"))


def read_split(path: str | Path) -> list[str]:
    """The names of a split file, one a line (blank lines skipped)."""
    return [line for line in Path(path).read_text(encoding="utf-8").splitlines() if line]
