"""Cityscapes sequences as downloaded, or scenes as SC-SfMLearner prepares them.

The downloaded layout (``leftImg8bit_sequence_trainvaltest.zip`` and ``camera_trainvaltest.zip``)::

    ROOT/leftImg8bit_sequence/<split>/<city>/<city>_<seq:06d>_<frame:06d>_leftImg8bit.png
    ROOT/camera/<split>/<city>/<city>_<seq:06d>_<frame:06d>_camera.json

Each snippet (a run of consecutive frame numbers of one ``<city>_<seq>``, 30 frames in the
release; long recordings hold several) is one sequence, named ``<city>_<seq>_<first frame>``, its
frames keeping their file stems. The intrinsics (``"intrinsic": {"fx", "fy", "u0", "v0"}``) come
from the camera file of a frame of the snippet, else of another frame of the same ``<city>_<seq>``
(the release has one per snippet, for its annotated frame; a recording has one camera).

The bottom of every frame shows the ego car's hood: the preset cuts off the bottom 25 % of the rows
(``crop_bottom``; 1024 -> 768 rows) before resizing, as SfMLearner, SC-SfMLearner and monodepth2
do. Cutting rows at the bottom leaves the principal point where it was; the resize then scales K.
:func:`cityscapes_source` falls back to prepared scene folders (already cropped and resized).
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from vis_annotate.sources.camera import check_intrinsics
from vis_annotate.sources.folder import FolderSource, check_input_folder, log_layout
from vis_annotate.sources.sequence import FrameOptions, ImageSequence

__all__ = ["CityscapesSource", "cityscapes_source", "read_camera_json"]

log = logging.getLogger(__name__)

FRAMES = "leftImg8bit_sequence"
CAMERAS = "camera"
_FRAME = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.(png|jpg|jpeg)$", re.IGNORECASE)


def read_camera_json(path: str | Path) -> np.ndarray:
    """``[3, 3]`` intrinsics from a Cityscapes ``*_camera.json`` (``intrinsic``: fx, fy, u0, v0).

    Raises:
        ValueError: not JSON, or no such numbers (names the file).
    """
    try:
        data = json.loads(Path(path).read_text())
        c = data["intrinsic"]
        fx, fy, u0, v0 = (float(c[k]) for k in ("fx", "fy", "u0", "v0"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    except (KeyError, TypeError, ValueError):
        raise ValueError(f'{path}: expected "intrinsic": {{"fx", "fy", "u0", "v0"}} with numbers') from None
    return check_intrinsics(np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]]), str(path))


def _snippets(city_dir: Path) -> dict[str, list[Path]]:
    """The snippets of one city folder: name -> frame files in frame order."""
    runs: dict[tuple[str, str], list[tuple[int, Path]]] = {}
    for p in city_dir.iterdir():
        m = None if p.name.startswith(".") else _FRAME.match(p.name)  # macOS ._ files
        if m:
            runs.setdefault((m["city"], m["seq"]), []).append((int(m["frame"]), p))
    snippets: dict[str, list[Path]] = {}
    for (city, seq), frames in runs.items():
        frames.sort()
        start = 0
        for i in range(1, len(frames) + 1):
            if i == len(frames) or frames[i][0] != frames[i - 1][0] + 1:
                snippets[f"{city}_{seq}_{frames[start][0]:06d}"] = [p for _, p in frames[start:i]]
                start = i
    return snippets


class CityscapesSource:
    """Cityscapes snippets as downloaded (module docstring), from every split present.

    Args:
        root: the folder holding ``leftImg8bit_sequence/`` and ``camera/``.
        options: what is done to the frames (the preset: bottom 25 % cut, resize to 832x256).
        min_frames: snippets with fewer frames are skipped with a warning.
    """

    def __init__(self, root: str | Path, *, options: FrameOptions | None = None, min_frames: int = 2):
        self.root = Path(root)
        if not (self.root / FRAMES).is_dir():
            raise FileNotFoundError(f"{self.root / FRAMES} does not exist")
        self.options = options or FrameOptions()
        self.min_frames = min_frames
        # Each folder listed once: a city holds hundreds of snippets of 30 frames, and a plan asks
        # for every snippet of it (listing the city again for each took minutes).
        self._snippets: dict[Path, dict[str, list[Path]]] = {}
        self._cameras: dict[Path, frozenset[str]] = {}

    def _city(self, city_dir: Path) -> dict[str, list[Path]]:
        if city_dir not in self._snippets:
            self._snippets[city_dir] = _snippets(city_dir)
        return self._snippets[city_dir]

    def _camera_names(self, folder: Path) -> frozenset[str]:
        """The file names of a camera folder (none if there is no folder)."""
        if folder not in self._cameras:
            self._cameras[folder] = frozenset(p.name for p in folder.iterdir()) if folder.is_dir() else frozenset()
        return self._cameras[folder]

    def names(self) -> list[str]:
        """Sorted names of the snippets with at least ``min_frames`` frames."""
        names = []
        for city_dir in sorted(d for d in (self.root / FRAMES).glob("*/*") if d.is_dir()):
            for name, files in self._city(city_dir).items():
                if len(files) >= self.min_frames:
                    names.append(name)
                else:
                    log.warning("skipping snippet %s of %s: %d frame(s)", name, city_dir, len(files))
        if not names:
            raise FileNotFoundError(
                f"no Cityscapes frames in {self.root / FRAMES}: "
                "expected <split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png"
            )
        return sorted(names)

    def sequence(self, name: str) -> ImageSequence:
        """The snippet ``<city>_<seq>_<first frame>``; its camera file is read when its intrinsics are asked for.

        Raises:
            ValueError: no such snippet under ``root``.
        """
        city = name.rsplit("_", 2)[0]
        found = [(d, files) for d in (self.root / FRAMES).glob(f"*/{city}") if (files := self._city(d).get(name))]
        if not found:
            raise ValueError(f"no Cityscapes snippet {name!r} in {self.root / FRAMES}")
        city_dir, files = found[0]
        cameras = self.root / CAMERAS / city_dir.parent.name / city_dir.name
        camera_file = _camera_file(cameras, self._camera_names(cameras), files)

        def camera(h: int, w: int) -> np.ndarray:
            if camera_file is None:
                raise FileNotFoundError(
                    f"{cameras}: no camera file for snippet {name} (expected "
                    f"{name.rsplit('_', 1)[0]}_NNNNNN_camera.json, from camera_trainvaltest.zip)"
                )
            return check_intrinsics(read_camera_json(camera_file), str(camera_file), (h, w))

        return ImageSequence(name, files, options=self.options, camera=camera, calibration=camera_file)


def _camera_file(folder: Path, names: frozenset[str], files: list[Path]) -> Path | None:
    """The camera file of a frame of the snippet, else of another frame of its recording (the
    first by name), else None; ``names`` are the files in ``folder``."""
    for p in files:
        candidate = f"{p.stem.removesuffix('_leftImg8bit')}_camera.json"
        if candidate in names:
            return folder / candidate
    recording = files[0].stem.removesuffix("_leftImg8bit").rsplit("_", 1)[0]  # <city>_<seq>
    others = sorted(n for n in names if n.startswith(f"{recording}_") and n.endswith("_camera.json"))
    return folder / others[0] if others else None


def cityscapes_source(root: str | Path, *, options: FrameOptions | None = None) -> CityscapesSource | FolderSource:
    """The Cityscapes input at ``root``, as downloaded or prepared, whichever layout it holds (logged).

    Prepared scene folders were cropped, resized and had static frames removed when they were made:
    ``options.crop_bottom`` and ``options.static`` apply to the downloaded layout only.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
    """
    root = Path(root)
    check_input_folder(root)
    if (root / FRAMES).is_dir():
        log_layout(root, f"Cityscapes as downloaded ({FRAMES}/<split>/<city>, {CAMERAS}/<split>/<city>)")
        return CityscapesSource(root, options=options)
    log_layout(root, "prepared Cityscapes scene folders (SC-SfMLearner layout), read as they are")
    return FolderSource(root, options=replace(options or FrameOptions(), crop_bottom=0.0, static=None))
