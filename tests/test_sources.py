"""Frame-folder sources and intrinsics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vis_annotate.sources import FolderSource, read_cam
from vis_annotate.sources.folder import scale_intrinsics


def write_frames(d, names, h=20, w=30):
    d.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        img = np.full((h, w, 3), i * 10, np.uint8)
        img[..., 0] = 200  # red in RGB, blue channel first in BGR files
        cv2.imwrite(str(d / name), img[..., ::-1])


def test_frames_sorted_by_plain_string_order_and_sequences_sorted(tmp_path):
    write_frames(tmp_path / "b", ["10.png", "2.png", "1.png"])
    write_frames(tmp_path / "a", ["x.jpg", "y.jpg"])
    (tmp_path / "a" / "notes.txt").write_text("ignored")
    src = FolderSource(tmp_path)
    assert src.names() == ["a", "b"]
    assert src.sequence("b").stems == ["1", "10", "2"]


def test_read_returns_rgb(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"])
    rgb = FolderSource(tmp_path).sequence("s").read(0)
    assert rgb.shape == (20, 30, 3) and rgb[0, 0, 0] == 200


def test_resize_scales_intrinsics_about_pixel_centres(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"], h=20, w=30)
    K = np.array([[30.0, 0, 14.5], [0, 30.0, 9.5], [0, 0, 1]])
    np.savetxt(tmp_path / "s" / "cam.txt", K)
    seq = FolderSource(tmp_path, height=40, width=90).sequence("s")
    K2, guessed = seq.intrinsics()
    assert not guessed
    assert seq.read(0).shape == (40, 90, 3)
    # Resize by (3, 2): f scales, and the image centre (w-1)/2 stays the centre.
    np.testing.assert_allclose(K2, [[90, 0, 44.5], [0, 60, 19.5], [0, 0, 1]])


def test_scale_intrinsics_rule():
    K = np.array([[100.0, 0, 50], [0, 80, 40], [0, 0, 1]])
    np.testing.assert_allclose(scale_intrinsics(K, 0.5, 0.5)[:2, 2], [0.5 * 50.5 - 0.5, 0.5 * 40.5 - 0.5])


def test_missing_cam_is_guessed(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"])
    K, guessed = FolderSource(tmp_path).sequence("s").intrinsics()
    assert guessed and K[0, 0] == 30 and K[0, 2] == 14.5


def test_bad_cam_names_the_file(tmp_path):
    p = tmp_path / "cam.txt"
    p.write_text("1 2 3\n4 5 6\n")
    with pytest.raises(ValueError, match=r"cam.txt.*9 numbers \(a 3x3 matrix\), found 6"):
        read_cam(p)
    p.write_text("a b c d e f g h i")
    with pytest.raises(ValueError, match=str(p)):
        read_cam(p)


def test_short_and_empty_inputs(tmp_path):
    write_frames(tmp_path / "one", ["0.png"])
    with pytest.raises(FileNotFoundError, match="no sequences"):
        FolderSource(tmp_path).names()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        FolderSource(tmp_path / "nope")
    with pytest.raises(ValueError, match="both"):
        FolderSource(tmp_path, height=10)


def test_unreadable_frame_names_the_file(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"])
    (tmp_path / "s" / "1.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="1.png: cannot be read"):
        FolderSource(tmp_path).sequence("s").read(1)


def test_two_frames_with_one_stem_are_an_error(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "0.jpg", "1.png"])
    with pytest.raises(ValueError, match="two extensions"):
        FolderSource(tmp_path).sequence("s")
