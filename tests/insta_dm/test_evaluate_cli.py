"""``insta-dm evaluate depth | pose`` end to end on files, against an independent reading of the protocol."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from kitti_raw import DRIVE, write_calibration, write_scan, write_split

from insta_dm.cli import main
from insta_dm.odometry import write_poses

SEVEN = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def invoke(*args: str | Path):
    return CliRunner().invoke(main, [str(a) for a in args])


def invoke_json(*args: str | Path) -> dict:
    result = invoke(*args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def one_line_error(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def reference_metrics(preds: list[np.ndarray], gts: list[np.ndarray]) -> np.ndarray:
    """The protocol as its description reads, written apart from insta_dm.metrics."""
    rows = []
    for pred, gt in zip(preds, gts):
        keep = (gt > 1e-3) & (gt < 80)
        if keep.sum() == 0:
            continue
        g, p = gt[keep].astype(np.float64), pred[keep].astype(np.float64)
        p = np.clip(p * np.median(g) / np.median(p), 1e-3, 80)
        thresh = np.maximum(g / p, p / g)
        rows.append(
            [
                np.mean(np.abs(g - p) / g),
                np.mean((g - p) ** 2 / g),
                np.sqrt(np.mean((g - p) ** 2)),
                np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)),
                np.mean(thresh < 1.25),
                np.mean(thresh < 1.25**2),
                np.mean(thresh < 1.25**3),
            ]
        )
    return np.mean(rows, axis=0)


def random_maps(tmp_path: Path, seed: int = 0) -> tuple[Path, Path, list[np.ndarray], list[np.ndarray]]:
    """Sparse ground truth (5 % of pixels, up to 100 m so some fall out of range) and noisy predictions,
    in nested folders, one image without any ground truth."""
    rng = np.random.default_rng(seed)
    preds, gts = [], []
    for i, (h, w) in enumerate([(24, 80), (30, 64), (16, 40), (24, 80), (12, 30)]):
        gt = rng.uniform(0.5, 100, (h, w)).astype(np.float32) * (rng.random((h, w)) < 0.05)
        if i == 2:
            gt[:] = 0
        pred = (gt * rng.lognormal(0.3, 0.2, (h, w)) + rng.uniform(0.01, 1, (h, w))).astype(np.float32)
        for root, array in (("pred", pred), ("gt", gt)):
            path = tmp_path / root / f"seq{i % 2}" / f"{i:06d}.npy"
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, array)
        preds.append(pred)
        gts.append(gt)
    return tmp_path / "pred", tmp_path / "gt", preds, gts


def test_depth_json_matches_an_independent_implementation(tmp_path):
    pred_dir, gt_dir, preds, gts = random_maps(tmp_path)
    report = invoke_json("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir)
    assert set(report) == {*SEVEN, "count", "skipped", "extra"}
    np.testing.assert_allclose([report[name] for name in SEVEN], reference_metrics(preds, gts), rtol=1e-6, atol=1e-6)
    assert report["count"] == 4 and report["skipped"] == 1
    assert report["extra"]["skipped_no_ground_truth"] == ["seq0/000002"]
    assert report["extra"]["regions"] is None
    assert report["extra"]["protocol"] == {"median_scaling": True, "crop": "none", "min_depth": 1e-3, "max_depth": 80}
    assert set(report["extra"]["scale_ratio"]) == {"median", "std"}


def test_depth_table_and_metric_options(tmp_path):
    pred_dir, gt_dir, *_ = random_maps(tmp_path, seed=1)
    result = invoke("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir)
    assert result.exit_code == 0, result.output
    header, values, counts, scaling = result.output.splitlines()
    assert header.split() == list(SEVEN) and len(values.split()) == 7
    assert counts.startswith("4 image(s) evaluated, 1 skipped") and scaling.startswith("median scaling")
    metric = invoke_json("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir, "--no-median-scaling")
    assert metric["extra"]["scale_ratio"] is None
    assert metric["abs_rel"] != pytest.approx(
        invoke_json("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir)["abs_rel"]
    )


def test_predictions_are_resized_to_the_ground_truth(tmp_path):
    rng = np.random.default_rng(2)
    gt = rng.uniform(1, 50, (20, 40)).astype(np.float32)
    for name, shape in (("full", (20, 40)), ("half", (10, 20))):
        (tmp_path / name).mkdir()
        np.save(tmp_path / name / "f.npy", np.full(shape, 3.0, np.float32))
    (tmp_path / "gt").mkdir()
    np.save(tmp_path / "gt" / "f.npy", gt)
    full = invoke_json("evaluate", "depth", "--pred", tmp_path / "full", "--gt", tmp_path / "gt")
    half = invoke_json("evaluate", "depth", "--pred", tmp_path / "half", "--gt", tmp_path / "gt")
    assert full == half and full["abs_rel"] > 0.1


def test_masks_of_a_vis_annotate_dataset_split_the_error(tmp_path):
    (tmp_path / "gt").mkdir()
    np.save(tmp_path / "gt" / "f.npy", np.full((20, 40), 10.0, np.float32))
    pred = np.full((20, 40), 3.0, np.float32)
    pred[4:8, 8:12] = 6.0
    (tmp_path / "pred").mkdir()
    np.save(tmp_path / "pred" / "f.npy", pred)
    # The dataset's instance map (class 1, track 2) over the object.
    dataset = tmp_path / "dataset"
    (dataset / "image").mkdir(parents=True)
    (dataset / "instances").mkdir()
    ids = np.zeros((20, 40), np.uint16)
    ids[4:8, 8:12] = 1002
    cv2.imwrite(str(dataset / "instances" / "f.png"), ids)
    args = ("evaluate", "depth", "--pred", tmp_path / "pred", "--gt", tmp_path / "gt", "--masks", dataset)
    report = invoke_json(*args)
    # Median scaling by 10 / 3: the background is exact, the object 20 against 10.
    regions = report["extra"]["regions"]
    assert regions["background"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert regions["objects"]["abs_rel"] == pytest.approx(1.0)
    assert regions["background"]["count"] == regions["objects"]["count"] == 1
    assert report["abs_rel"] == pytest.approx(16 / 800)
    assert "abs_rel by region: background 0.0000 (1 image(s)), objects 1.0000 (1 image(s))" in invoke(*args).output


def test_depth_input_errors_are_one_line(tmp_path):
    pred_dir, gt_dir, *_ = random_maps(tmp_path)
    (gt_dir / "seq1" / "000003.npy").unlink()
    one_line_error(invoke("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir), "seq1/000003.npy: missing")
    np.save(gt_dir / "seq1" / "000003.npy", np.ones((80, 24), np.float32))  # transposed against the prediction
    one_line_error(
        invoke("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir),
        "pred/seq1/000003.npy: a [24, 80] map cannot be resized to [80, 24]",
    )
    (pred_dir / "seq1" / "000003.npy").write_text("not numpy")
    one_line_error(invoke("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir), "000003.npy: not a .npy file")
    one_line_error(invoke("evaluate", "depth", "--pred", pred_dir), "give either --gt DIR or --kitti-raw ROOT")
    one_line_error(invoke("evaluate", "depth", "--pred", tmp_path / "nope", "--gt", gt_dir), "nope: predictions folder")
    (tmp_path / "masks").mkdir()
    one_line_error(
        invoke("evaluate", "depth", "--pred", pred_dir, "--gt", gt_dir, "--masks", tmp_path / "masks"),
        "no mask for seq0/000000",
    )


def kitti_root(tmp_path: Path, frames: list[str]) -> tuple[Path, Path]:
    """A KITTI raw root with the hand-made scan for ``frames`` and a split file of frames 69, 71, 70."""
    root = tmp_path / "kitti"
    write_calibration(root)
    for frame in frames:
        write_scan(root, frame)
    return root, write_split(tmp_path / "split.txt", ["0000000069", "0000000071", "0000000070"])


def test_kitti_raw_ground_truth_with_garg_crop(tmp_path):
    root, split = kitti_root(tmp_path, ["0000000069", "0000000070", "0000000071"])
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    for frame in ("0000000069", "0000000070", "0000000071"):
        np.save(pred_dir / f"{DRIVE}_{frame}.npy", np.full((20, 50), 3.0, np.float32))
    args = ("evaluate", "depth", "--kitti-raw", root, "--split-file", split, "--pred", pred_dir)
    # The Garg crop of 40 x 100 keeps rows 16..38 and columns 3..95: the points of depth 10.5 and 5.5.
    # Median scaling makes the constant prediction 8.
    report = invoke_json(*args)
    assert report["count"] == 3 and report["extra"]["protocol"]["crop"] == "garg"
    assert report["abs_rel"] == pytest.approx((2.5 / 10.5 + 2.5 / 5.5) / 2)
    assert report["rmse"] == pytest.approx(2.5)
    # Without the crop, 4 points (10.5 three times, 5.5) and a prediction of 10.5.
    assert invoke_json(*args, "--crop", "none")["abs_rel"] == pytest.approx((5 / 5.5) / 4)

    stacked = tmp_path / "predictions.npy"
    np.save(stacked, np.full((3, 20, 50), 3.0, np.float32))
    report_stacked = invoke_json("evaluate", "depth", "--kitti-raw", root, "--split-file", split, "--pred", stacked)
    assert report_stacked["abs_rel"] == pytest.approx(report["abs_rel"])
    np.save(stacked, np.full((2, 20, 50), 3.0, np.float32))
    one_line_error(invoke("evaluate", "depth", "--kitti-raw", root, "--split-file", split, "--pred", stacked), "N = 3")


def test_kitti_raw_missing_frames(tmp_path):
    root, split = kitti_root(tmp_path, ["0000000069", "0000000070"])
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    np.save(pred_dir / f"{DRIVE}_0000000069.npy", np.ones((40, 100), np.float32))
    args = ("evaluate", "depth", "--kitti-raw", root, "--split-file", split, "--pred", pred_dir)
    one_line_error(invoke(*args), "0000000071.bin: velodyne scan not found", "0000000071")
    one_line_error(invoke(*args, "--skip-missing"), f"{DRIVE}_0000000070.npy: not found")
    np.save(pred_dir / f"{DRIVE}_0000000070.npy", np.ones((40, 100), np.float32))
    report = invoke_json(*args, "--skip-missing")
    assert report["count"] == 2 and report["skipped"] == 1
    assert report["extra"]["skipped_missing_files"] == [f"{DRIVE}_0000000071"]
    assert "1 with missing files" in invoke(*args, "--skip-missing").output


def test_pose_folders_pooled_and_per_sequence(tmp_path):
    for name, n in (("09", 30), ("10", 12)):
        t = np.arange(n)
        gt = np.tile(np.eye(4), (n, 1, 1))
        gt[:, :3, 3] = np.stack([np.sin(0.3 * t), 0 * t, 1.2 * t], 1)
        pred = gt.copy()
        pred[:, :3, 3] *= 0.1
        pred[n // 2 :, 0, 3] += 0.05  # a sideways jump in the middle
        (tmp_path / "gt").mkdir(exist_ok=True)
        (tmp_path / "pred").mkdir(exist_ok=True)
        write_poses(tmp_path / "gt" / f"{name}.txt", gt)
        write_poses(tmp_path / "pred" / f"{name}.txt", pred)
    write_poses(tmp_path / "gt" / "11.txt", np.tile(np.eye(4), (5, 1, 1)))  # no prediction: not evaluated
    report = invoke_json(
        "evaluate", "pose", "--pred", tmp_path / "pred", "--gt", tmp_path / "gt", "--segment-lengths", "10,20"
    )
    assert set(report["sequences"]) == {"09", "10"}
    assert report["frames"] == 42 and report["snippets"] == 26 + 8
    assert report["sequences"]["09"]["scale"] == pytest.approx(10, rel=0.01)
    assert report["ate"] > 0 and report["t_err"] > 0 and report["r_err"] == pytest.approx(0, abs=1e-6)
    # Snippets away from the jump are exact: the pooled mean is the snippets' mean.
    per_sequence = [report["sequences"][s] for s in ("09", "10")]
    assert report["ate"] == pytest.approx(sum(s["ate"] * s["snippets"] for s in per_sequence) / report["snippets"])
    table = invoke("evaluate", "pose", "--pred", tmp_path / "pred", "--gt", tmp_path / "gt").output.splitlines()
    assert [row.split()[0] for row in table[1:4]] == ["09", "10", "all"]
    assert "n/a" in table[1]  # 36 m of path: shorter than the devkit's 100 m segments


def test_pose_errors_are_one_line(tmp_path):
    write_poses(tmp_path / "gt.txt", np.tile(np.eye(4), (6, 1, 1)))
    (tmp_path / "pred.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3 + "1 0 0\n")
    one_line_error(
        invoke("evaluate", "pose", "--pred", tmp_path / "pred.txt", "--gt", tmp_path / "gt.txt"), "pred.txt line 4"
    )
    write_poses(tmp_path / "pred.txt", np.tile(np.eye(4), (5, 1, 1)))
    one_line_error(
        invoke("evaluate", "pose", "--pred", tmp_path / "pred.txt", "--gt", tmp_path / "gt.txt"),
        "6 ground-truth and 5 predicted",
    )
    one_line_error(
        invoke("evaluate", "pose", "--pred", tmp_path / "pred.txt", "--gt", tmp_path), "two pose files or two folders"
    )
    one_line_error(
        invoke(
            "evaluate", "pose", "--pred", tmp_path / "pred.txt", "--gt", tmp_path / "gt.txt", "--segment-lengths", "a"
        ),
        "--segment-lengths",
    )
    assert math.isfinite(
        invoke_json("evaluate", "pose", "--pred", tmp_path / "gt.txt", "--gt", tmp_path / "gt.txt")["ate"]
    )
