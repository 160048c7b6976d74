"""``insta-dm evaluate``: depth maps and trajectories on disk against ground truth, as reports.

Depth (:func:`folder_samples`, :func:`kitti_samples` feed :func:`insta_dm.metrics.evaluate_depth`):

* ``--pred DIR --gt DIR``: ``.npy`` depth maps (``[H, W]``, or with singleton axes) named alike
  under both folders, nested folders allowed: ``pred/<seq>/<frame>.npy`` pairs with
  ``gt/<seq>/<frame>.npy`` (ground truth in metres, 0 = none, e.g. ``vis-annotate synth``'s
  ``gt/depth``). Every prediction needs its ground truth; ground truth without a prediction is
  not evaluated.
* ``--kitti-raw ROOT --pred DIR``: ground truth projected from the velodyne (:mod:`insta_dm.kitti`)
  for the frames of a split file (the Eigen test split by default); predictions named
  ``<drive>_<frame>.npy`` (e.g. ``2011_09_26_drive_0002_sync_0000000069.npy``), or one ``.npy``
  of ``[N, H, W]`` in split order (the layout of the official code's ``predictions.npy``).

Predictions are resized to the ground truth's size (bilinear). Masks (``--masks``) are looked up by
the same names: ``.png`` id maps (``instances/``, nonzero = object) or ``.npy`` (``[H, W]`` nonzero
= object, or ``[C, H, W]`` channels such as ``segmentation/``, their union); a vis-annotate dataset
root stands for its ``instances/`` folder. Masks are resized to the ground truth's size (nearest).

With ``--checkpoint`` the predictions are made on the fly (:func:`predicted_samples`: the frames of a
vis-annotate dataset, a folder or a video, named ``<seq>/<stem>`` as their ground truth;
:func:`predicted_kitti_samples`: the split's KITTI raw images).

JSON report of depth: the seven metrics, ``count`` and ``skipped`` at the top level, everything
else under ``"extra"`` (see :func:`depth_report`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from insta_dm.kitti import KittiGroundTruth
from insta_dm.metrics import METRICS, REGIONS, DepthEvaluation, DepthSample, Interpolation, resize_to
from insta_dm.odometry import TrajectoryEvaluation, evaluate_trajectory, read_poses
from vis_annotate.errors import UserError
from vis_annotate.progress import Progress

if TYPE_CHECKING:
    from insta_dm.predict import Frames, Predictor

__all__ = [
    "load_depth_map",
    "load_mask",
    "MaskFolder",
    "folder_samples",
    "kitti_samples",
    "predicted_samples",
    "predicted_kitti_samples",
    "depth_report",
    "format_depth",
    "pose_pairs",
    "evaluate_poses",
    "pose_report",
    "format_poses",
]

_MASK_SUFFIXES = (".png", ".npy")


def _read_npy(path: Path, **kwargs: Any) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found")
    with path.open("rb") as f:
        if f.read(6) != b"\x93NUMPY":
            raise UserError(f"{path}: not a .npy file")
    try:
        return np.load(path, allow_pickle=False, **kwargs)
    except (ValueError, OSError, EOFError) as e:
        raise UserError(f"{path}: unreadable .npy file ({e})") from None


def load_depth_map(path: Path) -> np.ndarray:
    """Read a depth map ``.npy``: ``[H, W]`` numbers (singleton axes such as ``[1, H, W]`` are dropped).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable ``.npy`` of numbers, or not two-dimensional (naming the file).
    """
    depth = _read_npy(path)
    if not (np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)):
        raise UserError(f"{path}: expected depth values, got an array of {depth.dtype}")
    if np.squeeze(depth).ndim != 2:
        raise UserError(f"{path}: expected a [H, W] depth map, got shape {list(depth.shape)}")
    return np.squeeze(depth)


def load_mask(path: Path) -> np.ndarray:
    """Read an instance mask file as the union of its instances.

    Args:
        path: a ``.png`` id map (nonzero = object, e.g. ``instances/<seq>/<frame>.png``) or a ``.npy``
            of ``[H, W]`` (nonzero = object) or ``[C, H, W]`` (any channel nonzero, e.g.
            ``segmentation/<seq>/<frame>.npy`` with its empty channel 0).

    Returns:
        ``[H, W]`` bool, True on object pixels.
    """
    if path.suffix == ".png":
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if mask is None or mask.ndim != 2:
            raise UserError(f"{path}: expected a single-channel id-map PNG")
        return mask != 0
    mask = _read_npy(path)
    if mask.ndim not in (2, 3):
        raise UserError(f"{path}: expected a [H, W] or [C, H, W] mask, got shape {list(mask.shape)}")
    return np.any(mask != 0, axis=0) if mask.ndim == 3 else mask != 0


class MaskFolder:
    """Instance masks by name, ``ROOT/<name>.png`` or ``ROOT/<name>.npy``.

    A vis-annotate dataset root (``image/`` and ``instances/``) stands for its ``instances/`` folder.
    """

    def __init__(self, root: str | Path) -> None:
        root = Path(root)
        if not root.is_dir():
            raise FileNotFoundError(f"{root}: masks folder not found")
        self.root = root / "instances" if (root / "instances").is_dir() and (root / "image").is_dir() else root

    def __call__(self, stem: str, shape: tuple[int, int]) -> np.ndarray:
        """The ``[H, W]`` bool object mask of ``stem`` at the ground truth's ``shape``."""
        for suffix in _MASK_SUFFIXES:
            path = self.root / f"{stem}{suffix}"
            if path.is_file():
                return _resized(path, load_mask(path), shape, "nearest")
        raise FileNotFoundError(f"{self.root}: no mask for {stem} ({stem}.png or {stem}.npy)")


