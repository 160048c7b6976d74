"""KITTI raw ground truth: split files, calibration and the velodyne projection on a hand-made scan."""

from __future__ import annotations

import numpy as np
import pytest
from kitti_raw import DATE, DRIVE, HEIGHT, SCAN, WIDTH, expected_depth, write_calibration, write_scan, write_split

from insta_dm.kitti import (
    EIGEN_TEST_FILES,
    KittiFrame,
    KittiGroundTruth,
    read_split_file,
    velodyne_depth,
    velodyne_projection,
)
from vis_annotate.sources.kitti import read_calibration


def test_velodyne_projection_lands_on_hand_computed_pixels(tmp_path):
    calib_dir = write_calibration(tmp_path)
    P_img_velo, shape = velodyne_projection(calib_dir, camera=2)
    assert shape == (HEIGHT, WIDTH)
    depth = velodyne_depth(SCAN, P_img_velo, shape)
    assert depth.dtype == np.float32
    np.testing.assert_array_equal(depth, expected_depth())


def test_rectification_is_applied_after_the_velodyne_to_camera_transform(tmp_path):
    # R_rect_00 = diag(-1, -1, 1) mirrors camera x and y: (1, 0.5, 5) -> (-1, -0.5, 5) -> (32, 10) -> pixel (31, 9).
    calib_dir = write_calibration(tmp_path, r_rect=(-1, 0, 0, 0, -1, 0, 0, 0, 1))
    depth = velodyne_depth(SCAN[2:3], *velodyne_projection(calib_dir))
    assert np.argwhere(depth).tolist() == [[9, 31]] and depth[9, 31] == 5.5


def test_calibration_file_skips_text_values_and_reports_missing_entries(tmp_path):
    calib_dir = write_calibration(tmp_path)
    calib = read_calibration(calib_dir / "calib_cam_to_cam.txt")
    assert "calib_time" not in calib
    np.testing.assert_array_equal(calib["S_rect_02"], [100.0, 40.0])
    with pytest.raises(
        ValueError, match=r"calib_cam_to_cam.txt: no P_rect_03 \(expected a line 'P_rect_03: ' followed by 12"
    ):
        velodyne_projection(calib_dir, camera=3)
    (calib_dir / "calib_velo_to_cam.txt").write_text("R: 1 0 0\nT: 0 0 0\n")
    with pytest.raises(ValueError, match=r"calib_velo_to_cam.txt: R must hold 9 numbers, found 3"):
        velodyne_projection(calib_dir)


def test_eigen_split_ships_with_the_package():
    frames = read_split_file()
    assert EIGEN_TEST_FILES.is_file()
    assert len(frames) == 697 and {f.camera for f in frames} == {2}
    assert len({f.drive for f in frames}) == 28
    assert frames[0] == KittiFrame("2011_09_26", "2011_09_26_drive_0002_sync", 2, "0000000069")
    assert frames[0].stem == "2011_09_26_drive_0002_sync_0000000069"


def test_split_file_forms_and_errors(tmp_path):
    split = tmp_path / "split.txt"
    split.write_text(f"{DATE}/{DRIVE}/image_02/data/0000000069.png\n\n{DATE}/{DRIVE} 70 r\n")
    assert read_split_file(split) == [
        KittiFrame(DATE, DRIVE, 2, "0000000069"),
        KittiFrame(DATE, DRIVE, 3, "0000000070"),
    ]
    split.write_text(f"{DATE}/{DRIVE} 69 l\n{DATE}/{DRIVE}/velodyne_points/data/0000000070.bin\n")
    with pytest.raises(ValueError, match=r"split.txt line 2: expected"):
        read_split_file(split)
    split.write_text(f"{DATE}/{DRIVE} 69 l\n{DATE}/{DRIVE}/image_02/data/0000000069.png\n")
    with pytest.raises(ValueError, match=r"line 2: 2011_09_26_drive_0002_sync_0000000069 is already listed on line 1"):
        read_split_file(split)
    with pytest.raises(FileNotFoundError, match="nothing.txt: split file not found"):
        read_split_file(tmp_path / "nothing.txt")


def test_ground_truth_of_a_split_and_missing_frames(tmp_path):
    write_calibration(tmp_path)
    write_scan(tmp_path, "0000000069")
    write_scan(tmp_path, "0000000070", SCAN[2:3])
    jpg = tmp_path / DATE / DRIVE / "image_02" / "data" / "0000000070.jpg"
    jpg.parent.mkdir(parents=True)
    jpg.touch()
    frames = read_split_file(write_split(tmp_path / "split.txt", ["0000000069", "0000000071", "0000000070"]))

    with pytest.raises(FileNotFoundError, match=r"drive_0002_sync_0000000071: .*data/0000000071.bin: velodyne scan"):
        list(KittiGroundTruth(tmp_path, frames))

    ground_truth = KittiGroundTruth(tmp_path, frames, skip_missing=True)
    loaded = list(ground_truth)
    assert [f.stem for f in loaded] == [f"{DRIVE}_0000000069", f"{DRIVE}_0000000070"]
    assert ground_truth.missing == [f"{DRIVE}_0000000071"]
    np.testing.assert_array_equal(loaded[0].depth, expected_depth())
    assert np.argwhere(loaded[1].depth).tolist() == [[29, 71]]
    assert loaded[0].image == tmp_path / DATE / DRIVE / "image_02" / "data" / "0000000069.png"
    assert loaded[1].image == jpg  # only a .jpg exists


def test_missing_calibration_and_root(tmp_path):
    write_scan(tmp_path, "0000000069")
    frames = read_split_file(write_split(tmp_path / "split.txt", ["0000000069"]))
    with pytest.raises(FileNotFoundError, match=r"calib_cam_to_cam.txt: KITTI calibration file not found"):
        list(KittiGroundTruth(tmp_path, frames))
    with pytest.raises(FileNotFoundError, match="KITTI raw root not found"):
        KittiGroundTruth(tmp_path / "nowhere", frames)
