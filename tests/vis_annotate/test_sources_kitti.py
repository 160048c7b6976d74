"""KITTI raw as downloaded: layout, calibration, intrinsics, static frames, Eigen test drives, end to end."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from source_trees import P_RECT_02, P_RECT_03, box_detections, calibration_text, kitti_K, write_kitti_raw

from insta_dm.kitti import EIGEN_TEST_FILES, read_split_file
from vis_annotate.cli import main
from vis_annotate.run.runner import STATE
from vis_annotate.sources import EIGEN_TEST_DRIVES, FolderSource, KittiRawSource, StaticFrameRule, build_source
from vis_annotate.sources.kitti import eigen_test_sequences, read_calibration, rectified_intrinsics
from vis_annotate.writers.split import read_split, split_sequences

TRAIN_DRIVE = "2011_09_26_drive_0001_sync"
TEST_DRIVE = "2011_09_26_drive_0002_sync"  # an Eigen test drive
# Background offsets in source pixels: 30 px is 20 px at 832 wide, past the static threshold
# (1 % of the 832x256 diagonal, 8.7 px); frame 2 of the first drive does not move.
DRIVES = {TRAIN_DRIVE: [0, 30, 30, 60], TEST_DRIVE: [0, 30, 60]}


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti_raw")
    write_kitti_raw(root, DRIVES)
    return root


def test_each_camera_of_each_drive_is_a_sequence_with_10_digit_stems(raw):
    src = build_source("kitti", raw)
    assert isinstance(src, KittiRawSource)
    assert src.names() == [f"{d}_{c}" for d in sorted(DRIVES) for c in ("02", "03")]
    seq = src.sequence(f"{TEST_DRIVE}_03")
    assert seq.stems == ["0000000000", "0000000001", "0000000002"]
    assert seq.frame_names[0] == "0000000000.png"
    assert seq.describe(2).endswith(f"2011_09_26/{TEST_DRIVE}/image_03/data/0000000002.png")
    assert build_source("kitti", raw, camera="03").names() == [f"{d}_03" for d in sorted(DRIVES)]


def test_intrinsics_are_p_rect_rescaled_about_pixel_centres(raw):
    src = build_source("kitti", raw, height=256, width=832)
    for cam, P in (("02", P_RECT_02), ("03", P_RECT_03)):
        seq = src.sequence(f"{TEST_DRIVE}_{cam}")
        K, guessed = seq.intrinsics()
        assert not guessed
        np.testing.assert_allclose(K, kitti_K(P), rtol=0, atol=1e-9)
        assert seq.read(0).shape == (256, 832, 3)
    # At the source size, K is P_rect[:, :3] itself.
    np.testing.assert_allclose(
        build_source("kitti", raw).sequence(f"{TEST_DRIVE}_02").intrinsics()[0], P_RECT_02[:, :3]
    )


def test_a_date_folder_is_a_root_too(raw):
    src = build_source("kitti", raw / "2011_09_26")
    assert isinstance(src, KittiRawSource) and len(src.names()) == 4


def test_calibration_parsing_skips_the_date_and_reads_every_matrix(tmp_path):
    path = tmp_path / "calib_cam_to_cam.txt"
    path.write_text(calibration_text({"02": P_RECT_02, "03": P_RECT_03}))
    calib = read_calibration(path)
    assert "calib_time" not in calib and calib["corner_dist"][0] == pytest.approx(0.0995)
    np.testing.assert_allclose(calib["P_rect_02"].reshape(3, 4), P_RECT_02, rtol=1e-6)
    np.testing.assert_allclose(rectified_intrinsics(path, "03"), P_RECT_03[:, :3], rtol=1e-6)


def test_calibration_without_p_rect_02_is_one_clear_error(tmp_path):
    write_kitti_raw(tmp_path, {TRAIN_DRIVE: [0, 30]}, P={"03": P_RECT_03})
    src = build_source("kitti", tmp_path)
    calib = tmp_path / "2011_09_26" / "calib_cam_to_cam.txt"
    with pytest.raises(ValueError, match=rf"{calib}: no P_rect_02 \(expected a line 'P_rect_02: '"):
        src.sequence(f"{TRAIN_DRIVE}_02").intrinsics()
    assert not src.sequence(f"{TRAIN_DRIVE}_03").intrinsics()[1]
    calib.write_text(calib.read_text().replace("P_rect_03: ", "P_rect_03: 1 2 "))
    with pytest.raises(ValueError, match="P_rect_03 must hold 12 numbers"):
        src.sequence(f"{TRAIN_DRIVE}_03").intrinsics()
    calib.unlink()
    with pytest.raises(FileNotFoundError, match=f"{calib}: KITTI calibration file not found"):
        src.sequence(f"{TRAIN_DRIVE}_03").intrinsics()


def test_prepared_scene_folders_still_work_and_the_layout_is_logged(tmp_path, caplog):
    scene = tmp_path / f"{TRAIN_DRIVE}_02"
    scene.mkdir()
    for t in range(3):
        cv2.imwrite(str(scene / f"{t:010d}.jpg"), np.zeros((256, 832, 3), np.uint8))
    with caplog.at_level(logging.INFO, logger="vis_annotate.sources"):
        src = build_source("kitti", tmp_path, height=256, width=832, drop_static_frames=True)
    assert isinstance(src, FolderSource) and src.names() == [f"{TRAIN_DRIVE}_02"]
    assert "prepared KITTI scene folders" in caplog.text
    # The prepared scenes lost their static frames when they were made: nothing is dropped here.
    assert len(src.sequence(f"{TRAIN_DRIVE}_02")) == 3
    with pytest.raises(ValueError, match="--camera picks a camera of KITTI raw drives"):
        build_source("kitti", tmp_path, camera="02")
    with caplog.at_level(logging.INFO, logger="vis_annotate.sources"):
        write_kitti_raw(tmp_path / "raw", {TRAIN_DRIVE: [0, 30]})
        build_source("kitti", tmp_path / "raw")
    assert "KITTI raw drives as downloaded" in caplog.text


def test_no_frames_is_an_error_that_shows_the_layout(tmp_path):
    (tmp_path / "2011_09_26" / TRAIN_DRIVE / "image_02" / "data").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"expected <date>/<date>_drive_NNNN_sync/image_\{02,03\}/data"):
        build_source("kitti", tmp_path).names()


def test_eigen_test_drives_are_those_of_the_split_file():
    frames = read_split_file(EIGEN_TEST_FILES)  # the package's copy of ../shared/data/eigen_test_files.txt
    assert len(frames) == 697 and len(EIGEN_TEST_DRIVES) == 28
    assert {frame.drive for frame in frames} == EIGEN_TEST_DRIVES


def test_held_out_names_go_to_neither_split_file():
    names = [f"{d}_{c}" for d in (TRAIN_DRIVE, TEST_DRIVE, "2011_10_03_drive_0047_sync") for c in ("02", "03")]
    names += ["2011_09_26_drive_0005_sync_02", f"{TEST_DRIVE}_02_x"]
    held = eigen_test_sequences(names)
    assert held == {
        f"{TEST_DRIVE}_02",
        f"{TEST_DRIVE}_03",
        "2011_10_03_drive_0047_sync_02",
        "2011_10_03_drive_0047_sync_03",
    }
    train, val = split_sequences(names, 0.5, held_out=held)
    assert not held & set(train + val) and sorted(train + val) == sorted(set(names) - held)
    assert split_sequences(names, 0.5) != (train, val)


# -- end to end ---------------------------------------------------------------------------------------


def run_cli(*args: str) -> str:
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def annotated(raw, tmp_path_factory) -> tuple[Path, list[str]]:
    """``vis-annotate run --dataset kitti`` on the raw tree, with imported detections and DIS."""
    out = tmp_path_factory.mktemp("kitti_vis")
    detections = out.parent / "kitti_detections.json"
    frames = {n: build_source("kitti", raw).sequence(n).frame_names for n in build_source("kitti", raw).names()}
    box_detections(detections, frames, 256, 832)
    args = ["run", "--dataset", "kitti", "--input", str(raw), "--output", str(out)]
    args += ["--segmenter", "coco-json", "--detections", str(detections), "--flow", "dis", "--tau", "0.5"]
    run_cli(*args)
    return out, args


def test_end_to_end_both_cameras_at_832x256_with_rescaled_p_rect(annotated):
    out, _ = annotated
    for drive in DRIVES:
        for cam, P in (("02", P_RECT_02), ("03", P_RECT_03)):
            seq = f"{drive}_{cam}"
            K = np.loadtxt(out / "image" / seq / "cam.txt")
            np.testing.assert_allclose(K, kitti_K(P), rtol=0, atol=1e-9)
            jpgs = sorted((out / "image" / seq).glob("*.jpg"))
            assert all(cv2.imread(str(p)).shape == (256, 832, 3) for p in jpgs)
            assert len(list((out / "segmentation" / seq).glob("*.npy"))) == len(jpgs)
            assert len(list((out / "flow_f" / seq).glob("*.flo"))) == len(jpgs) - 1
            assert len(list((out / "flow_b" / seq).glob("*.flo"))) == len(jpgs) - 1
            assert (out / "mots" / f"{seq}.txt").is_file()


def test_end_to_end_drops_the_static_frame_and_keeps_original_stems(annotated):
    out, _ = annotated
    stems = [p.stem for p in sorted((out / "image" / f"{TRAIN_DRIVE}_02").glob("*.jpg"))]
    assert stems == ["0000000000", "0000000001", "0000000003"]
    assert len(list((out / "image" / f"{TEST_DRIVE}_03").glob("*.jpg"))) == 3


def test_end_to_end_keeps_the_eigen_test_drive_out_of_the_split(annotated):
    out, _ = annotated
    manifest = json.loads((out / "manifest.json").read_text())
    held = [f"{TEST_DRIVE}_02", f"{TEST_DRIVE}_03"]
    assert manifest["split"]["held_out"] == held
    assert manifest["config"]["exclude_eigen_test"] and manifest["config"]["drop_static_frames"]
    listed = read_split(out / "train.txt") + read_split(out / "val.txt")
    assert sorted(listed) == [f"{TRAIN_DRIVE}_02", f"{TRAIN_DRIVE}_03"]
    assert set(manifest["sequences"]) == {f"{d}_{c}" for d in DRIVES for c in ("02", "03")}
    assert (out / "youtube_vis.json").is_file()


def test_resume_and_status_reuse_the_static_frame_decision(annotated, monkeypatch):
    out, args = annotated

    def no_flow(self, frames):
        raise AssertionError("static frames were decided again")

    monkeypatch.setattr(StaticFrameRule, "moving", no_flow)
    assert (out / STATE / f"{TRAIN_DRIVE}_02" / "source-frames.json").is_file()
    status = run_cli("status", "--output", str(out))
    assert "done: 4" in status
    # A new tau redoes linking on every sequence: their frames come from the cache.
    assert "4 annotated" in run_cli(*args[:-1], "0.6")


def test_end_to_end_missing_p_rect_fails_those_sequences_with_the_reason(tmp_path):
    raw = tmp_path / "raw"
    write_kitti_raw(raw, {TRAIN_DRIVE: [0, 30]}, P={"03": P_RECT_03})
    detections = tmp_path / "det.json"
    box_detections(detections, {f"{TRAIN_DRIVE}_{c}": ["0000000000.png"] for c in ("02", "03")}, 256, 832)
    out = tmp_path / "out"
    args = ["run", "--dataset", "kitti", "--input", str(raw), "--output", str(out), "--segmenter", "coco-json"]
    result = CliRunner().invoke(main, [*args, "--detections", str(detections), "--flow", "dis"])
    assert result.exit_code == 1 and f"failed: {TRAIN_DRIVE}_02" in result.output
    failed = json.loads((out / STATE / f"{TRAIN_DRIVE}_02" / "failed.json").read_text())
    assert failed["error"].startswith("ValueError: ") and "no P_rect_02" in failed["error"]
    assert "calib_cam_to_cam.txt" in failed["error"]
    assert (out / STATE / f"{TRAIN_DRIVE}_03" / "done.json").is_file()