def _stems(folder: Path) -> dict[str, Path]:
    """``.npy`` files under ``folder`` by their path relative to it without the suffix (``seq/frame``)."""
    return {path.relative_to(folder).with_suffix("").as_posix(): path for path in sorted(folder.rglob("*.npy"))}


def _resized(path: Path, x: np.ndarray, shape: tuple[int, int], interpolation: Interpolation) -> np.ndarray:
    """:func:`resize_to` with the file's name in its error."""
    try:
        return resize_to(x, shape, interpolation)
    except ValueError as e:
        raise UserError(f"{path}: {e} (the ground truth's size)") from None


def folder_samples(pred_dir: str | Path, gt_dir: str | Path, masks: MaskFolder | None = None) -> Iterator[DepthSample]:
    """Pair the depth maps of two folders by name (module docstring), one image at a time.

    Args:
        pred_dir: predicted depth maps ``.npy``, possibly in sub-folders.
        gt_dir: ground-truth depth maps ``.npy`` with the same relative names, metres, 0 = none.
        masks: object masks by the same names, or None.

    Yields:
        ``(stem, pred, gt, mask)``, the prediction at the ground truth's size.

    Raises:
        FileNotFoundError: a folder, or the ground truth of a prediction, or a mask is missing.
        ValueError: a file is unreadable or its shape does not fit (naming the file).
    """
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    for name, folder in (("predictions", pred_dir), ("ground truth", gt_dir)):
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: {name} folder not found")
    preds = _stems(pred_dir)
    if not preds:
        raise UserError(f"{pred_dir}: no .npy depth maps")
    missing = [stem for stem in preds if not (gt_dir / f"{stem}.npy").is_file()]
    if missing:
        raise FileNotFoundError(
            f"{gt_dir / missing[0]}.npy: missing, the ground truth of {preds[missing[0]]} "
            f"({len(missing)} of {len(preds)} predictions have none)"
        )
    for stem, pred_path in preds.items():
        gt = load_depth_map(gt_dir / f"{stem}.npy")
        pred = _resized(pred_path, load_depth_map(pred_path), gt.shape, "bilinear")
        yield DepthSample(stem, pred, gt, masks(stem, gt.shape) if masks else None)


def kitti_samples(
    ground_truth: KittiGroundTruth, pred: str | Path, masks: MaskFolder | None = None
) -> Iterator[DepthSample]:
    """Pair KITTI raw ground truth with predictions ``pred/<drive>_<frame>.npy`` or one stacked ``[N, H, W]`` file.

    Args:
        ground_truth: the frames and their velodyne ground truth.
        pred: a folder of per-frame ``.npy`` files, or one ``.npy`` holding every frame of the split in order.
        masks: object masks named ``<drive>_<frame>``, or None.

    Yields:
        ``(stem, pred, gt, mask)``, the prediction at the ground truth's size.
    """
    pred = Path(pred)
    stacked = None
    if pred.is_file():
        stacked = _read_npy(pred, mmap_mode="r")
        if stacked.ndim != 3 or len(stacked) != len(ground_truth):
            raise UserError(
                f"{pred}: expected [N, H, W] predictions with N = {len(ground_truth)} (the split's frames), "
                f"got shape {list(stacked.shape)}"
            )
    elif not pred.is_dir():
        raise FileNotFoundError(f"{pred}: predictions not found")
    index = {frame.stem: i for i, frame in enumerate(ground_truth.frames)}
    for stem, _, gt in ground_truth:
        if stacked is not None:
            path, depth = pred, np.asarray(stacked[index[stem]])
        else:
            path = pred / f"{stem}.npy"
            depth = load_depth_map(path)
        yield DepthSample(
            stem, _resized(path, depth, gt.shape, "bilinear"), gt, masks(stem, gt.shape) if masks else None
        )


