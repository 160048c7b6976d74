"""vis-annotate runs over a ``vis-annotate synth`` folder: its frames as a folder dataset and its
imported detections."""

from __future__ import annotations

from pathlib import Path

from vis_annotate.config import RunConfig, resolve_config


def synth_config(synth: Path, out: Path, **options) -> RunConfig:
    """The run configuration (library API) of ``synth`` into ``out``."""
    return resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"), **options)


def synth_run_args(synth: Path, out: Path) -> list[str]:
    """The same run as ``vis-annotate`` arguments (the CLI)."""
    return [
        "run",
        "--input",
        str(synth / "input"),
        "--output",
        str(out),
        "--detections",
        str(synth / "detections.json"),
    ]


def dataset_files(out: Path) -> dict[str, bytes]:
    """Every file of a dataset that its inputs and configuration decide, by path under ``out``: not
    the records of times and hosts (``manifest.json`` and ``done.json`` anywhere, ``.state/run*``)."""
    return {
        path.relative_to(out).as_posix(): path.read_bytes()
        for path in sorted(out.rglob("*"))
        if path.is_file() and path.name not in ("manifest.json", "done.json") and not path.name.startswith("run")
    }
