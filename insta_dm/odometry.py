"""Trajectory metrics: SfMLearner's 5-frame snippet ATE and the KITTI odometry devkit's t_err / r_err.

Trajectories are ``[N, 4, 4]`` poses ``T_w_c``: pose ``t`` maps points in camera ``t``'s coordinates
into the world frame (in KITTI odometry files, camera 0's). Both metrics only use poses relative
to a trajectory's own frames, so the world frame of the prediction may differ from the ground truth's.

* **ATE** (Zhou et al., SfMLearner, and every monocular paper after it): for every window of
  ``snippet_length`` consecutive frames, both snippets are re-based on their first frame, the
  predicted positions are scaled by the least-squares factor ``sum(gt . pred) / sum(pred . pred)``,
  and the snippet's error is ``sqrt(sum ||scaled pred - gt||^2) / snippet_length``, SfMLearner's
  normalisation (the position RMSE divided by ``sqrt(snippet_length)``), kept so the numbers compare
  with published tables; the reported ATE is the mean (and std) over snippets. Unlike
  monodepth2's ``evaluate_pose.py`` we use only full snippets (``N - snippet_length + 1`` of them),
  not the shorter ones at the end of the sequence.
* **t_err / r_err** (KITTI devkit ``evaluate_odometry.cpp``): from every 10th frame, for each
  segment length of 100, 200, ..., 800 m of ground-truth path, the segment ends at the first frame
  farther than that length along the path; its error is ``inv(T_pred_delta) T_gt_delta``, whose
  translation norm and rotation angle are divided by the nominal length. ``t_err`` is their mean in
  %, ``r_err`` in deg / 100 m. For monocular predictions the whole trajectory is first scaled by
  the least-squares factor on its positions (``align="scale"``, as kitti-odom-eval and
  SC-SfMLearner do; both trajectories re-based on their first frame).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from vis_annotate.errors import UserError

__all__ = [
    "SEGMENT_LENGTHS",
    "SEGMENT_STEP",
    "read_poses",
    "write_poses",
    "snippet_ate",
    "segment_errors",
    "TrajectoryEvaluation",
    "evaluate_trajectory",
]

#: The devkit's segment lengths along the ground-truth path, metres.
SEGMENT_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
#: The devkit starts a segment at every 10th frame.
SEGMENT_STEP = 10

Align = Literal["scale", "none"]


def read_poses(path: str | Path) -> np.ndarray:
    """Read a KITTI odometry pose file.

    Args:
        path: one pose a line, the first three rows of ``T_w_c`` as 12 numbers, row-major.

    Returns:
        ``[N, 4, 4]`` float64 poses ``T_w_c``.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a line does not hold 12 finite numbers, or the file has no pose (naming the line).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: pose file not found")
    lines = path.read_text().rstrip().splitlines()
    poses = np.tile(np.eye(4), (len(lines), 1, 1))
    for number, line in enumerate(lines, 1):
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            values = []
        if len(values) != 12 or not np.isfinite(values).all():
            raise UserError(f"{path} line {number}: expected 12 numbers (3x4 pose, row-major), got {line.strip()!r}")
        poses[number - 1, :3] = np.reshape(values, (3, 4))
    if not len(poses):
        raise UserError(f"{path}: no pose in the file")
    return poses


def write_poses(path: str | Path, poses: np.ndarray) -> None:
    """Write poses ``T_w_c`` ``[N, 4, 4]`` (or ``[N, 3, 4]``) as a KITTI odometry pose file."""
    rows = np.asarray(poses)[:, :3, :4].reshape(len(poses), 12)
    Path(path).write_text("".join(" ".join(f"{v:.10g}" for v in row) + "\n" for row in rows))


def _check_trajectories(gt: np.ndarray, pred: np.ndarray) -> None:
    for name, poses in (("gt", gt), ("pred", pred)):
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise UserError(f"{name}: expected poses [N, 4, 4], got {list(poses.shape)}")
    if len(gt) != len(pred):
        raise UserError(f"the trajectories differ in length: {len(gt)} ground-truth and {len(pred)} predicted poses")


def _invert(T: np.ndarray) -> np.ndarray:
    """The SE(3) inverse ``[R^T, -R^T t]`` of ``[..., 4, 4]`` poses."""
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    inverse = np.zeros_like(T)
    inverse[..., :3, :3] = R_t
    inverse[..., :3, 3] = -(R_t @ T[..., :3, 3:])[..., 0]
    inverse[..., 3, 3] = 1
    return inverse


