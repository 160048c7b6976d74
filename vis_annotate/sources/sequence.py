"""A sequence: the frames a source keeps, in order, at the output size, and their camera.

Every source builds its sequences from the pieces here. :class:`FrameOptions` says what is done to
a source's frames (which are kept, how they are cropped and resized); :class:`Sequence` applies it
and implements the interface the runner uses; :class:`ImageSequence` reads frames from image
files (frame folders, KITTI raw drives, Cityscapes snippets), refusing incomplete ones
(:func:`~vis_annotate.sources.image_file.read_image`). Video files are in
:mod:`vis_annotate.sources.video`. Every frame of a sequence must have the size of its first:
intrinsics and imported masks are scaled from it.

Which frames a sequence keeps is worked out the first time it is needed (``stems``, ``len``,
``read``), not when the sequence is listed: dropping static frames reads every frame, and a
video's frames are only known by decoding it. The result is cached in
``cache_dir/<sequence>/source-frames.json`` under the sequence's :meth:`~Sequence.fingerprint`,
so a plan, a status or a resumed run never redoes it while the input is unchanged.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from vis_annotate.sources.camera import guess_intrinsics, scale_intrinsics
from vis_annotate.sources.image_file import read_image
from vis_annotate.sources.static import StaticFrameRule
from vis_annotate.writers.atomic import write_bytes

__all__ = ["FRAME_SUFFIXES", "FrameOptions", "ImageSequence", "Sequence", "file_stamp", "frame_files", "is_frame_file"]

#: The version of this stage's code, part of every sequence's digest: bump it by hand when a change
#: makes the stage's output differ, so that sequences made before are annotated again on resume.
CODE_VERSION = 1

log = logging.getLogger(__name__)

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")


def file_stamp(path: Path) -> tuple[str, int, int] | None:
    """(name, size, modification time in ns) of a file, or None if it does not exist."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return path.name, st.st_size, st.st_mtime_ns


@dataclass(frozen=True)
class FrameOptions:
    """What a source does to its frames.

    Attributes:
        size: (height, width) of the output frames, or None to keep the (cropped) frames' size.
        crop_bottom: fraction of the rows cut off the bottom of each source frame before resizing
            (Cityscapes: the ego car's hood). Rows kept: ``round(H * (1 - crop_bottom))``.
        every: keep every ``every``-th source frame (the first is kept).
        static: drop frames where the camera does not move (:class:`StaticFrameRule`), or None.
        cache_dir: where the frames a sequence keeps are cached (``<cache_dir>/<seq>/``), or None.

    Raises:
        ValueError: a size that is not positive, ``crop_bottom`` outside [0, 1), ``every`` < 1.
    """

    size: tuple[int, int] | None = None
    crop_bottom: float = 0.0
    every: int = 1
    static: StaticFrameRule | None = None
    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.size is not None and not (self.size[0] > 0 and self.size[1] > 0):
            raise ValueError(f"--height and --width must be positive, got {self.size[0]}x{self.size[1]}")
        if not 0.0 <= self.crop_bottom < 1.0:
            raise ValueError(f"--crop-bottom must be a fraction in [0, 1), got {self.crop_bottom}")
        if self.every < 1:
            raise ValueError(f"--every must be >= 1, got {self.every}")

    def rows_kept(self, height: int) -> int:
        """Rows of a source frame ``height`` rows tall that survive the bottom crop."""
        return max(1, round(height * (1.0 - self.crop_bottom)))

    def transform(self, bgr: np.ndarray) -> np.ndarray:
        """A source frame ``[H, W, C]`` cropped and resized to the output ``[h, w, C]``."""
        bgr = bgr[: self.rows_kept(bgr.shape[0])]
        if self.size is None or bgr.shape[:2] == self.size:
            return bgr
        shrink = self.size[0] <= bgr.shape[0] and self.size[1] <= bgr.shape[1]
        return cv2.resize(bgr, self.size[::-1], interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)

    def transform_masks(self, masks: np.ndarray) -> np.ndarray:
        """Masks ``[N, H, W]`` bool in the pixels of the source frames, cropped and resized as the
        frames are (nearest neighbour): ``[N, h, w]`` bool."""
        masks = masks[:, : self.rows_kept(masks.shape[1])]
        if self.size is None or masks.shape[1:] == self.size:
            return masks
        resized = [cv2.resize(m.view(np.uint8), self.size[::-1], interpolation=cv2.INTER_NEAREST_EXACT) for m in masks]
        return np.stack(resized).astype(bool) if resized else np.zeros((0, *self.size), bool)

    def intrinsics(self, K: np.ndarray, height: int, width: int) -> np.ndarray:
        """``[3, 3]`` intrinsics of the output frames, from those of ``height`` x ``width`` source frames.

        Cutting rows off the bottom keeps pixel (0, 0) where it was, so K holds through the crop;
        the resize then scales it by the pixel-centre rule (:func:`scale_intrinsics`).
        """
        if self.size is None:
            return K.astype(np.float64).copy()
        return scale_intrinsics(K, self.size[1] / width, self.size[0] / self.rows_kept(height))

    def key(self) -> dict:
        """The options that decide which frames are kept and what their pixels are (for fingerprints)."""
        return {
            "size": self.size,
            "crop_bottom": self.crop_bottom,
            "every": self.every,
            "static": asdict(self.static) if self.static is not None else None,
        }


