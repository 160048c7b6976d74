"""The official Insta-DM loader's reading rules (``datasets/sequence_folders.py``), restated in
numpy from the description in ``shared/spec/official-code.md`` section 1: what a dataset we write
must satisfy for that loader to read it unchanged."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def read_flo(path: Path) -> np.ndarray:
    """Middlebury .flo reader written from the format description, as ``[2, H, W]`` (the loader's layout)."""
    with open(path, "rb") as f:
        assert np.fromfile(f, "<f4", 1)[0] == 202021.25, f"{path}: bad tag"
        w, h = np.fromfile(f, "<i4", 2)
        data = np.fromfile(f, "<f4", 2 * w * h)
    assert data.size == 2 * w * h, f"{path}: truncated"
    return data.reshape(h, w, 2).transpose(2, 0, 1)


def load_scene_like_official(root: Path, split_file: str) -> list[dict]:
    """What ``SequenceFolder.crawl_folders`` + ``__getitem__`` (Insta-DM) read, in numpy."""
    scenes = []
    with open(root / split_file) as f:
        names = [line[:-1] for line in f]
    for name in names:
        image = root / "image" / name
        K = np.genfromtxt(image / "cam.txt").astype(np.float32).reshape((3, 3))
        imgs = sorted(image.glob("*.jpg"))
        flof = sorted((root / "flow_f" / name).glob("*.flo"))
        flob = sorted((root / "flow_b" / name).glob("*.flo"))
        segm = sorted((root / "segmentation" / name).glob("*.npy"))
        segs = []
        for path in segm:
            seg = np.load(path).astype(np.float32)
            order = np.concatenate([[0], np.argsort(-seg.sum(axis=(1, 2)), kind="stable")[:-1]])
            segs.append(seg[order])
        scenes.append(
            {
                "name": name,
                "K": K,
                "images": [cv2.imread(str(p)).astype(np.float32) for p in imgs],
                "flow_f": [read_flo(p) for p in flof],
                "flow_b": [read_flo(p) for p in flob],
                "segs": segs,
            }
        )
    return scenes


def associate_like_official(seg0: np.ndarray, seg1: np.ndarray, flow_f: np.ndarray, flow_b: np.ndarray) -> int:
    """How many instances the loader links between two frames: masks warped across the pair by
    the flows, IoU on non-occluded pixels, mutual best with both IoUs above 0.5.

    Args:
        seg0, seg1: ``[1+N, H, W]`` stacks as :func:`load_scene_like_official` returns them.
        flow_f, flow_b: ``[2, H, W]`` flows 0 -> 1 and 1 -> 0.
    """

    def warp(x: np.ndarray, flow: np.ndarray) -> np.ndarray:  # sample x at p + flow(p)
        h, w = flow.shape[1:]
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        return np.stack([cv2.remap(c, gx + flow[0], gy + flow[1], cv2.INTER_LINEAR) for c in x])

    def noc(f: np.ndarray, b: np.ndarray) -> np.ndarray:
        diff = np.linalg.norm(f + warp(b, f), axis=0)
        return diff < np.maximum(0.05 * np.linalg.norm(f, axis=0), 3.0)

    def best(src: np.ndarray, tgt: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b = src[1:] * valid, tgt * valid
        inter = np.minimum(1, a[:, None] * b[None]).sum((2, 3))
        union = np.minimum(1, a[:, None] + b[None]).sum((2, 3))
        iou = np.where(union > 0, inter / np.maximum(union, 1e-9), 0)
        iou[:, 0] = 0
        return iou.max(1), iou.argmax(1)

    iou01, ch01 = best(warp(seg0, flow_b), seg1, noc(flow_b, flow_f))  # frame 0 masks seen in frame 1
    iou10, ch10 = best(warp(seg1, flow_f), seg0, noc(flow_f, flow_b))
    return sum(
        1 for i, j in enumerate(ch01, 1) if j > 0 and ch10[j - 1] == i and iou01[i - 1] > 0.5 and iou10[j - 1] > 0.5
    )
