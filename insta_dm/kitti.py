"""KITTI raw for evaluation: split files, calibration, velodyne scans and their projected depth.

A KITTI raw root holds ``DATE/calib_cam_to_cam.txt``, ``DATE/calib_velo_to_cam.txt`` and
``DATE/DRIVE/{image_02,image_03,velodyne_points}/data/FRAME.{png,bin}``. The Eigen test split
(697 frames of 28 drives, all ``image_02``) ships as :data:`EIGEN_TEST_FILES`. Calibration files are
read by the parser of vis-annotate's KITTI source (:func:`vis_annotate.sources.kitti.read_calibration`),
one for both packages.

Ground-truth depth is the velodyne scan projected into the rectified image the way the peers
(SfMLearner, monodepth2, the official Insta-DM code) do it, so numbers stay comparable:

* depth is the point's forward distance in the velodyne frame (its ``x``), not the camera ``Z``;
* points behind the velodyne (``x < 0``) are dropped, and, unlike the peers, so are points
  behind the camera (``Z <= 0``; they are a few centimetres of range in front of the scanner
  that would otherwise project mirrored into the image);
* the projection is rounded to the nearest integer and then shifted by ``-1`` pixel in ``u`` and
  ``v``, the offset the peers keep from KITTI's MATLAB (1-based) devkit;
* points outside the image are dropped, and where several land on one pixel the nearest wins.

Frames are named ``<drive>_<frame>``, e.g. ``2011_09_26_drive_0002_sync_0000000069``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from vis_annotate.errors import UserError
from vis_annotate.sources.kitti import calibration_entry, read_calibration

__all__ = [
    "EIGEN_TEST_FILES",
    "KittiFrame",
    "EigenFrame",
    "read_split_file",
    "read_velodyne",
    "velodyne_projection",
    "velodyne_depth",
    "KittiGroundTruth",
]

#: The Eigen test split: 697 ``DATE/DRIVE/image_02/data/FRAME.png`` lines.
EIGEN_TEST_FILES: Traversable = files("insta_dm") / "splits" / "eigen_test_files.txt"

_SIDES = {"l": 2, "r": 3}


@dataclass(frozen=True)
class KittiFrame:
    """One frame of a split file.

    Attributes:
        date: e.g. ``"2011_09_26"``.
        drive: e.g. ``"2011_09_26_drive_0002_sync"``.
        camera: 2 (left colour) or 3 (right colour).
        frame: the 10-digit frame stem, e.g. ``"0000000069"``.
    """

    date: str
    drive: str
    camera: int
    frame: str

    @property
    def stem(self) -> str:
        """``<drive>_<frame>``: the frame's name in messages and the file name of its prediction."""
        return f"{self.drive}_{self.frame}"

    def calib_dir(self, root: Path) -> Path:
        return root / self.date

    def velodyne_path(self, root: Path) -> Path:
        return root / self.date / self.drive / "velodyne_points" / "data" / f"{self.frame}.bin"

    def image_path(self, root: Path) -> Path:
        """The frame's image: the ``.png`` KITTI ships, or a ``.jpg`` when only that exists (as monodepth2 converts)."""
        png = root / self.date / self.drive / f"image_{self.camera:02d}" / "data" / f"{self.frame}.png"
        jpg = png.with_suffix(".jpg")
        return jpg if not png.exists() and jpg.exists() else png


class EigenFrame(NamedTuple):
    """A frame with its ground truth, as :class:`KittiGroundTruth` yields it.

    Attributes:
        stem: ``<drive>_<frame>``.
        image: path of the frame's image (not checked: only the checkpoint path reads it).
        depth: ``[H, W]`` float32 ground-truth depth in metres, 0 = no velodyne point.
    """

    stem: str
    image: Path
    depth: np.ndarray


def _parse_split_line(line: str) -> KittiFrame | None:
    """``DATE/DRIVE/image_0X/data/FRAME.png`` (SfMLearner, Insta-DM) or ``DATE/DRIVE FRAME l|r`` (monodepth2)."""
    tokens = line.split()
    if len(tokens) == 1:
        parts = tokens[0].split("/")
        if len(parts) == 5 and parts[2] in ("image_02", "image_03") and parts[3] == "data":
            return KittiFrame(parts[0], parts[1], int(parts[2][-1]), Path(parts[4]).stem)
    elif len(tokens) == 3 and tokens[1].isdigit() and tokens[2] in _SIDES:
        parts = tokens[0].split("/")
        if len(parts) == 2:
            return KittiFrame(parts[0], parts[1], _SIDES[tokens[2]], f"{int(tokens[1]):010d}")
    return None


def read_split_file(path: str | Path | Traversable = EIGEN_TEST_FILES) -> list[KittiFrame]:
    """Read a KITTI raw split file.

    Args:
        path: one frame a line, ``DATE/DRIVE/image_0X/data/FRAME.png`` or monodepth2's
            ``DATE/DRIVE FRAME l|r``; blank lines are ignored. Defaults to the Eigen test split.

    Returns:
        The frames in file order.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a line has neither form, or two lines name the same frame.
    """
    if isinstance(path, str):
        path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: split file not found")
    frames: list[KittiFrame] = []
    seen: dict[str, int] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        frame = _parse_split_line(line)
        if frame is None:
            raise UserError(
                f"{path} line {number}: expected 'DATE/DRIVE/image_0X/data/FRAME.png' or 'DATE/DRIVE FRAME l|r', "
                f"got {line.strip()!r}"
            )
        if frame.stem in seen:
            raise UserError(f"{path} line {number}: {frame.stem} is already listed on line {seen[frame.stem]}")
        seen[frame.stem] = number
        frames.append(frame)
    return frames


