"""Where and how the torch models run: the device, the numeric precision, inference mode.

Mask R-CNN and RAFT both run through one :class:`Runtime`, so the device and the dtype are decided
in one place:

- device ``auto`` is the first CUDA device when torch sees one, else the CPU; ``cuda`` or
  ``cuda:N`` without such a device is an error, never a silent fall-back to the CPU.
- precision ``fp16`` runs the models under CUDA autocast: convolutions and matrix products in
  float16, the operations torch keeps in float32 (softmax, reductions, RoI alignment's
  accumulation) in float32. The weights stay float32, so one loaded model serves both precisions.
  ``fp16`` is refused on the CPU (autocast there means bfloat16, and float16 kernels are slow).
- precision ``fp32`` is float32 throughout; on CUDA, cuDNN runs float32 convolutions as TF32 by
  default (torch's setting, recorded by :meth:`Runtime.describe`).

torch is imported when a runtime is resolved, not before (``--help`` stays fast).
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

__all__ = ["PRECISIONS", "Runtime", "check_device_name"]

PRECISIONS = ("fp32", "fp16")

_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")


def check_device_name(name: str) -> None:
    """Raise ValueError unless ``name`` is ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (no torch needed)."""
    if not isinstance(name, str) or not _DEVICE.fullmatch(name):
        raise ValueError(f"--device must be auto, cpu, cuda or cuda:N, got {name!r}")


@dataclass(frozen=True)
class Runtime:
    """A torch device and the precision the models run in there.

    Attributes:
        device: where the models and their inputs live.
        precision: ``fp32`` or ``fp16`` (CUDA autocast).
    """

    device: torch.device
    precision: str = "fp32"

    @classmethod
    def resolve(cls, device: str = "auto", precision: str = "fp32") -> Runtime:
        """The runtime a device name and precision ask for, on this machine.

        Raises:
            ValueError: an unknown name or precision, a CUDA device torch does not see, or
                ``fp16`` on the CPU.
        """
        import torch

        check_device_name(device)
        if precision not in PRECISIONS:
            raise ValueError(f"--precision must be one of {PRECISIONS}, got {precision!r}")
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        dev = torch.device(device)
        if dev.type == "cuda":
            count = torch.cuda.device_count() if torch.cuda.is_available() else 0
            if (dev.index or 0) >= count:
                raise ValueError(
                    f"--device {device}: torch sees {count} CUDA device(s) (torch {torch.__version__}, "
                    f"built for CUDA {torch.version.cuda}); use --device cpu or auto"
                )
        if precision == "fp16" and dev.type != "cuda":
            raise ValueError(f"--precision fp16 runs on CUDA only; the models run on {dev} here: use fp32")
        return cls(dev, precision)

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the models' convolutions and matrix products."""
        import torch

        return torch.float16 if self.precision == "fp16" else torch.float32

    @contextlib.contextmanager
    def inference(self) -> Iterator[None]:
        """No autograd, and CUDA autocast to float16 with ``fp16``, while the block runs."""
        import torch

        with torch.inference_mode():
            if self.precision == "fp16":
                with torch.autocast(device_type="cuda", dtype=torch.float16):
                    yield
            else:
                yield

    def images(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        """RGB frames ``[H, W, 3]`` uint8, all of one size -> ``[N, 3, H, W]`` float32 in [0, 1] on the device.

        The frames travel as uint8 (a quarter of the bytes) and are converted on the device.

        Raises:
            ValueError: the frames differ in size or are not ``[H, W, 3]``.
        """
        import torch

        shapes = {f.shape for f in frames}
        if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
            raise ValueError(f"expected frames [H, W, 3] of one size, got shapes {sorted(shapes)}")
        batch = torch.from_numpy(np.stack(frames))
        if self.device.type == "cuda":
            batch = batch.pin_memory().to(self.device, non_blocking=True)
        return batch.permute(0, 3, 1, 2).contiguous().float().div_(255.0)

    def describe(self) -> dict:
        """The device and the dtype (on CUDA also the card's name and whether float32 convolutions
        run as TF32), for the run's records."""
        import torch

        record: dict = {"device": str(self.device), "dtype": str(self.dtype).removeprefix("torch.")}
        if self.device.type == "cuda":
            record["device_name"] = torch.cuda.get_device_name(self.device)
            record["tf32_convolutions"] = bool(torch.backends.cudnn.allow_tf32) and self.precision == "fp32"
        return record