def _relative(poses: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """``[..., 4, 4]`` ``T_first_last = inv(T_w_first) T_w_last`` for index arrays ``first``, ``last``."""
    return _invert(poses[first]) @ poses[last]


def _scale(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> np.ndarray:
    """Least-squares scale of predicted positions onto ground truth over the last two axes ``[..., N, 3]``."""
    return np.sum(gt_xyz * pred_xyz, axis=(-2, -1)) / np.maximum(np.sum(pred_xyz**2, axis=(-2, -1)), 1e-12)


def snippet_ate(gt: np.ndarray, pred: np.ndarray, snippet_length: int = 5) -> np.ndarray:
    """SfMLearner's ATE of every snippet of consecutive frames (module docstring).

    Args:
        gt: ``[N, 4, 4]`` ground-truth poses ``T_w_c``.
        pred: ``[N, 4, 4]`` predicted poses ``T_w_c`` (any scale, any world frame).
        snippet_length: frames per snippet (5 in the protocol).

    Returns:
        ``[N - snippet_length + 1]`` per-snippet errors ``sqrt(sum ||s pred - gt||^2) / snippet_length``,
        in the ground truth's unit.
    """
    _check_trajectories(gt, pred)
    if not 2 <= snippet_length <= len(gt):
        raise UserError(f"snippet_length must be in [2, {len(gt)}] (the number of poses), got {snippet_length}")
    first = np.arange(len(gt) - snippet_length + 1)[:, None]
    window = first + np.arange(snippet_length)
    gt_xyz = _relative(gt, first, window)[..., :3, 3]
    pred_xyz = _relative(pred, first, window)[..., :3, 3]
    error = _scale(gt_xyz, pred_xyz)[:, None, None] * pred_xyz - gt_xyz
    return np.sqrt(np.sum(error**2, axis=(1, 2))) / snippet_length


def segment_errors(
    gt: np.ndarray,
    pred: np.ndarray,
    lengths: Sequence[float] = SEGMENT_LENGTHS,
    step: int = SEGMENT_STEP,
) -> np.ndarray:
    """The KITTI devkit's per-segment errors (module docstring); no scale alignment here.

    Args:
        gt: ``[N, 4, 4]`` ground-truth poses ``T_w_c``, metres.
        pred: ``[N, 4, 4]`` predicted poses ``T_w_c`` in the same unit.
        lengths: segment lengths along the ground-truth path, metres.
        step: a segment starts at every ``step``-th frame.

    Returns:
        ``[M, 2]`` per segment: translation error per metre (unitless) and rotation error in rad per metre.
        ``M = 0`` when the path is shorter than every length.
    """
    _check_trajectories(gt, pred)
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    distance = np.concatenate([[0.0], np.cumsum(steps)])
    firsts = np.arange(0, len(gt), step)
    rows = []
    for length in lengths:
        # The first frame strictly farther than `length` along the path.
        lasts = np.searchsorted(distance, distance[firsts] + length, side="right")
        ok = lasts < len(gt)
        first, last = firsts[ok], lasts[ok]
        error = _invert(_relative(pred, first, last)) @ _relative(gt, first, last)
        cos_angle = np.clip((np.trace(error[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
        rows.append(np.stack([np.linalg.norm(error[:, :3, 3], axis=1), np.arccos(cos_angle)], 1) / length)
    return np.concatenate(rows) if rows else np.zeros((0, 2))


@dataclass
class TrajectoryEvaluation:
    """Errors of one trajectory (or of several pooled, :meth:`pooled`).

    Attributes:
        frames: number of poses.
        snippet_errors: ``[S]`` per-snippet ATE (:func:`snippet_ate`).
        segment_errors: ``[M, 2]`` per-segment translation (per metre) and rotation (rad per metre) errors.
        scale: the factor the prediction was scaled by before the segment errors (1 without alignment,
            None for pooled sequences).
    """

    frames: int
    snippet_errors: np.ndarray
    segment_errors: np.ndarray
    scale: float | None = 1.0

    @property
    def ate(self) -> float:
        """Mean snippet ATE."""
        return float(np.mean(self.snippet_errors))

    @property
    def ate_std(self) -> float:
        """Standard deviation of the snippet ATE (the ``+-`` of the published tables)."""
        return float(np.std(self.snippet_errors))

    @property
    def t_err(self) -> float | None:
        """Mean translational error in %, None without a segment."""
        return float(100 * np.mean(self.segment_errors[:, 0])) if len(self.segment_errors) else None

    @property
    def r_err(self) -> float | None:
        """Mean rotational error in deg / 100 m, None without a segment."""
        return float(100 * math.degrees(np.mean(self.segment_errors[:, 1]))) if len(self.segment_errors) else None

    @classmethod
    def pooled(cls, results: Sequence[TrajectoryEvaluation]) -> TrajectoryEvaluation:
        """All snippets and segments of several sequences together (the devkit's overall numbers)."""
        return cls(
            frames=sum(r.frames for r in results),
            snippet_errors=np.concatenate([r.snippet_errors for r in results]),
            segment_errors=np.concatenate([r.segment_errors for r in results]),
            scale=None,
        )


def evaluate_trajectory(
    gt: np.ndarray,
    pred: np.ndarray,
    *,
    align: Align = "scale",
    snippet_length: int = 5,
    lengths: Sequence[float] = SEGMENT_LENGTHS,
    step: int = SEGMENT_STEP,
) -> TrajectoryEvaluation:
    """Snippet ATE and segment errors of a predicted trajectory.

    Args:
        gt: ``[N, 4, 4]`` ground-truth poses ``T_w_c``, metres.
        pred: ``[N, 4, 4]`` predicted poses ``T_w_c``.
        align: ``"scale"``: scale the whole prediction by the least-squares factor on its positions
            (both re-based on their first frame) before the segment errors (monocular models);
            ``"none"``: take it as metric. The snippet ATE always aligns each snippet's scale.
        snippet_length: frames per ATE snippet.
        lengths: segment lengths, metres.
        step: frames between segment starts.

    Returns:
        The trajectory's errors.

    Raises:
        ValueError: the trajectories differ in length, are shorter than a snippet, or an option is unknown.
    """
    if align not in ("scale", "none"):
        raise UserError(f"align: expected 'scale' or 'none', got {align!r}")
    snippets = snippet_ate(gt, pred, snippet_length)
    gt, pred = _invert(gt[0]) @ gt, _invert(pred[0]) @ pred
    scale = float(_scale(gt[:, :3, 3], pred[:, :3, 3])) if align == "scale" else 1.0
    pred[:, :3, 3] *= scale
    return TrajectoryEvaluation(len(gt), snippets, segment_errors(gt, pred, lengths, step), scale)
