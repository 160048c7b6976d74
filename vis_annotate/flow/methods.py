"""Optical flow between consecutive frames, and warping of masks by a flow.

Flow fields are ``[H, W, 2]`` float32 arrays in pixels, channel 0 horizontal (u, x) and channel 1
vertical (v, y), as Middlebury ``.flo`` stores them: ``flow[y, x]`` moves pixel ``(x, y)`` of the
first frame to ``(x + u, y + v)`` in the second.

Two methods, behind one small interface (:class:`FlowMethod`):

- ``dis``: OpenCV Dense Inverse Search, CPU, a few ms per frame pair.
- ``raft``: torchvision RAFT (``raft_large`` / ``raft_small``), loaded from a local file or the
  torchvision cache only, on the CPU or a GPU, a batch of frame pairs at a time; torch is
  imported when this method is built, not before.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from vis_annotate.flow.config import RAFT_ITERS
from vis_annotate.masks import BoxedMask
from vis_annotate.models.inference import Runtime
from vis_annotate.models.weights import file_record, load_weights, weights_path

__all__ = [
    "FlowMethod",
    "DISFlow",
    "RaftFlow",
    "DIS_PRESETS",
    "build_flow",
    "warp_backward",
    "flow_targets",
    "sample_at",
    "warp_masks",
]

#: The version of this stage's code, part of every sequence's digest: bump it by hand when a change
#: makes the stage's output differ, so that sequences made before are annotated again on resume.
CODE_VERSION = 1

DIS_PRESETS: dict[str, int] = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}

# OpenCV 5.1's DIS kills the process (SIGSEGV) on frames of 8 to 15 rows and 40 or 64 columns, and
# raises cv2.error on frames of under 8 rows or columns and on wide ones (832 columns) of under 32
# rows (ultrafast, fast) or 16 (medium); probed per preset and size in child processes. From 32 rows
# and 32 columns on, every preset works (tried up to 4096 either way).
_DIS_MIN_SIDE = 32


class FlowMethod(Protocol):
    """Computes flow between two RGB frames ``[H, W, 3]`` uint8."""

    name: str

    def __call__(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        """Flow from ``first`` to ``second``, ``[H, W, 2]`` float32 pixels."""
        ...

    def pair(self, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward (first -> second) and backward (second -> first) flow."""
        ...

    def pairs(self, firsts: list[np.ndarray], seconds: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`pair` of each ``(firsts[i], seconds[i])``, as a batch (the same flows as one at a time)."""
        ...


class DISFlow:
    """OpenCV DIS optical flow on grey images.

    :meth:`pair` computes the backward flow on a thread of its own (with a second DIS instance)
    while the forward flow is computed on the caller's: OpenCV releases the GIL, so on two cores
    a pair takes about the time of one flow. Two DIS instances on one OpenCV thread each use less
    CPU than one instance on OpenCV's thread pool for the same pair (``docs/BENCHMARKS.md``,
    2026-12-24); the flows are the same either way.

    Frames of under 32 rows or columns, which DIS crashes on, are padded to 32 by repeating their
    last row and column, and the flow is cropped back to the frame.

    Args:
        preset: ``ultrafast``, ``fast`` or ``medium``.
    """

    def __init__(self, preset: str = "medium") -> None:
        if preset not in DIS_PRESETS:
            raise ValueError(f"unknown DIS preset {preset!r}: expected one of {sorted(DIS_PRESETS)}")
        self.name = f"dis-{preset}"
        self.preset = preset
        self._dis = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])
        # The second instance, its thread and the process they were made in: made on the first pair.
        self._backward: tuple[cv2.DISOpticalFlow, ThreadPoolExecutor, int] | None = None

    def __getstate__(self) -> dict:
        # cv2 objects and threads cannot be pickled; rebuild in worker processes.
        return {"preset": self.preset}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["preset"])

    def __call__(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        return _dis_calc(self._dis, _grey(first), _grey(second))

    def pair(self, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward and backward flow, computed at once on two threads (the caller's and this
        instance's backward thread)."""
        g1, g2 = _grey(first), _grey(second)
        dis_back, pool = self._backward_stage()
        backward = pool.submit(_dis_calc, dis_back, g2, g1)
        try:
            forward = _dis_calc(self._dis, g1, g2)
        finally:
            flow_back = backward.result()  # waited for even when the forward flow failed
        return forward, flow_back

    def pairs(self, firsts: list[np.ndarray], seconds: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        return [self.pair(a, b) for a, b in zip(firsts, seconds)]

    def _backward_stage(self) -> tuple[cv2.DISOpticalFlow, ThreadPoolExecutor]:
        """The second DIS instance and the thread that runs it, made on first use and again in a
        forked child (which inherits the executor but not its thread: a submit would wait forever)."""
        if self._backward is None or self._backward[2] != os.getpid():
            pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vis-annotate-dis-backward")
            self._backward = (cv2.DISOpticalFlow_create(DIS_PRESETS[self.preset]), pool, os.getpid())
        return self._backward[:2]


def _dis_calc(dis: cv2.DISOpticalFlow, g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """Flow from grey ``g1`` to ``g2`` by ``dis``, ``[H, W, 2]`` float32 (small frames padded, see
    :class:`DISFlow`)."""
    h, w = g1.shape
    # Padded below and to the right, so that pixel (x, y) stays where it is.
    pad = (0, max(_DIS_MIN_SIDE - h, 0), 0, max(_DIS_MIN_SIDE - w, 0))
    if any(pad):
        g1, g2 = (cv2.copyMakeBorder(g, *pad, cv2.BORDER_REPLICATE) for g in (g1, g2))
    return np.ascontiguousarray(dis.calc(g1, g2, None)[:h, :w], dtype=np.float32)


def _grey(rgb: np.ndarray) -> np.ndarray:
    if rgb.ndim == 2:
        return rgb
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


_RAFT_MIN_SIDE = 128  # 8 px a feature, and 16 features a side for the 4-level correlation pyramid


class RaftFlow:
    """torchvision RAFT, run on a local checkpoint (no download at run time), a batch of frame
    pairs at a time.

    Frames are padded (replicating the last row and column) to sides divisible by 8 and at least
    128 px, as RAFT needs (its correlation pyramid halves a 1/8 feature map three times), and the
    flows cropped back to the frames' size.

    Args:
        weights: a ``state_dict`` file, or None for the file of the torchvision weights
            ``weights_name`` in the torch hub cache (see :mod:`vis_annotate.models.weights`).
        model: ``raft_large`` or ``raft_small``.
        weights_name: the torchvision enum value when ``weights`` is None, e.g. ``C_T_SKHT_K_V2``.
        iters: number of recurrent refinements (torchvision's default is 12).
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (see :class:`~vis_annotate.models.inference.Runtime`).
        precision: ``fp32``, or ``fp16`` (CUDA autocast).

    Raises:
        FileNotFoundError: the weights file is missing.
        ValueError: an unknown model or weights name, the file is not this model's weights, or the
            device or precision is not available.
    """

    def __init__(
        self,
        weights: str | Path | None = None,
        *,
        model: str = "raft_large",
        weights_name: str | None = None,
        iters: int = RAFT_ITERS,
        device: str = "auto",
        precision: str = "fp32",
    ) -> None:
        from torchvision.models import optical_flow

        if model not in ("raft_large", "raft_small"):
            raise ValueError(f"unknown RAFT model {model!r}: expected raft_large or raft_small")
        self.runtime = Runtime.resolve(device, precision)
        builder = getattr(optical_flow, model)
        entry = None
        if weights is None:  # the torchvision weights whose cached file to load
            enum = optical_flow.Raft_Large_Weights if model == "raft_large" else optical_flow.Raft_Small_Weights
            try:
                entry = enum[weights_name] if weights_name else enum.DEFAULT
            except KeyError:
                raise ValueError(
                    f"unknown {model} weights {weights_name!r}: expected one of {[e.name for e in enum]}"
                ) from None
        self.weights = weights_path(weights, entry, what="RAFT", option="--raft-weights")
        self._cached = weights is None
        other = "raft_small" if model == "raft_large" else "raft_large"
        others = {f"RAFT {other}: pass --raft-model {other}": functools.partial(getattr(optical_flow, other), weights=None)}
        net = load_weights(builder(weights=None), self.weights, what=f"RAFT {model}", others=others)
        self.net = net.eval().to(self.runtime.device)
        self.model = model
        self.iters = iters
        self.name = f"raft-{model.split('_')[1]}"

    def __call__(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        return self._run([first], [second])[0]

    def pair(self, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.pairs([first], [second])[0]

    def pairs(self, firsts: list[np.ndarray], seconds: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Forward and backward flow of each pair, all ``2 N`` flows in one forward pass."""
        n = len(firsts)
        if n == 0:
            return []
        flows = self._run([*firsts, *seconds], [*seconds, *firsts])
        return list(zip(flows[:n], flows[n:]))

    def _run(self, a: list[np.ndarray], b: list[np.ndarray]) -> np.ndarray:
        """Flows from frames ``a[i]`` to ``b[i]`` ``[H, W, 3]`` uint8 -> ``[N, H, W, 2]`` float32."""
        import torch

        images = self.runtime.images([*a, *b])
        h, w = images.shape[-2:]
        padded_h, padded_w = (max(-(-side // 8) * 8, _RAFT_MIN_SIDE) for side in (h, w))
        images = torch.nn.functional.pad(images * 2.0 - 1.0, (0, padded_w - w, 0, padded_h - h), mode="replicate")
        with self.runtime.inference():
            flows = self.net(images[: len(a)], images[len(a) :], num_flow_updates=self.iters)
        return flows[-1][:, :, :h, :w].permute(0, 2, 3, 1).float().cpu().numpy()

    def describe(self) -> dict:
        """What produces the flows: model, weights file and hash, iterations, device, dtype."""
        return {
            "method": "raft",
            "model": self.model,
            "weights": file_record(self.weights, cached=self._cached),
            "iterations": self.iters,
            **self.runtime.describe(),
        }


def build_flow(name: str, **options) -> FlowMethod:
    """Flow method by name: ``dis`` (option ``preset``) or ``raft`` (options of :class:`RaftFlow`)."""
    if name == "dis":
        return DISFlow(options.get("preset", "medium"))
    if name == "raft":
        return RaftFlow(**options)
    raise ValueError(f"unknown flow method {name!r}: expected 'dis' or 'raft'")


@lru_cache(maxsize=8)
def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates ``x, y`` of an ``h x w`` image, ``[H, W]`` float32 each."""
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    xs.flags.writeable = ys.flags.writeable = False
    return xs, ys


def warp_backward(image: np.ndarray, flow: np.ndarray, *, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Sample ``image`` at ``x + flow(x)``: the image of the flow's second frame seen in its first.

    Args:
        image: ``[H, W]`` or ``[H, W, C]`` (float32 or uint8), lives in the second frame.
        flow: ``[H, W, 2]`` flow from the first frame to the second.

    Returns:
        Same shape as ``image``; pixels that sample outside the image are 0.
    """
    return sample_at(image, *flow_targets(flow), interpolation=interpolation)


def sample_at(
    image: np.ndarray, xs: np.ndarray, ys: np.ndarray, *, interpolation: int = cv2.INTER_LINEAR
) -> np.ndarray:
    """Sample ``image`` at positions ``(xs, ys)`` (``[H, W]`` float32 each, e.g. :func:`flow_targets`);
    positions outside the image give 0. :func:`warp_backward` is this at the flow's targets."""
    return cv2.remap(image, xs, ys, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def flow_targets(flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the flow moves each pixel: ``x + u`` and ``y + v``, ``[H, W]`` float32 each (the
    positions :func:`warp_backward` samples at).

    Args:
        flow: ``[H, W, 2]`` flow.
    """
    xs, ys = _grid(*flow.shape[:2])
    return xs + flow[..., 0], ys + flow[..., 1]


def warp_masks(masks: Sequence[BoxedMask], flow_back: np.ndarray) -> list[BoxedMask]:
    """Move masks of frame t into frame t+1 by backward warping.

    Args:
        masks: ``N`` masks in frame t.
        flow_back: ``[H, W, 2]`` flow from frame t+1 to frame t.

    Returns:
        ``N`` masks in frame t+1, binarised at 0.5 after bilinear sampling (as the paper rounds
        after each warp).
    """
    if not masks:
        return []
    h, w = flow_back.shape[:2]
    xs, ys = _grid(h, w)
    # A pixel of frame t+1 can only sample a mask pixel within the largest flow of its box.
    reach = int(np.ceil(np.abs(flow_back).max())) + 2
    out = []
    for m in masks:
        if m.box is None:
            out.append(m)
            continue
        y0, y1, x0, x1 = m.box
        wy, wx = max(y0 - reach, 0), max(x0 - reach, 0)
        win = (slice(wy, min(y1 + reach, h)), slice(wx, min(x1 + reach, w)))
        # Sample the crop itself: coordinates relative to its corner (exact in float32).
        mx = xs[win] + flow_back[win][..., 0] - x0
        my = ys[win] + flow_back[win][..., 1] - y0
        warped = cv2.remap(
            m.crop.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        out.append(BoxedMask.from_window(warped > 0.5, wy, wx, (h, w)))
    return out