class Sequence(ABC):
    """One video as the runner sees it: the frames kept, in order, at the output size, and their camera.

    Subclasses say where source frames come from by implementing :meth:`_count`,
    :meth:`_read_source`, :meth:`_stem`, :meth:`_frame_name`, :meth:`_describe` and
    :meth:`_inputs`; this class selects, crops and resizes them.

    Args:
        name: sequence name, used in every output path.
        options: what is done to the frames (:class:`FrameOptions`).
        camera: ``(height, width) -> [3, 3] K or None``: intrinsics of the source frames of that
            size; None when unknown (then guessed). May raise ValueError naming a bad calibration file.
    """

    #: Whether :meth:`_count` is expensive (a video is decoded to count its frames): then the frames
    #: kept are cached even when no static frames are dropped.
    _count_is_costly = False

    def __init__(
        self,
        name: str,
        *,
        options: FrameOptions,
        camera: Callable[[int, int], np.ndarray | None],
    ) -> None:
        self.name = name
        self.options = options
        self._camera = camera
        self._first: tuple[int, int, int] | None = None  # (H, W, source index) of the first frame read

    # -- where the source frames come from (subclasses) --------------------------------------------

    @abstractmethod
    def _count(self) -> int:
        """Number of source frames."""

    @abstractmethod
    def _read_source(self, index: int) -> np.ndarray:
        """Source frame ``index`` as BGR ``[H, W, 3]`` uint8; ValueError naming it if it cannot be read."""

    @abstractmethod
    def _stem(self, index: int) -> str:
        """Output file stem of source frame ``index``."""

    @abstractmethod
    def _frame_name(self, index: int) -> str:
        """Name of source frame ``index`` in a detections file."""

    @abstractmethod
    def _describe(self, index: int) -> str:
        """Where source frame ``index`` comes from, for messages."""

    @abstractmethod
    def _inputs(self) -> list:
        """Stamps of the input files (:func:`file_stamp`), for :meth:`fingerprint`."""

    # -- the interface the runner uses ------------------------------------------------------------

    @property
    def stems(self) -> list[str]:
        """Output file stem of each kept frame, in frame order (plain string sort keeps that order)."""
        return [self._stem(i) for i in self._kept]

    @property
    def frame_names(self) -> list[str]:
        """Name of each kept frame in a detections file: ``images[].file_name`` is ``<seq>/<frame name>``."""
        return [self._frame_name(i) for i in self._kept]

    def describe(self, index: int) -> str:
        """Where kept frame ``index`` comes from, for messages."""
        return self._describe(self._kept[index])

    def fingerprint(self) -> str:
        """A short hash of the input files and of the options that select and shape the frames:
        equal while they are unchanged. Cheap: it never decodes a frame."""
        parts = {"inputs": self._inputs(), "options": self.options.key()}
        return hashlib.sha1(json.dumps(parts).encode()).hexdigest()[:12]

    def __len__(self) -> int:
        return len(self._kept)

    def read(self, index: int) -> np.ndarray:
        """Kept frame ``index`` as RGB ``[H, W, 3]`` uint8 at the output size.

        Raises:
            ValueError: the frame cannot be read, or its size is not the first frame's (names the
                file, or the video and frame index).
        """
        return cv2.cvtColor(self.options.transform(self._sized_source(self._kept[index])), cv2.COLOR_BGR2RGB)

    @property
    def source_size(self) -> tuple[int, int]:
        """``(H, W)`` of the source frames (every frame :meth:`read` returns has it): the first
        frame's size, read for it unless a frame was read already."""
        if self._first is None:
            self._sized_source(0)  # always kept
        return self._first[:2]

    def _sized_source(self, index: int) -> np.ndarray:
        """:meth:`_read_source`, checking that every frame has the size of the first one read."""
        bgr = self._read_source(index)
        h, w = bgr.shape[:2]
        if self._first is None:
            self._first = (h, w, index)
        elif (h, w) != self._first[:2]:
            first_h, first_w, first = self._first
            raise ValueError(
                f"{self._describe(index)}: frame is {w}x{h} but {self._describe(first)} is {first_w}x{first_h} "
                "(every frame of a sequence needs one size: resize or remove it)"
            )
        return bgr

    def intrinsics(self) -> tuple[np.ndarray, bool]:
        """``[3, 3]`` intrinsics of the frames as :meth:`read` returns them, and whether they were guessed.

        Raises:
            ValueError, FileNotFoundError: a calibration file that does not give them (names the file).
        """
        h, w = self.source_size
        K = self._camera(h, w)
        guessed = K is None
        return self.options.intrinsics(guess_intrinsics(h, w) if guessed else K, h, w), guessed

    # -- which source frames are kept -------------------------------------------------------------

    @property
    def _kept(self) -> list[int]:
        """Source indices of the kept frames."""
        return self._selection[1]

    @cached_property
    def _selection(self) -> tuple[int, list[int]]:
        """(number of source frames, source indices of the kept frames); see the module docstring
        on caching.

        A camera that never moves leaves fewer than two frames to keep: then static-frame removal
        keeps them all, with a warning.

        Raises:
            ValueError: fewer than two frames are selected (names the sequence).
        """
        opts = self.options
        costly = opts.static is not None or self._count_is_costly
        cache = opts.cache_dir / self.name / "source-frames.json" if opts.cache_dir is not None and costly else None
        fingerprint = self.fingerprint()
        if cache is not None and cache.is_file():
            try:
                cached = json.loads(cache.read_text())
                # The frames of an older rule (another CODE_VERSION) are worked out again.
                if cached.get("fingerprint") == fingerprint and cached.get("code") == CODE_VERSION:
                    return int(cached["count"]), [int(i) for i in cached["kept"]]
            except (ValueError, KeyError, TypeError):
                log.warning("%s: unreadable, working the frames out again", cache)
        count = self._count()
        kept = list(range(0, count, opts.every))
        if len(kept) < 2:
            raise ValueError(f"{self.name}: {len(kept)} frame(s) of {count} kept; at least 2 are needed")
        if opts.static is not None:
            moving = [kept[j] for j in opts.static.moving(self._grey(kept))]
            if len(moving) >= 2:
                log.info("%s: %d of %d frames kept, the others are static", self.name, len(moving), len(kept))
                kept = moving
            else:
                # Nothing to choose between: the sequence still serves as video instance data.
                log.warning(
                    "%s: the camera never moves; all %d frames kept (they teach depth nothing)", self.name, len(kept)
                )
        if cache is not None:
            record = {"fingerprint": fingerprint, "code": CODE_VERSION, "count": count, "kept": kept}
            write_bytes(cache, json.dumps(record).encode())
        return count, kept

    def _grey(self, indices: list[int]) -> Iterator[np.ndarray]:
        for i in indices:
            yield cv2.cvtColor(self.options.transform(self._read_source(i)), cv2.COLOR_BGR2GRAY)


