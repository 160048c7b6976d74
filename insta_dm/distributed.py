"""One process or many: the rank, the device and DistributedDataParallel under ``torchrun``."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from vis_annotate.errors import UserError

__all__ = ["World", "setup_world", "deterministic_kernels", "distribute", "gather"]


@dataclass(frozen=True)
class World:
    """This process's place among the training processes.

    Attributes:
        rank: 0 .. size - 1 (``RANK`` under torchrun).
        size: the number of processes (``WORLD_SIZE``; 1 without torchrun).
        device: where this process trains.
    """

    rank: int
    size: int
    device: torch.device

    @property
    def main(self) -> bool:
        """The process that writes logs and checkpoints."""
        return self.rank == 0


def setup_world(device: str) -> World:
    """The process's rank and device; starts the process group under torchrun (NCCL on CUDA, gloo
    on the CPU).

    Args:
        device: ``"auto"`` (CUDA when there is one), ``"cpu"``, ``"cuda"``, ``"cuda:N"``; under
            torchrun each process takes the GPU of its ``LOCAL_RANK``.

    Raises:
        ValueError: CUDA asked for and none available.
    """
    size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available (use --device cpu)")
    if size > 1:
        import torch.distributed as dist

        if device.startswith("cuda"):
            device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
            torch.cuda.set_device(device)
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return World(rank, size, torch.device(device))


@contextmanager
def deterministic_kernels(device: torch.device) -> Iterator[None]:
    """Deterministic kernels while training on the CPU; the previous setting is restored after.

    With more than one thread, PyTorch's CPU ``index_put_(accumulate=True)`` (the composition of
    synthesised views, and the backward of every gather by pixel index) adds floats with atomics in
    whatever order the threads reach them, so two runs of the same steps differ in the last bits and
    Adam turns that into weight differences of about 1e-6 within a few steps. The deterministic
    kernel adds in index order: a resumed run then equals an uninterrupted one bit for bit. CUDA runs
    are left as they are (deterministic CUDA kernels cost speed and need ``CUBLAS_WORKSPACE_CONFIG``).
    """
    before = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(before or device.type == "cpu")
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before)


def distribute(model: nn.Module, world: World) -> nn.Module:
    """``model`` itself in one process, else wrapped in DistributedDataParallel."""
    if world.size == 1:
        return model
    from torch.nn.parallel import DistributedDataParallel

    # Obj-PoseNet and p_h get no gradient in a batch without instances (or with --no-instances).
    ids = [world.device.index] if world.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids, find_unused_parameters=True)


def ranks_with(flag: bool, world: World) -> list[int]:
    """The processes for which ``flag`` is true; ``[0]`` or ``[]`` in one process. Collective:
    every process calls it at the same point (so that a stop one of them decides, a NaN loss say,
    stops them all, instead of leaving the others waiting in the next all-reduce)."""
    if world.size == 1:
        return [0] if flag else []
    import torch.distributed as dist

    flags = torch.zeros(world.size, dtype=torch.int32, device=world.device)
    flags[world.rank] = int(flag)
    dist.all_reduce(flags)
    return [rank for rank, value in enumerate(flags.tolist()) if value]


def gather(obj: Any, world: World) -> list[Any]:
    """Every process's ``obj`` (pickled), in rank order; ``[obj]`` in one process."""
    if world.size == 1:
        return [obj]
    import torch.distributed as dist

    gathered: list[Any] = [None] * world.size
    dist.all_gather_object(gathered, obj)
    return gathered
