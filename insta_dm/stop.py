"""Stopping a training run cleanly on SIGINT (Ctrl-C) and SIGTERM (``kill``, a SLURM pre-emption).

While :class:`StopSignals` is active, either signal only asks the run to stop: the step under way
finishes, a checkpoint of it is written and the run ends with :class:`TrainingInterrupted`, so
``--resume`` continues exactly where it stopped. A second signal while that happens stops at once
(the checkpoint being written is then lost, the previous one intact: files are written atomically).
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from types import FrameType

import torch

__all__ = ["StopSignals", "TrainingInterrupted"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class TrainingInterrupted(KeyboardInterrupt):
    """The run stopped on a signal after step ``step``; ``checkpoint`` holds that step.

    ``str(error)`` is one line for the user; ``exit_code`` is the shell's ``128 + signal``.
    """

    def __init__(self, signum: int, step: int, checkpoint: Path | None) -> None:
        name = signal.Signals(signum).name
        kept = f"checkpoint {checkpoint} holds it, --resume continues from there" if checkpoint else "nothing to keep"
        super().__init__(f"{name}: training stopped after step {step}; {kept}")
        self.signum, self.step, self.checkpoint = signum, step, checkpoint
        self.exit_code = 128 + signum


class StopSignals:
    """A context in which SIGINT and SIGTERM set :attr:`signum` instead of stopping the process.

    Outside the main thread (signals cannot be caught there) it does nothing and never asks to stop.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:  # the second signal: stop now
            self._restore()
            raise KeyboardInterrupt
        self.signum = signum

    def _restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in _SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        self._restore()

    def requested(self, world) -> int | None:
        """The signal that asked to stop, agreed by every process under torchrun (the largest
        signal number any process received), else None. Collective: every process calls it after
        every step."""
        if world.size == 1:
            return self.signum
        import torch.distributed as dist

        flag = torch.tensor([self.signum or 0], device=world.device)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return int(flag.item()) or None
