"""Video files: ``--input clip.mp4`` or a folder of them, each file one sequence.

Frames are decoded in order (``cv2.VideoCapture``; seeking is not frame-exact in every container
and codec, so it is never used). A sequence is named after its file's stem; its frame stems are
the zero-padded indices of the frames in the original video (at least 6 digits), so ``--every K``
keeps the original index, and a detections file names frame ``i`` ``<seq>/<stem>.jpg``, as the
frame is written to ``image/``. Knowing which frames a video has means decoding it once; that
is done when the frames are first needed and cached (:mod:`vis_annotate.sources.sequence`).

That pass also looks for damaged frames. A decoder conceals a garbled frame (an MJPG frame
overwritten, a few kB of an MP4 lost) by copying its predecessor into what it could not decode,
and OpenCV returns the result as a good frame. In a video whose frames all change (the camera
moves), a frame that is in large part, or wholly, a copy of its predecessor while both its
neighbours change is such a frame (:func:`frozen_frames`): the sequence fails, naming the file
and the frame, rather than being annotated with a frame that is not the video's. A frame that is
a copy of its predecessor *as a whole* is the same instant shown twice (a frame-rate conversion, a
recorder that repeated a frame; or a frame lost whole), which annotates as well as any: those are
kept, and counted in one warning. So are partial copies at a regular rate (three or more, more
often than once in 20 frames), which a conversion that blends frames makes.

A file that decodes to fewer frames than it announces is truncated, unless its last frame's time
reaches the announced end: containers that store no frame count (MKV, WebM) announce one
estimated from the duration and the nominal rate, too high for a variable frame rate.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from vis_annotate.sources.camera import CameraSpec
from vis_annotate.sources.sequence import FrameOptions, Sequence, file_stamp

__all__ = ["VIDEO_SUFFIXES", "VideoSequence", "VideoSource", "frozen_frames", "unchanged_share"]

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".ts", ".wmv", ".flv")

#: Containers that store no frame count (MKV, WebM) give one estimated from the duration, which can
#: be a frame or two too high; a video that ends earlier than that (in frames and in time) is
#: taken as damaged.
_COUNT_SLACK = 2
#: Damaged frames (:func:`frozen_frames`): a block (16 x 16 pixels) whose mean absolute difference
#: to the previous frame is under this many grey levels is unchanged ...
_FROZEN_LEVEL = 0.5
#: ... a frame with at least this share of unchanged blocks is a (partial) copy, when its neighbours
#: have at most ``_MOVING_SHARE`` unchanged blocks (they change everywhere: the camera moves) ...
_COPY_SHARE = 0.25
_MOVING_SHARE = 0.05
#: ... unless the video has three or more such frames, more often than once in this many
#: (duplicated frames of a frame-rate conversion).
_DUPLICATE_RATE = 20
_BLOCK = 16


def unchanged_share(previous: np.ndarray, grey: np.ndarray) -> float:
    """The share of 16 x 16 blocks of a grey frame ``[H, W]`` whose mean absolute difference to
    ``previous`` is under ``_FROZEN_LEVEL`` grey levels."""
    diff = cv2.absdiff(previous, grey)
    h, w = max(1, diff.shape[0] // _BLOCK), max(1, diff.shape[1] // _BLOCK)
    blocks = cv2.resize(diff[: h * _BLOCK, : w * _BLOCK], (w, h), interpolation=cv2.INTER_AREA)
    return float((blocks.astype(np.float32) < _FROZEN_LEVEL).mean())


def frozen_frames(unchanged: list[float]) -> list[tuple[int, float]]:
    """The frames that are in large part a copy of their predecessor while the video moves (module
    docstring), with the share of their blocks copied.

    Args:
        unchanged: for each frame after the first, :func:`unchanged_share` to its predecessor
            (``unchanged[t - 1]`` is frame ``t``'s).
    """
    share = [1.0, *unchanged]  # share[t]: frame t against frame t - 1
    found = []
    for t in range(2, len(share)):
        after = share[t + 1] if t + 1 < len(share) else 0.0
        partial = _COPY_SHARE <= share[t] < 1.0  # a whole copy is a repeated frame
        if partial and share[t - 1] <= _MOVING_SHARE and after <= _MOVING_SHARE:
            found.append((t, share[t]))
    duplicated = len(found) >= 3 and len(found) * _DUPLICATE_RATE > len(share)  # a frame-rate conversion
    return [] if duplicated else found


def _ends_in_time(last_ms: float, announced: int, fps: float) -> bool:
    """Whether the last decoded frame, at ``last_ms``, is within ``_COUNT_SLACK`` frames of the
    end that ``announced`` frames at ``fps`` put it at (a count estimated from the duration)."""
    if not fps > 0 or not last_ms > 0:
        return False
    return last_ms >= (announced - 1 - _COUNT_SLACK) * 1000.0 / fps


class VideoSequence(Sequence):
    """The frames of one video file.

    Args:
        path: the video file.
        options: what is done to the frames.
        intrinsics: intrinsics given by the user, in pixels of the decoded frames; else guessed.
    """

    _count_is_costly = True

    def __init__(self, path: Path, *, options: FrameOptions, intrinsics: CameraSpec | None = None) -> None:
        super().__init__(path.stem, options=options, camera=(intrinsics or CameraSpec()).matrix)
        self.path = path
        self._capture: cv2.VideoCapture | None = None
        self._next = 0  # index of the frame the open capture decodes next

    def _open(self) -> cv2.VideoCapture:
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise ValueError(f"{self.path}: OpenCV cannot open it as a video")
        return capture

    def _count(self) -> int:
        capture = self._open()
        count, previous, unchanged, last_ms = 0, None, [], 0.0
        try:
            announced = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
            fps = float(capture.get(cv2.CAP_PROP_FPS))
            while True:
                ok, bgr = capture.read()
                if not ok or bgr is None:
                    break
                count += 1
                last_ms = float(capture.get(cv2.CAP_PROP_POS_MSEC))
                grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
                if previous is not None and previous.shape == grey.shape:
                    unchanged.append(unchanged_share(previous, grey))
                previous = grey
        finally:
            capture.release()
        if count == 0:
            raise ValueError(f"{self.path}: OpenCV opens it but decodes no frame")
        if announced > 0 and count < announced - _COUNT_SLACK and not _ends_in_time(last_ms, announced, fps):
            raise ValueError(
                f"{self.path}: frame {count} cannot be decoded, though the file announces {announced} frames "
                "(truncated or damaged)"
            )
        repeated = sum(share >= 1.0 for share in unchanged)
        if repeated:
            log.warning(
                "%s: %d frame(s) repeat their predecessor whole (a frame-rate conversion?): kept", self.path, repeated
            )
        frozen = frozen_frames(unchanged)
        if frozen:
            t, share = frozen[0]
            more = f" (and {len(frozen) - 1} more frame(s))" if len(frozen) > 1 else ""
            raise ValueError(
                f"{self.path}: frame {t} is damaged{more}: {share:.0%} of it is a copy of frame {t - 1} while the "
                "video moves (the decoder concealed an error there)"
            )
        return count

    def _read_source(self, index: int) -> np.ndarray:
        if self._capture is None or self._next > index:
            if self._capture is not None:
                self._capture.release()
            self._capture, self._next = self._open(), 0
        while self._next < index:
            if not self._capture.grab():
                raise ValueError(f"{self.path}: frame {self._next} cannot be decoded")
            self._next += 1
        ok, bgr = self._capture.read()
        if not ok or bgr is None:
            raise ValueError(f"{self.path}: frame {index} cannot be decoded")
        self._next += 1
        return bgr

    def _stem(self, index: int) -> str:
        count = self._selection[0]
        return f"{index:0{max(6, len(str(count - 1)))}d}"

    def _frame_name(self, index: int) -> str:
        return f"{self._stem(index)}.jpg"

    def _describe(self, index: int) -> str:
        return f"{self.path} frame {index}"

    def _inputs(self) -> list:
        return [file_stamp(self.path)]

    def __getstate__(self) -> dict:
        # Sent to a worker process (--jobs), the sequence opens its own decoder there: an open
        # cv2.VideoCapture (left by the static-frame selection in this one) cannot be pickled.
        return {**self.__dict__, "_capture": None, "_next": 0}

    def close(self) -> None:
        """Release the open decoder (it is reopened if frames are read again)."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class VideoSource:
    """Sequences of video files: ``root`` is a video file, or a folder whose video files
    (``VIDEO_SUFFIXES``, any case) are one sequence each.

    Args:
        root: a video file or a folder of them.
        options: what is done to the frames (``every``, crop, resize, static frames).
        intrinsics: intrinsics given by the user (``--fx``... or ``--fov``), else guessed.

    Raises:
        FileNotFoundError: ``root`` does not exist.
    """

    def __init__(
        self, root: str | Path, *, options: FrameOptions | None = None, intrinsics: CameraSpec | None = None
    ) -> None:
        self.root = Path(root)
        if not self.root.exists():
            raise FileNotFoundError(f"input {self.root} does not exist (expected a video file or a folder of them)")
        self.options = options or FrameOptions()
        self.intrinsics = intrinsics or CameraSpec()

    def _files(self) -> dict[str, Path]:
        if self.root.is_file():
            return {self.root.stem: self.root}
        files: dict[str, Path] = {}
        for p in sorted(self.root.iterdir()):
            if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES and not p.name.startswith("."):
                if p.stem in files:
                    raise ValueError(f"{files[p.stem]} and {p} would both be sequence {p.stem!r}: rename one")
                files[p.stem] = p
        return files

    def names(self) -> list[str]:
        """Sorted sequence names (the files' stems).

        Raises:
            FileNotFoundError: a folder without video files.
        """
        names = sorted(self._files())
        if not names:
            raise FileNotFoundError(f"no video files in {self.root} (expected {', '.join(VIDEO_SUFFIXES)})")
        return names

    def sequence(self, name: str) -> VideoSequence:
        """The sequence of the video file named ``name``.

        Raises:
            ValueError: no such video file.
        """
        path = self._files().get(name)
        if path is None:
            raise ValueError(f"no video {name!r} in {self.root}")
        return VideoSequence(path, options=self.options, intrinsics=self.intrinsics)
