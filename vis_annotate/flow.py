"""Optical flow between consecutive frames, and warping of masks by a flow.

Flow fields are ``[H, W, 2]`` float32 arrays in pixels, channel 0 horizontal (u, x) and channel 1
vertical (v, y), as Middlebury ``.flo`` stores them: ``flow[y, x]`` moves pixel ``(x, y)`` of the
first frame to ``(x + u, y + v)`` in the second.

Two methods, behind one small interface (:class:`FlowMethod`):

- ``dis``: OpenCV Dense Inverse Search, CPU, a few ms per frame pair.
- ``raft``: torchvision RAFT (``raft_large`` / ``raft_small``), loaded from a local file or the
  torchvision cache only; torch is imported when this method is built, not before.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

__all__ = [
    "FlowMethod",
    "DISFlow",
    "RaftFlow",
    "DIS_PRESETS",
    "build_flow",
    "warp_backward",
    "warp_masks",
]

DIS_PRESETS: dict[str, int] = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


class FlowMethod(Protocol):
    """Computes flow between two RGB frames ``[H, W, 3]`` uint8."""

    name: str

    def __call__(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        """Flow from ``first`` to ``second``, ``[H, W, 2]`` float32 pixels."""
        ...

    def pair(self, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward (first -> second) and backward (second -> first) flow."""
        ...


class DISFlow:
    """OpenCV DIS optical flow on grey images.

    Args:
        preset: ``ultrafast``, ``fast`` or ``medium``.
    """

    def __init__(self, preset: str = "medium") -> None:
        if preset not in DIS_PRESETS:
            raise ValueError(f"unknown DIS preset {preset!r}: expected one of {sorted(DIS_PRESETS)}")
        self.name = f"dis-{preset}"
        self.preset = preset
        self._dis = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])

    def __getstate__(self) -> dict:
        # cv2 objects cannot be pickled; rebuild in worker processes.
        return {"preset": self.preset}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["preset"])

    def __call__(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        return self._calc(_grey(first), _grey(second))

    def pair(self, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g1, g2 = _grey(first), _grey(second)
        return self._calc(g1, g2), self._calc(g2, g1)

    def _calc(self, g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
        return self._dis.calc(g1, g2, None).astype(np.float32, copy=False)


def _grey(rgb: np.ndarray) -> np.ndarray:
    if rgb.ndim == 2:
        return rgb
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


class RaftFlow:
    """torchvision RAFT, run on a local checkpoint (no download at run time).

    Args:
        weights: path to a ``state_dict`` file (``torch.save(model.state_dict())``), or None to use
            the torchvision weights enum ``weights_name`` from the torch hub cache
            (``$TORCH_HOME/hub/checkpoints/<file>``), which must already be there.
        model: ``raft_large`` or ``raft_small``.
        weights_name: the torchvision enum value when ``weights`` is None, e.g. ``C_T_SKHT_K_V2``.
        iters: number of recurrent refinements (torchvision's default is 12).
        device: torch device string; default CUDA when available.
    """

    def __init__(
        self,
        weights: str | Path | None = None,
        *,
        model: str = "raft_large",
        weights_name: str | None = None,
        iters: int = 12,
        device: str | None = None,
    ) -> None:
        import torch
        from torchvision.models import optical_flow

        if model not in ("raft_large", "raft_small"):
            raise ValueError(f"unknown RAFT model {model!r}: expected raft_large or raft_small")
        builder = getattr(optical_flow, model)
        if weights is not None:
            path = Path(weights)
            if not path.is_file():
                raise FileNotFoundError(f"RAFT weights file {path} does not exist")
            net = builder(weights=None)
            state = torch.load(path, map_location="cpu", weights_only=True)
            net.load_state_dict(state)
        else:
            enum = optical_flow.Raft_Large_Weights if model == "raft_large" else optical_flow.Raft_Small_Weights
            entry = enum[weights_name] if weights_name else enum.DEFAULT
            cached = Path(torch.hub.get_dir()) / "checkpoints" / Path(entry.url).name
            if not cached.is_file():
                raise FileNotFoundError(
                    f"RAFT weights {entry} are not in the torch hub cache: put {Path(entry.url).name} in "
                    f"{cached.parent} (or pass --raft-weights FILE); weights are never downloaded"
                )
            net = builder(weights=entry)
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.net = net.eval().to(self.device)
        self.iters = iters
        self.name = f"raft-{model.split('_')[1]}"
        self._torch = torch

    def __call__(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        return self._run(first[None], second[None])[0]

    def pair(self, first: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fwd, bwd = self._run(np.stack([first, second]), np.stack([second, first]))
        return fwd, bwd

    def _run(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Flows of batches ``[N, H, W, 3]`` uint8 -> ``[N, H, W, 2]`` float32."""
        torch = self._torch
        h, w = a.shape[1:3]
        # RAFT needs sides divisible by 8: pad by replication, crop the flow back.
        ph, pw = (-h) % 8, (-w) % 8

        def prep(x: np.ndarray) -> torch.Tensor:
            t = torch.from_numpy(x).to(self.device).permute(0, 3, 1, 2).float() / 127.5 - 1.0
            return torch.nn.functional.pad(t, (0, pw, 0, ph), mode="replicate")

        with torch.inference_mode():
            flows = self.net(prep(a), prep(b), num_flow_updates=self.iters)
        return flows[-1][:, :, :h, :w].permute(0, 2, 3, 1).cpu().numpy().astype(np.float32)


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
    xs, ys = _grid(*flow.shape[:2])
    return cv2.remap(
        image, xs + flow[..., 0], ys + flow[..., 1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )


def warp_masks(masks: np.ndarray, flow_back: np.ndarray) -> np.ndarray:
    """Move masks of frame t into frame t+1 by backward warping.

    Args:
        masks: ``[N, H, W]`` bool masks in frame t.
        flow_back: ``[H, W, 2]`` flow from frame t+1 to frame t.

    Returns:
        ``[N, H, W]`` bool masks in frame t+1, binarised at 0.5 after bilinear sampling (as the
        paper rounds after each warp).
    """
    out = np.zeros_like(masks, dtype=bool)
    if len(masks) == 0:
        return out
    h, w = flow_back.shape[:2]
    xs, ys = _grid(h, w)
    mx, my = xs + flow_back[..., 0], ys + flow_back[..., 1]
    # A pixel of frame t+1 can only sample a mask pixel within the largest flow of its box.
    reach = int(np.ceil(np.abs(flow_back).max())) + 2
    for i, m in enumerate(masks):
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        if not len(rows):
            continue
        y0, y1 = max(rows[0] - reach, 0), min(rows[-1] + 1 + reach, h)
        x0, x1 = max(cols[0] - reach, 0), min(cols[-1] + 1 + reach, w)
        win = (slice(y0, y1), slice(x0, x1))
        warped = cv2.remap(
            m.astype(np.float32), mx[win], my[win], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        out[i][win] = warped > 0.5
    return out
