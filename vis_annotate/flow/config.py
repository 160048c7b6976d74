"""Every setting of the flow stage, in one place (as :mod:`vis_annotate.track.config` for the tracker).

:class:`FlowConfig` names each setting, gives its default and its help text, and says which
settings decide the flows of each method (:attr:`FlowConfig.METHOD_FIELDS`): the run's flow digest
and the stage builder's cache key both read it. :class:`~vis_annotate.config.RunConfig` takes these
fields as its own (flat, as ``run.json`` and the digests store them), and ``vis-annotate run``
offers each one marked ``cli``. This module imports nothing heavy, so ``--help`` stays fast.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

__all__ = ["FlowConfig", "RAFT_ITERS", "flow_fields", "stage_setting"]

RAFT_ITERS = 12
"""RAFT's recurrent refinements (torchvision's default, the KITTI-fine-tuned model's)."""


def stage_setting(
    default: Any, help: str, *, choices: tuple[str, ...] = (), path: bool = False, cli: bool = True, each: bool = False
) -> Any:
    """A setting of a stage (the flow's here, the segmenter's in :mod:`vis_annotate.models.config`):
    its default, help text, the values it may take, whether it names a file, whether the command line
    offers it, and whether each preset sets its own (``each``: the default tells little)."""
    metadata = {"help": help, "choices": choices, "path": path, "cli": cli, "each_preset": each}
    return field(default=default, metadata=metadata)


@dataclass(frozen=True, kw_only=True)
class FlowConfig:
    """Settings of the flow stage (:func:`vis_annotate.flow.methods.build_flow`), checked when made.

    Attributes:
        flow: the method, ``dis`` (OpenCV DIS, CPU) or ``raft`` (torchvision RAFT).
        dis_preset: DIS speed/quality.
        raft_model: ``raft_large`` or ``raft_small``.
        raft_weights: a RAFT ``state_dict`` file; None: ``raft_weights_name`` in the torch hub cache.
        raft_weights_name: the torchvision weights entry of the cached file (a preset sets it).
        raft_iters: RAFT's recurrent refinements.
    """

    flow: str = stage_setting("dis", "optical flow", choices=("dis", "raft"), each=True)
    dis_preset: str = stage_setting("medium", "DIS speed/quality", choices=("ultrafast", "fast", "medium"))
    raft_model: str = stage_setting("raft_large", "RAFT model", choices=("raft_large", "raft_small"))
    raft_weights: str | None = stage_setting(None, "RAFT state_dict file", path=True)
    raft_weights_name: str | None = stage_setting(None, "torchvision weights entry of the cached RAFT file", cli=False)
    raft_iters: int = stage_setting(RAFT_ITERS, "RAFT refinement iterations")

    #: The settings that decide the flows of each method (besides the method and the frames).
    METHOD_FIELDS: ClassVar[dict[str, tuple[str, ...]]] = {
        "dis": ("dis_preset",),
        "raft": ("raft_model", "raft_weights", "raft_weights_name", "raft_iters"),
    }

    def __post_init__(self) -> None:
        for f in flow_fields():
            value = getattr(self, f.name)
            if f.metadata["choices"] and value not in f.metadata["choices"]:
                raise ValueError(f"--{f.name.replace('_', '-')} must be one of {f.metadata['choices']}, got {value!r}")
        if not (isinstance(self.raft_iters, int) and self.raft_iters >= 1):
            raise ValueError(f"--raft-iters must be at least 1, got {self.raft_iters}")


def flow_fields() -> list[dataclasses.Field]:
    """The fields of :class:`FlowConfig`."""
    return list(dataclasses.fields(FlowConfig))
