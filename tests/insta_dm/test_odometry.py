"""Trajectory metrics on trajectories whose errors are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from insta_dm.odometry import evaluate_trajectory, read_poses, segment_errors, snippet_ate, write_poses


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def trajectory(positions: np.ndarray, rotations: np.ndarray | None = None) -> np.ndarray:
    """``[N, 4, 4]`` poses T_w_c from ``[N, 3]`` positions and ``[N, 3, 3]`` rotations (identity by default)."""
    poses = np.tile(np.eye(4), (len(positions), 1, 1))
    poses[:, :3, 3] = positions
    if rotations is not None:
        poses[:, :3, :3] = rotations
    return poses


def straight(n: int, step: float = 1.0) -> np.ndarray:
    """``n`` poses driving along z at ``step`` metres a frame."""
    return trajectory(np.stack([np.zeros(n), np.zeros(n), step * np.arange(n)], 1))


def curvy(n: int = 30) -> np.ndarray:
    """A turning, climbing trajectory with camera rotations, in a world frame that is not camera 0's."""
    t = np.arange(n)
    positions = np.stack([np.sin(0.2 * t) * 5, 0.1 * t, 1.3 * t], 1)
    world = trajectory(np.array([[3.0, -2.0, 7.0]]), rot_y(0.7)[None])[0]
    return world @ trajectory(positions, np.stack([rot_y(0.05 * k) for k in t]))


def test_pose_file_round_trip_and_errors(tmp_path):
    poses = curvy(7)
    write_poses(tmp_path / "09.txt", poses)
    assert len((tmp_path / "09.txt").read_text().splitlines()) == 7
    np.testing.assert_allclose(read_poses(tmp_path / "09.txt"), poses, atol=1e-8)
    (tmp_path / "bad.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"bad.txt line 2: expected 12 numbers .*got '1 0 0 0 0 1 0 0 0 0 1'"):
        read_poses(tmp_path / "bad.txt")
    (tmp_path / "text.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 x\n")
    with pytest.raises(ValueError, match=r"text.txt line 1: expected 12 numbers"):
        read_poses(tmp_path / "text.txt")
    with pytest.raises(FileNotFoundError, match="none.txt: pose file not found"):
        read_poses(tmp_path / "none.txt")


def test_ate_is_zero_for_a_scaled_copy_in_another_world_frame():
    gt = curvy()
    pred = gt.copy()
    pred[:, :3, 3] *= 0.37  # monocular scale
    pred = trajectory(np.array([[-4.0, 1.0, 0.5]]), rot_y(-1.1)[None])[0] @ pred
    errors = snippet_ate(gt, pred)
    assert errors.shape == (30 - 4,)
    np.testing.assert_allclose(errors, 0.0, atol=1e-10)


def test_ate_of_a_known_lateral_error():
    gt = straight(5)
    pred = gt.copy()
    pred[4, 0, 3] = math.sqrt(30)  # the last frame off sideways by sqrt(30) m
    # One snippet: sum |gt|^2 = 0 + 1 + 4 + 9 + 16 = 30, gt . pred = 30, |pred|^2 = 60 -> scale 1/2;
    # errors (0, 0, -k/2) for k < 4 and (sqrt(30)/2, 0, -2): sum of squares 30/4 + 30/4 = 15.
    np.testing.assert_allclose(snippet_ate(gt, pred), [math.sqrt(15) / 5])


def test_ate_snippets_are_rebased_on_their_first_frame():
    # A prediction that turns by 90 degrees once, between frames 2 and 3, and then drives on in the new direction.
    gt = straight(8)
    rotations = np.stack([np.eye(3)] * 3 + [rot_y(math.pi / 2)] * 5)
    positions = np.concatenate([gt[:3, :3, 3], gt[2, :3, 3] + np.outer(np.arange(1, 6), [1.0, 0, 0])])
    pred = trajectory(positions, rotations)
    errors = snippet_ate(gt, pred)
    # Snippets starting at 3 (frames 3..7, all after the turn) are straight in their own first frame's axes.
    np.testing.assert_allclose(errors[3:], 0.0, atol=1e-12)
    assert (errors[:3] > 0.1).all()


def test_translation_error_of_a_known_scale_drift():
    gt = straight(141, step=1.5)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.02
    # 100 m segments end 67 frames on (100.5 m), 200 m ones 134 frames on (201 m); both 2 % of 1.005 x the length.
    # Starts every 10th frame: 0..70 for 100 m (8 segments), 0 for 200 m (1).
    errors = segment_errors(gt, pred, lengths=(100.0, 200.0))
    assert errors.shape == (9, 2)
    np.testing.assert_allclose(errors[:, 0], 0.02 * 1.005)
    np.testing.assert_allclose(errors[:, 1], 0.0, atol=1e-12)
    result = evaluate_trajectory(gt, pred, align="none", lengths=(100.0, 200.0))
    assert result.t_err == pytest.approx(2.01) and result.r_err == pytest.approx(0.0, abs=1e-9)
    assert evaluate_trajectory(gt, pred, align="scale", lengths=(100.0, 200.0)).t_err == pytest.approx(0.0, abs=1e-9)
    # At 1 m a frame a 100 m segment ends at the first frame strictly farther, 101 m on.
    gt = straight(141)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.02
    np.testing.assert_allclose(segment_errors(gt, pred, lengths=(100.0,))[:, 0], [0.02 * 1.01] * 4)


def test_rotation_error_of_a_known_heading_drift():
    gt = straight(141, step=1.5)
    omega = 1e-3  # rad a frame
    pred = trajectory(gt[:, :3, 3], np.stack([rot_y(omega * k) for k in range(141)]))
    # Each 100 m segment spans 67 frames: rotation error 67 omega rad per 100 m.
    result = evaluate_trajectory(gt, pred, lengths=(100.0,))
    assert len(result.segment_errors) == 8
    assert result.r_err == pytest.approx(math.degrees(67 * omega))
    # The devkit's error inv(dT_pred) dT_gt, dT_pred = [Ry(67 w), Ry(-f w) d], dT_gt = [I, d], d = (0, 0, 100.5):
    # its translation Ry(-67 w) (d - Ry(-f w) d) has norm 2 |d| sin(f w / 2) for a segment from frame f.
    expected = [2 * 100.5 * math.sin(f * omega / 2) / 100 for f in range(0, 80, 10)]
    assert result.t_err == pytest.approx(100 * np.mean(expected))


def test_short_paths_have_no_segments_and_mismatches_are_errors():
    result = evaluate_trajectory(straight(20), straight(20, step=0.5))
    assert result.t_err is None and result.r_err is None and len(result.segment_errors) == 0
    assert result.scale == pytest.approx(2.0)
    assert result.ate == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="differ in length: 20 ground-truth and 19 predicted"):
        evaluate_trajectory(straight(20), straight(19))
    with pytest.raises(ValueError, match="snippet_length must be in"):
        snippet_ate(straight(3), straight(3))
