"""Reading one frame file, refusing an incomplete one.

OpenCV decodes a truncated JPEG (an interrupted copy) without an error: the rows past the cut come
out grey. So before decoding, the file's structure is walked to its end marker: a JPEG's
segments and scans up to its end-of-image marker, a PNG's chunks up to ``IEND``. Whatever follows
the end (the video some phones append to a photo) is ignored.

A 16-bit PNG is brought to 8 bits by its significant bits: all 16 (OpenCV's own conversion, the
high byte) unless an ``sBIT`` chunk says fewer, as a camera's 10- or 12-bit samples stored
unscaled in 16 bits should (PNG spec, 12.5): read by the high byte, a 12-bit frame is black.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

__all__ = ["read_image"]

_JPEG = b"\xff\xd8"
_PNG = b"\x89PNG\r\n\x1a\n"


def _jpeg_complete(data: bytes) -> bool:
    """Whether the segments and scans of a JPEG stream reach its end-of-image marker."""
    pos, n = 2, len(data)
    while pos + 1 < n:
        if data[pos] != 0xFF:
            return False  # lost the marker sequence: corrupt
        marker = data[pos + 1]
        if marker == 0xD9:  # end of image
            return True
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if 0xD0 <= marker <= 0xD7 or marker == 0x01:  # markers without a length
            pos += 2
            continue
        pos += 2 + int.from_bytes(data[pos + 2 : pos + 4], "big")
        if marker == 0xDA:  # start of scan: entropy-coded data up to the next marker
            while True:
                pos = data.find(b"\xff", pos)
                if pos < 0 or pos + 1 >= n:
                    return False
                following = data[pos + 1]
                if following == 0x00 or 0xD0 <= following <= 0xD7:  # a stuffed 0xFF, a restart marker
                    pos += 2
                elif following == 0xFF:
                    pos += 1
                else:
                    break
    return False


def _png_chunks(data: bytes) -> Iterator[tuple[bytes, int, int]]:
    """``(type, start of its data, end of the chunk)`` of each chunk of a PNG file, in order, as
    far as the file's headers go (an end may lie past the file's: it was cut short)."""
    pos = len(_PNG)
    while pos + 8 <= len(data):
        length, kind = int.from_bytes(data[pos : pos + 4], "big"), data[pos + 4 : pos + 8]
        yield kind, pos + 8, pos + 12 + length  # length, type, data, CRC
        pos += 12 + length


def _png_complete(data: bytes) -> bool:
    """Whether the chunks of a PNG file reach its ``IEND`` chunk."""
    return next((end <= len(data) for kind, _, end in _png_chunks(data) if kind == b"IEND"), False)


# magic bytes -> (format, what ends it, whether the file reaches it)
_ENDS = {_JPEG: ("JPEG", "end-of-image marker", _jpeg_complete), _PNG: ("PNG", "IEND chunk", _png_complete)}


def read_image(path: str | Path) -> np.ndarray:
    """A frame file as BGR ``[H, W, 3]`` uint8 (grey and 16-bit files converted).

    Raises:
        ValueError: the file cannot be read, is a JPEG or PNG that ends early, or does not decode
            (names the file and what to do).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        cause = "a broken symbolic link" if path.is_symlink() and not path.exists() else e.strerror or str(e)
        raise ValueError(f"{path}: cannot be read ({cause}) (check the file, or remove it)") from None
    if not data:
        raise ValueError(f"{path}: the file is empty (copy the frame again, or remove it)")
    for magic, (kind, end, complete) in _ENDS.items():
        if data.startswith(magic) and not complete(data):
            raise ValueError(
                f"{path}: truncated or corrupt {kind}, it ends before its {end} (copy the frame again, or remove it)"
            )
    bits = _png_significant_bits(data) if data.startswith(_PNG) else None
    if bits is None:
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    else:
        bgr = _to_8_bits(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED), bits)
    if bgr is None:
        raise ValueError(f"{path}: cannot be read as an image (replace the frame, or remove it)")
    return bgr


def _png_significant_bits(data: bytes) -> int | None:
    """The significant bits of a 16-bit PNG's colour samples when its ``sBIT`` chunk says fewer
    than 16 (the most of its grey or colour channels), else None."""
    if len(data) < 33 or data[12:16] != b"IHDR" or data[24] != 16:
        return None
    colour_channels = 1 if data[25] in (0, 4) else 3  # grey (+ alpha) / RGB (+ alpha)
    for kind, start, end in _png_chunks(data):
        if kind in (b"IDAT", b"IEND"):
            return None  # sBIT comes before the image data
        if kind == b"sBIT":
            bits = max(data[start : min(end - 4, start + colour_channels)], default=16)
            return bits if 0 < bits < 16 else None
    return None


def _to_8_bits(image: np.ndarray | None, bits: int) -> np.ndarray | None:
    """BGR ``[H, W, 3]`` uint8 of a decoded 16-bit image (``[H, W]``, ``[H, W, 3 | 4]``) whose
    samples have ``bits`` significant bits."""
    if image is None or image.dtype != np.uint16:
        return None
    scaled = np.clip(image.astype(np.float32) * (255.0 / (2**bits - 1)), 0, 255).round().astype(np.uint8)
    if scaled.ndim == 2:
        return cv2.cvtColor(scaled, cv2.COLOR_GRAY2BGR)
    return np.ascontiguousarray(scaled[..., :3])