def predicted_samples(
    predictor: Predictor,
    sequences: list[Frames],
    gt_dir: str | Path,
    masks: MaskFolder | None = None,
    *,
    progress: bool = True,
) -> Iterator[DepthSample]:
    """A model's depth of every frame that has ground truth ``gt_dir/<seq>/<stem>.npy``, the frames
    counted by a progress display (:mod:`vis_annotate.progress`) unless ``progress`` is False.

    Raises:
        FileNotFoundError: ``gt_dir`` is missing or holds the ground truth of none of the frames.
    """
    gt_dir = Path(gt_dir)
    if not gt_dir.is_dir():
        raise FileNotFoundError(f"{gt_dir}: ground truth folder not found")
    found = 0
    shown = Progress(sum(len(seq.stems) for seq in sequences), "predict depth", "frame", enabled=progress)
    for seq in sequences:
        for t, stem in enumerate(seq.stems):
            path = gt_dir / seq.name / f"{stem}.npy"
            if path.is_file():
                found += 1
                gt = load_depth_map(path)
                name = f"{seq.name}/{stem}"
                pred = _resized(path, predictor.depth(seq.read(t)), gt.shape, "bilinear")
                yield DepthSample(name, pred, gt, masks(name, gt.shape) if masks else None)
            shown.update()  # after the frame's work, so that the rate is its own
    shown.close()
    if not found:
        example = f"{sequences[0].name}/{sequences[0].stems[0]}.npy" if sequences else "<seq>/<stem>.npy"
        raise FileNotFoundError(f"{gt_dir}: no ground truth for any frame of the input (expected e.g. {example})")


def predicted_kitti_samples(
    predictor: Predictor, ground_truth: KittiGroundTruth, masks: MaskFolder | None = None
) -> Iterator[DepthSample]:
    """A model's depth of the split's KITTI raw images against their velodyne ground truth (the
    images counted by a progress display)."""
    from vis_annotate.progress import progress

    for stem, image, gt in progress(ground_truth, "predict depth", "image"):
        bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileNotFoundError(f"{image}: the image of {stem} is missing or unreadable")
        pred = resize_to(predictor.depth(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)), gt.shape, "bilinear")
        yield DepthSample(stem, pred, gt, masks(stem, gt.shape) if masks else None)


def depth_report(
    result: DepthEvaluation, *, protocol: Mapping[str, Any], missing: list[str] | None = None
) -> dict[str, Any]:
    """The JSON report of a depth evaluation.

    Top level: exactly the seven metrics, ``count`` (images evaluated) and ``skipped`` (images not
    evaluated: no valid ground truth, or files missing with ``--skip-missing``), and ``extra``:
    ``skipped_no_ground_truth`` and ``skipped_missing_files`` (stems), ``scale_ratio``
    (``median``, ``std`` of ``ratio / median``; null without median scaling), ``regions``
    (``background`` / ``objects``: the seven metrics and ``count`` of images; null without masks)
    and ``protocol`` (the settings used).
    """
    missing = missing or []
    regions = None
    if result.regions:
        regions = {
            region: {**result.regions.get(region, dict.fromkeys(METRICS)), "count": result.region_counts[region]}
            for region in REGIONS
        }
    scale = {"median": result.scale_median, "std": result.scale_std} if protocol.get("median_scaling") else None
    return {
        **result.metrics,
        "count": result.count,
        "skipped": len(result.skipped) + len(missing),
        "extra": {
            "skipped_no_ground_truth": list(result.skipped),
            "skipped_missing_files": list(missing),
            "scale_ratio": scale,
            "regions": regions,
            "protocol": dict(protocol),
        },
    }