def velodyne_projection(calib_dir: str | Path, camera: int = 2) -> tuple[np.ndarray, tuple[int, int]]:
    """The projection of velodyne points into a rectified colour image, and that image's size.

    ``P_img_velo = P_rect_0X @ R_rect_00 @ T_cam0_velo``: ``T_cam0_velo`` (``R``, ``T`` of
    ``calib_velo_to_cam.txt``) maps velodyne points into camera 0, ``R_rect_00`` rectifies them,
    ``P_rect_0X`` projects rectified camera-0 points into image X (its baseline is in its last column).

    Args:
        calib_dir: the date folder holding ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt``.
        camera: 2 or 3.

    Returns:
        ``P_img_velo`` ``[3, 4]`` (homogeneous velodyne point -> homogeneous pixel) and ``(H, W)``
        from ``S_rect_0X``.

    Raises:
        FileNotFoundError: a calibration file is missing.
        ValueError: an entry is missing or has the wrong number of values (naming the file).
    """
    calib_dir = Path(calib_dir)
    cam_path, velo_path = calib_dir / "calib_cam_to_cam.txt", calib_dir / "calib_velo_to_cam.txt"
    cam_to_cam, velo_to_cam = read_calibration(cam_path), read_calibration(velo_path)
    T_cam0_velo = np.eye(4)
    T_cam0_velo[:3, :3] = calibration_entry(velo_to_cam, "R", 9, velo_path).reshape(3, 3)
    T_cam0_velo[:3, 3] = calibration_entry(velo_to_cam, "T", 3, velo_path)
    R_rect = np.eye(4)
    R_rect[:3, :3] = calibration_entry(cam_to_cam, "R_rect_00", 9, cam_path).reshape(3, 3)
    P_rect = calibration_entry(cam_to_cam, f"P_rect_{camera:02d}", 12, cam_path).reshape(3, 4)
    width, height = calibration_entry(cam_to_cam, f"S_rect_{camera:02d}", 2, cam_path).astype(int)
    return P_rect @ R_rect @ T_cam0_velo, (int(height), int(width))


def read_velodyne(path: str | Path) -> np.ndarray:
    """Read a velodyne scan.

    Args:
        path: a ``.bin`` file of float32 ``(x, y, z, reflectance)`` records; ``x`` forward,
            ``y`` left, ``z`` up, metres.

    Returns:
        ``[N, 4]`` float32.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: its size is not a whole number of records.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: velodyne scan not found")
    data = np.fromfile(path, dtype=np.float32)
    if data.size % 4:
        raise UserError(f"{path}: {data.size} float32 values, not a whole number of (x, y, z, reflectance) records")
    return data.reshape(-1, 4)


def velodyne_depth(points: np.ndarray, P_img_velo: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Project a velodyne scan into a sparse depth map with the peers' conventions (module docstring).

    Args:
        points: ``[N, 3+]`` velodyne points ``(x, y, z, ...)`` in metres.
        P_img_velo: ``[3, 4]`` projection from :func:`velodyne_projection`.
        shape: ``(H, W)`` of the image.

    Returns:
        ``[H, W]`` float32 depth (the velodyne ``x`` of the nearest point on each pixel), 0 where none.
    """
    height, width = shape
    points = points[points[:, 0] >= 0, :3].astype(np.float64)
    projected = np.concatenate([points, np.ones((len(points), 1))], 1) @ P_img_velo.T
    in_front = projected[:, 2] > 0
    points, projected = points[in_front], projected[in_front]
    # The peers round, then shift by the -1 pixel of KITTI's MATLAB (1-based) devkit.
    u = np.round(projected[:, 0] / projected[:, 2]) - 1
    v = np.round(projected[:, 1] / projected[:, 2]) - 1
    inside = (u >= 0) & (v >= 0) & (u < width) & (v < height)
    pixel = v[inside].astype(np.int64) * width + u[inside].astype(np.int64)
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, pixel, points[inside, 0])
    depth[np.isinf(depth)] = 0
    return depth.reshape(height, width).astype(np.float32)


@dataclass
class KittiGroundTruth:
    """The ground truth of a split's frames from a KITTI raw root, projected from the velodyne.

    Iterating yields an :class:`EigenFrame` per frame, in split order. A frame whose velodyne scan
    or calibration is missing is an error naming the file, or, with ``skip_missing``, skipped and
    listed in :attr:`missing` (filled while iterating).

    Attributes:
        root: the KITTI raw root.
        frames: the frames to load (:func:`read_split_file`); the Eigen test split by default.
        skip_missing: skip frames with missing files instead of raising.
        missing: stems of the frames skipped so far.
    """

    root: Path
    frames: list[KittiFrame] = field(default_factory=read_split_file)
    skip_missing: bool = False
    missing: list[str] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: KITTI raw root not found")

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[EigenFrame]:
        projections: dict[tuple[str, int], tuple[np.ndarray, tuple[int, int]]] = {}
        for frame in self.frames:
            try:
                key = (frame.date, frame.camera)
                if key not in projections:
                    projections[key] = velodyne_projection(frame.calib_dir(self.root), frame.camera)
                points = read_velodyne(frame.velodyne_path(self.root))
            except FileNotFoundError as e:
                if not self.skip_missing:
                    raise FileNotFoundError(f"{frame.stem}: {e}") from None
                self.missing.append(frame.stem)
                continue
            depth = velodyne_depth(points, *projections[key])
            yield EigenFrame(frame.stem, frame.image_path(self.root), depth)