class ImageSequence(Sequence):
    """A sequence whose source frames are image files, in the order given.

    Args:
        name: sequence name.
        files: the frame files, in frame order.
        options, camera: as for :class:`Sequence`.
        calibration: the file the intrinsics come from, if any (part of the fingerprint).
    """

    def __init__(
        self,
        name: str,
        files: list[Path],
        *,
        options: FrameOptions,
        camera: Callable[[int, int], np.ndarray | None],
        calibration: Path | None = None,
    ) -> None:
        super().__init__(name, options=options, camera=camera)
        self.files = tuple(files)
        self.calibration = calibration

    def _count(self) -> int:
        return len(self.files)

    def _read_source(self, index: int) -> np.ndarray:
        return read_image(self.files[index])

    def _stem(self, index: int) -> str:
        return self.files[index].stem

    def _frame_name(self, index: int) -> str:
        return self.files[index].name

    def _describe(self, index: int) -> str:
        return str(self.files[index])

    def _inputs(self) -> list:
        stamps = [file_stamp(p) for p in self.files]
        return [stamps, file_stamp(self.calibration) if self.calibration is not None else None]


def is_frame_file(path: Path) -> bool:
    """Whether ``path`` is named like a frame file (``*.png``, ``*.jpg``, ``*.jpeg``) and not hidden
    (macOS leaves ``._<name>`` files beside copied ones) nor a folder."""
    return path.suffix.lower() in FRAME_SUFFIXES and not path.name.startswith(".") and not path.is_dir()


def frame_files(folder: Path) -> list[Path]:
    """The frame files of a folder (:func:`is_frame_file`), sorted by name.

    Raises:
        ValueError: two files share a stem (every output file is named by the stem), or the names
            number the frames without zero padding, so that sorted by name they are out of order
            (``ffmpeg -i v.mp4 %d.png`` writes 1.png ... 10.png: 10 sorts before 2).
    """
    files = sorted((p for p in folder.iterdir() if is_frame_file(p)), key=lambda p: p.name)
    stems = [p.stem for p in files]
    if len(set(stems)) != len(stems):
        twice = sorted({s for s in stems if stems.count(s) > 1})
        raise ValueError(
            f"{folder}: frames {twice[:3]} exist with two extensions (every output file is named by the stem)"
        )
    by_number = sorted(files, key=lambda p: _numbers_in_order(p.name))
    if by_number != files:
        first = next(i for i, (a, b) in enumerate(zip(files, by_number)) if a != b)
        raise ValueError(
            f"{folder}: the frame numbers are not zero-padded, so by name {files[first].name} comes before "
            f"{by_number[first].name}; every reader of the dataset orders frames by name: rename them with "
            "leading zeros (000001.png ...)"
        )
    return files


def _numbers_in_order(name: str) -> list:
    """``name`` split into text and numbers (``"f10.png"`` -> ``["f", 10, ".png"]``): sorted by these,
    numbers compare by value."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]
