"""What a training run writes as it goes: ``metrics.jsonl``, TensorBoard (when installed) and sample images."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import cv2
import torch

from insta_dm.visualize import sample_panels
from vis_annotate.errors import UserError
from vis_annotate.writers.atomic import output_errors

__all__ = ["RunLog"]

log = logging.getLogger(__name__)


class RunLog:
    """``RUN/metrics.jsonl`` (one JSON object per logged step), ``RUN/tensorboard/`` and
    ``RUN/samples/step_*.png``. Only the main process writes (``enabled``).

    Args:
        run: the run folder.
        enabled: False in the other processes under torchrun.
        resume_step: the step a resumed run continues from: rows past it are dropped (the run is
            about to compute them again), and TensorBoard purges its events past it.

    Raises:
        UserError: a row of metrics.jsonl before its last is not JSON (names the file and line);
            a torn last row (a kill or a full disk during its append) is dropped with a warning.
        OutputError: the run folder cannot be written (no space left, read-only).
    """

    def __init__(self, run: Path, enabled: bool, resume_step: int) -> None:
        self.run, self.enabled = run, enabled
        self.metrics = run / "metrics.jsonl"
        self.tensorboard = None
        if not enabled:
            return
        with output_errors(run):
            run.mkdir(parents=True, exist_ok=True)
            if self.metrics.is_file():
                kept = [r for step, r in _read_rows(self.metrics) if step <= resume_step]
                self.metrics.write_text("".join(f"{r}\n" for r in kept))
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            log.info("tensorboard is not installed: scalars go to metrics.jsonl only")
        else:
            self.tensorboard = SummaryWriter(str(run / "tensorboard"), purge_step=resume_step + 1)

    def has_row(self, step: int, split: str) -> bool:
        """Whether metrics.jsonl holds a row of ``split`` (``"val"``; ``"train"``: rows without one) at ``step``."""
        if not (self.enabled and self.metrics.is_file()):
            return False
        rows = (json.loads(row) for logged, row in _read_rows(self.metrics) if logged == step)
        return any(row.get("split", "train") == split for row in rows)

    def scalars(self, row: dict[str, Any]) -> None:
        """Append ``row`` (``step`` and numbers; ``"split": "val"`` for validation) to metrics.jsonl."""
        if not self.enabled:
            return
        with output_errors(self.run), self.metrics.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if self.tensorboard is not None:
            prefix = "val" if row.get("split") == "val" else "train"
            for key, value in row.items():
                if isinstance(value, float) and key != "epoch":
                    self.tensorboard.add_scalar(f"{prefix}/{key}", value, row["step"])

    def images(self, step: int, batch: dict, visuals: dict[str, torch.Tensor]) -> Path | None:
        """Write ``RUN/samples/step_*.png`` (:func:`~insta_dm.visualize.sample_panels`); returns its path."""
        if not self.enabled:
            return None
        panels = sample_panels(batch["tgt"].detach().cpu(), {k: v.cpu() for k, v in visuals.items()})
        path = self.run / "samples" / f"step_{step:08d}.png"
        with output_errors(path.parent):
            path.parent.mkdir(parents=True, exist_ok=True)
            ok, png = cv2.imencode(".png", cv2.cvtColor(panels, cv2.COLOR_RGB2BGR))
            path.write_bytes(png.tobytes())
        if self.tensorboard is not None:
            self.tensorboard.add_image("samples", panels, step, dataformats="HWC")
        return path

    def close(self) -> None:
        if self.tensorboard is not None:
            self.tensorboard.close()


def _read_rows(path: Path) -> list[tuple[int, str]]:
    """``(step, row)`` of each row of a metrics.jsonl; a torn last row is dropped with a warning.

    Raises:
        UserError: a row before the last is not a JSON object.
    """
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    numbered = [(n, line) for n, line in enumerate(lines, 1) if line.strip()]
    rows = []
    for k, (n, line) in enumerate(numbered):
        try:
            row = json.loads(line)
            if not isinstance(row, dict):
                raise ValueError("not an object")
        except ValueError:
            if k == len(numbered) - 1:
                log.warning("%s line %d: a torn last row (its append was cut short), dropped", path, n)
                break
            raise UserError(
                f"{path} line {n}: not a JSON row, and rows follow it (a damaged file: repair or remove that line)"
            ) from None
        rows.append((int(row.get("step", 0)), line))
    return rows
