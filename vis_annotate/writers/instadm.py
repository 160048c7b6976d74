"""The Insta-DM files of a sequence: frames, intrinsics, instance masks and optical flow.

Layout (``DESIGN.md``, the on-disk contract)::

    image/<seq>/<frame>.jpg         write_image
    image/<seq>/cam.txt             write_cam
    segmentation/<seq>/<frame>.npy  write_segmentation
    flow_f/<seq>/<frame>.flo        write_flow (frame -> next frame)
    flow_b/<seq>/<frame>.flo        write_flow (next frame -> frame)

The official loader (``SeokjuLee/Insta-DM``, ``datasets/sequence_folders.py``) reads these files
by sorted name only, loads ``cam.txt`` with ``np.genfromtxt(...).reshape(3, 3)``, and sorts the
``.npy`` channels by area keeping channel 0 first, which is right only when channel 0 is the
empty (smallest) channel: hence the empty channel 0 here.

Every writer creates the parent folders and writes atomically (:mod:`vis_annotate.writers.atomic`),
so a killed job never leaves a truncated file under the final name.
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np

from vis_annotate.instances import TrackedInstances
from vis_annotate.writers.atomic import write_bytes

__all__ = [
    "write_image",
    "write_cam",
    "segmentation_stack",
    "write_segmentation",
    "write_flow",
    "read_flow",
]


def write_image(path: str | Path, rgb: np.ndarray, quality: int = 95) -> None:
    """Write an RGB frame as JPEG.

    Args:
        path: the ``.jpg`` file.
        rgb: ``[H, W, 3]`` uint8, RGB channel order.
        quality: JPEG quality, 0..100.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"{path}: expected an [H, W, 3] uint8 RGB image, got {rgb.dtype} {rgb.shape}")
    if not 0 <= quality <= 100:
        raise ValueError(f"JPEG quality must be in 0..100, got {quality}")
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)  # the channel swap as OpenCV's copy, not numpy's strided one
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode the image as JPEG")
    write_bytes(path, buf)


def write_cam(path: str | Path, K: np.ndarray) -> None:
    """Write the intrinsics as ``cam.txt``: three rows of three numbers.

    Numbers are written in the shortest form that reads back to the same float64, so
    ``np.genfromtxt(path).reshape(3, 3)`` returns ``K`` exactly.

    Args:
        path: the ``cam.txt`` file.
        K: ``[3, 3]`` intrinsics of the stored frames.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ValueError(f"{path}: expected a finite [3, 3] intrinsics matrix, got shape {K.shape}")
    text = "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in K)
    write_bytes(path, text.encode("ascii"))


def segmentation_stack(instances: TrackedInstances) -> np.ndarray:
    """The Insta-DM instance stack of one frame.

    Channel 0 is all zeros; channels 1..N are the non-empty instance masks ordered by area in
    this frame, largest first (equal areas: smaller track id first). Empty masks are left out:
    an empty instance channel would tie with channel 0 in the loader's area sort.

    Args:
        instances: the tracked instances of the frame, masks ``[M, H, W]``.

    Returns:
        ``[1 + N, H, W]`` uint8 with values in {0, 1}, ``N <= M``.
    """
    boxed = instances.boxed()
    areas = np.array([m.area for m in boxed], dtype=np.int64)
    # lexsort: last key is primary -> area descending, then track id ascending.
    order = np.lexsort((instances.track_ids, -areas))
    order = order[areas[order] > 0]
    _, h, w = instances.masks.shape
    stack = np.zeros((1 + len(order), h, w), dtype=np.uint8)
    for channel, i in enumerate(order, 1):
        y0, y1, x0, x1 = boxed[i].box
        stack[channel, y0:y1, x0:x1] = boxed[i].crop
    return stack


def write_segmentation(path: str | Path, instances: TrackedInstances) -> None:
    """Write one frame's instance stack (see :func:`segmentation_stack`) as ``.npy``.

    Args:
        path: the ``.npy`` file.
        instances: the tracked instances of the frame, masks ``[M, H, W]``.
    """
    stack = segmentation_stack(instances)
    # The header through memory and the array as it lies (not np.save: numpy's own file writes
    # report a full disk without its errno, and np.save into memory copies the stack twice).
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, np.lib.format.header_data_from_array_1_0(stack))
    write_bytes(path, header.getvalue(), stack)


_FLO_MAGIC = 202021.25  # "PIEH" read as a little-endian float32


def write_flow(path: str | Path, flow: np.ndarray) -> None:
    """Write optical flow as a Middlebury ``.flo`` file (the layout :func:`read_flow` reads, and
    ``cv2.readOpticalFlow``).

    Args:
        path: the ``.flo`` file.
        flow: ``[H, W, 2]`` float32 displacements in pixels, channel 0 horizontal (u), 1 vertical (v).
    """
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"{path}: expected an [H, W, 2] flow field, got shape {flow.shape}")
    h, w = flow.shape[:2]
    header = np.array([_FLO_MAGIC], "<f4").tobytes() + np.array([w, h], "<i4").tobytes()
    write_bytes(path, header, np.ascontiguousarray(flow, dtype="<f4"))


def read_flow(path: str | Path) -> np.ndarray:
    """Read a Middlebury ``.flo`` file: the float32 202021.25, int32 width and height, then the
    ``[H, W, 2]`` float32 flow row by row (little-endian).

    Returns:
        ``[H, W, 2]`` float32 flow.

    Raises:
        ValueError: the file is missing, or its header or size is not that of a ``.flo`` file.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot read optical flow ({e.strerror or e})") from None
    if len(data) < 12 or np.frombuffer(data, "<f4", 1)[0] != _FLO_MAGIC:
        raise ValueError(f"{path}: not a Middlebury .flo file (no PIEH header)")
    w, h = (int(v) for v in np.frombuffer(data, "<i4", 2, offset=4))
    if w <= 0 or h <= 0 or len(data) != 12 + 8 * w * h:
        raise ValueError(
            f"{path}: truncated or corrupt .flo file ({len(data)} bytes for a header of {w}x{h}, "
            f"expected {12 + 8 * max(w, 0) * max(h, 0)})"
        )
    return np.frombuffer(data, "<f4", offset=12).reshape(h, w, 2).astype(np.float32)