def format_depth(report: Mapping[str, Any]) -> str:
    """A readable table of :func:`depth_report`'s report."""
    extra = report["extra"]
    lines = [
        "  ".join(f"{name:>8}" for name in METRICS),
        "  ".join(f"{report[name]:8.4f}" for name in METRICS),
        f"{report['count']} image(s) evaluated, {report['skipped']} skipped",
    ]
    if report["skipped"]:
        lines[-1] += (
            f" ({len(extra['skipped_no_ground_truth'])} without ground truth, "
            f"{len(extra['skipped_missing_files'])} with missing files)"
        )
    if extra["scale_ratio"]:
        ratio = extra["scale_ratio"]
        lines.append(f"median scaling: ratios' median {ratio['median']:.4g}, std {ratio['std']:.4g} (relative)")
    if extra["regions"]:
        parts = []
        for region, values in extra["regions"].items():
            value = "n/a" if values["abs_rel"] is None else f"{values['abs_rel']:.4f}"
            parts.append(f"{region} {value} ({values['count']} image(s))")
        lines.append("abs_rel by region: " + ", ".join(parts))
    return "\n".join(lines)


def pose_pairs(pred: str | Path, gt: str | Path) -> list[tuple[str, Path, Path]]:
    """Pair predicted and ground-truth pose files: two files, or two folders of ``<sequence>.txt``.

    Every predicted sequence needs its ground truth; ground truth without a prediction is left out.

    Returns:
        ``(sequence, pred file, gt file)`` sorted by sequence.
    """
    pred, gt = Path(pred), Path(gt)
    for name, path in (("predicted poses", pred), ("ground-truth poses", gt)):
        if not path.exists():
            raise FileNotFoundError(f"{path}: {name} not found")
    if pred.is_file() and gt.is_file():
        return [(gt.stem, pred, gt)]
    if not (pred.is_dir() and gt.is_dir()):
        raise UserError(f"--pred {pred} and --gt {gt}: give two pose files or two folders of <sequence>.txt")
    pairs = [(path.stem, path, gt / path.name) for path in sorted(pred.glob("*.txt"))]
    if not pairs:
        raise UserError(f"{pred}: no <sequence>.txt pose files")
    for _, pred_path, gt_path in pairs:
        if not gt_path.is_file():
            raise FileNotFoundError(f"{gt_path}: missing, the ground truth of {pred_path}")
    return pairs


def evaluate_poses(pairs: list[tuple[str, Path, Path]], **options: Any) -> dict[str, TrajectoryEvaluation]:
    """Evaluate each ``(sequence, pred file, gt file)`` with :func:`~insta_dm.odometry.evaluate_trajectory` options."""
    results = {}
    for sequence, pred_path, gt_path in pairs:
        gt, pred = read_poses(gt_path), read_poses(pred_path)
        try:
            results[sequence] = evaluate_trajectory(gt, pred, **options)
        except ValueError as e:
            raise UserError(f"{pred_path} against {gt_path}: {e}") from None
    return results


def _trajectory_fields(result: TrajectoryEvaluation) -> dict[str, Any]:
    return {
        "ate": result.ate,
        "ate_std": result.ate_std,
        "t_err": result.t_err,
        "r_err": result.r_err,
        "frames": result.frames,
        "snippets": len(result.snippet_errors),
        "segments": len(result.segment_errors),
    }


def pose_report(results: Mapping[str, TrajectoryEvaluation], *, protocol: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON report of a trajectory evaluation.

    The pooled ``ate``, ``ate_std`` (snippet ATE, the ground truth's unit), ``t_err`` (%), ``r_err``
    (deg / 100 m; both null without a segment), ``frames``, ``snippets``, ``segments``; ``sequences``:
    the same plus ``scale`` per sequence; ``protocol``: the settings used.
    """
    pooled = TrajectoryEvaluation.pooled(list(results.values()))
    return {
        **_trajectory_fields(pooled),
        "sequences": {name: {**_trajectory_fields(r), "scale": r.scale} for name, r in results.items()},
        "protocol": dict(protocol),
    }


def format_poses(report: Mapping[str, Any]) -> str:
    """A readable table of :func:`pose_report`'s report, one row per sequence and the pooled one."""

    def cell(value: float | None) -> str:
        return f"{'n/a':>8}" if value is None else f"{value:8.4f}"

    rows = [f"{'sequence':>10}  {'ATE':>8}  {'ATE std':>8}  {'t_err %':>8}  {'r_err':>8}  {'frames':>6}"]
    entries = list(report["sequences"].items())
    if len(entries) > 1:
        entries.append(("all", report))
    for name, values in entries:
        cells = "  ".join(cell(values[key]) for key in ("ate", "ate_std", "t_err", "r_err"))
        rows.append(f"{name:>10}  {cells}  {values['frames']:6d}")
    rows.append(
        f"ATE: {report['protocol']['snippet_length']}-frame snippets (SfMLearner); t_err: % of the path, "
        "r_err: deg / 100 m (KITTI devkit, n/a on paths shorter than the shortest segment)"
    )
    return "\n".join(rows)
