"""Frame-folder sources, intrinsics maths, frame selection (every K-th, static frames) and its cache."""

from __future__ import annotations

import json
import math
import os

import cv2
import numpy as np
import pytest
from source_trees import panning_frames, texture

from vis_annotate.sources import CameraSpec, FolderSource, FrameOptions, StaticFrameRule, build_source, read_cam
from vis_annotate.sources.camera import intrinsics_from_fov, scale_intrinsics


def write_frames(d, names, h=20, w=30):
    d.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        img = np.full((h, w, 3), i * 10, np.uint8)
        img[..., 0] = 200  # red in RGB, blue channel first in BGR files
        cv2.imwrite(str(d / name), img[..., ::-1])


def write_pngs(d, frames):
    d.mkdir(parents=True, exist_ok=True)
    for t, frame in enumerate(frames):
        cv2.imwrite(str(d / f"{t:04d}.png"), frame)


# -- folders ------------------------------------------------------------------------------------------


def test_frames_sorted_by_name_and_sequences_sorted(tmp_path):
    write_frames(tmp_path / "b", ["10.png", "02.png", "01.png"])
    write_frames(tmp_path / "a", ["x.jpg", "y.jpg"])
    (tmp_path / "a" / "notes.txt").write_text("ignored")
    src = FolderSource(tmp_path)
    assert src.names() == ["a", "b"]
    assert src.sequence("b").stems == ["01", "02", "10"]
    assert src.sequence("b").frame_names == ["01.png", "02.png", "10.png"]


def test_frame_numbers_without_zero_padding_are_refused(tmp_path):
    # By name 10.png comes before 2.png: read in that order, the flows and tracks would jump. Every
    # reader of the dataset (ours, the official loader) orders frames by name, so they are refused.
    write_frames(tmp_path / "s", [f"{t}.png" for t in range(1, 13)])
    message = r"s: the frame numbers are not zero-padded, so by name 10.png comes before 2.png"
    with pytest.raises(ValueError, match=message):
        FolderSource(tmp_path).sequence("s")


def test_read_returns_rgb(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"])
    rgb = FolderSource(tmp_path).sequence("s").read(0)
    assert rgb.shape == (20, 30, 3) and rgb[0, 0, 0] == 200


def _with_sbit(png: bytes, bits: list[int]) -> bytes:
    """``png`` with an sBIT chunk (significant bits per channel) after its IHDR."""
    import struct
    import zlib

    data = bytes(bits)
    chunk = struct.pack(">I", len(data)) + b"sBIT" + data + struct.pack(">I", zlib.crc32(b"sBIT" + data))
    return png[:33] + chunk + png[33:]


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_a_16_bit_png_is_read_by_its_significant_bits(tmp_path, channels):
    """A camera's 12-bit samples stored unscaled in 16 bits, as its sBIT chunk says: not black."""
    x, y = np.meshgrid(np.arange(30) * 140, np.arange(20) * 200)
    rgb12 = np.stack([x, y, np.full((20, 30), 4095)], -1)
    image = x if channels == 1 else np.dstack([rgb12[..., ::-1], np.full((20, 30), 4095)])[..., :channels]
    ok, png = cv2.imencode(".png", image.astype(np.uint16))
    d = tmp_path / "s"
    d.mkdir()
    for t in range(2):
        (d / f"{t}.png").write_bytes(_with_sbit(png.tobytes(), [12] * channels))
    got = FolderSource(tmp_path).sequence("s").read(0)
    expected = np.round(rgb12 * 255 / 4095).astype(np.uint8)
    if channels == 1:
        expected = np.repeat(expected[..., :1], 3, -1)
    np.testing.assert_array_equal(got, expected)
    (d / "0.png").write_bytes(png.tobytes())  # no sBIT: all 16 bits significant, OpenCV's high byte
    assert FolderSource(tmp_path).sequence("s").read(0).max() == 4095 >> 8


def test_resize_scales_intrinsics_about_pixel_centres(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"], h=20, w=30)
    K = np.array([[30.0, 0, 14.5], [0, 30.0, 9.5], [0, 0, 1]])
    np.savetxt(tmp_path / "s" / "cam.txt", K)
    seq = build_source("folder", tmp_path, height=40, width=90).sequence("s")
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
        build_source("folder", tmp_path, height=10)


def test_unreadable_frame_names_the_file(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"])
    (tmp_path / "s" / "1.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="1.png: cannot be read"):
        FolderSource(tmp_path).sequence("s").read(1)


def test_two_frames_with_one_stem_are_an_error(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "0.jpg", "1.png"])
    with pytest.raises(ValueError, match="two extensions"):
        FolderSource(tmp_path).sequence("s")


def test_fingerprint_follows_the_files_and_the_options(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png", "2.png"])
    fp = FolderSource(tmp_path).sequence("s").fingerprint()
    assert FolderSource(tmp_path).sequence("s").fingerprint() == fp
    assert build_source("folder", tmp_path, every=2).sequence("s").fingerprint() != fp
    assert build_source("folder", tmp_path, crop_bottom=0.5).sequence("s").fingerprint() != fp
    np.savetxt(tmp_path / "s" / "cam.txt", np.eye(3))
    fp_cam = FolderSource(tmp_path).sequence("s").fingerprint()
    assert fp_cam != fp
    os.utime(tmp_path / "s" / "2.png", ns=(1, 1))
    assert FolderSource(tmp_path).sequence("s").fingerprint() != fp_cam


# -- intrinsics given on the command line ----------------------------------------------------------------


def test_field_of_view_gives_the_focal_length():
    K = intrinsics_from_fov(90.0, 100, 200)
    # tan(45 deg) = 1: half the width is the focal length; the centre is the pixel-centre middle.
    np.testing.assert_allclose(K, [[100, 0, 99.5], [0, 100, 49.5], [0, 0, 1]])
    assert math.isclose(intrinsics_from_fov(60.0, 10, 10)[0, 0], 5 / math.tan(math.radians(30)))


def test_given_intrinsics_win_over_cam_txt_and_follow_crop_and_resize(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"], h=40, w=60)
    np.savetxt(tmp_path / "s" / "cam.txt", np.diag([1.0, 1.0, 1.0]))
    src = build_source("folder", tmp_path, fx=50.0, cy=10.0, crop_bottom=0.25, height=15, width=30)
    K, guessed = src.sequence("s").intrinsics()
    assert not guessed
    # fy defaults to fx and cx to the centre (59 / 2); cropping 10 bottom rows keeps (0, 0) in place,
    # then the 60x30 crop shrinks by 0.5 both ways.
    np.testing.assert_allclose(K, [[25, 0, 0.5 * 30 - 0.5], [0, 25, 0.5 * 10.5 - 0.5], [0, 0, 1]])
    assert src.sequence("s").read(0).shape == (15, 30, 3)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"fx": 100.0, "fov": 60.0}, "not both"),
        ({"cx": 10.0}, "need --fx"),
        ({"fx": -1.0}, "positive"),
        ({"fov": 180.0}, r"\(0, 180\)"),
    ],
)
def test_bad_intrinsics_options(spec, message):
    with pytest.raises(ValueError, match=message):
        CameraSpec(**spec)


def test_options_a_source_does_not_take_are_errors(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png"])
    with pytest.raises(ValueError, match="--camera"):
        build_source("folder", tmp_path, camera="02")
    with pytest.raises(ValueError, match="calibration"):
        build_source("kitti", tmp_path, fov=90.0)
    with pytest.raises(ValueError, match="unknown source 'tar'"):
        build_source("tar", tmp_path)
    for bad in ({"every": 0}, {"crop_bottom": 1.0}):
        with pytest.raises(ValueError, match="--every|--crop-bottom"):
            build_source("folder", tmp_path, **bad)


# -- frame selection ----------------------------------------------------------------------------------


def test_every_keeps_the_original_stems(tmp_path):
    write_frames(tmp_path / "s", [f"{i:03d}.png" for i in range(7)])
    seq = build_source("folder", tmp_path, every=3).sequence("s")
    assert seq.stems == ["000", "003", "006"] and len(seq) == 3
    assert seq.describe(1).endswith("003.png")
    np.testing.assert_array_equal(seq.read(1)[0, 0], [200, 30, 30])


def test_crop_bottom_cuts_rows_before_resizing(tmp_path):
    frame = np.zeros((40, 30, 3), np.uint8)
    frame[30:] = 255  # the bottom quarter: the "hood"
    write_pngs(tmp_path / "s", [frame, frame])
    seq = build_source("folder", tmp_path, crop_bottom=0.25).sequence("s")
    assert seq.read(0).shape == (30, 30, 3) and seq.read(0).max() == 0


class TestStaticFrameRule:
    def test_shift_measures_a_known_pan(self):
        frames = panning_frames(256, 832, [0, 12])
        grey = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]
        # The background moves 12 px left in the image; the border strips see only background.
        assert StaticFrameRule().shift(grey[0], grey[1]) == pytest.approx(12.0, abs=0.5)
        assert StaticFrameRule().shift(grey[0], grey[0]) == pytest.approx(0.0, abs=0.05)

    def test_cannot_judge_flat_or_unrelated_frames(self):
        flat = np.full((64, 96), 90, np.uint8)
        assert StaticFrameRule().shift(flat, flat) is None
        rng = np.random.default_rng(0)
        a, b = (rng.integers(0, 256, (256, 832), dtype=np.uint8) for _ in range(2))
        assert StaticFrameRule().shift(a, b) is None

    def test_keeps_frames_once_the_camera_moved_enough(self):
        # Diagonal of 832x256 is 870 px: the camera must move 8.7 px since the last frame kept.
        offsets = [0, 5, 10, 15, 15, 15, 40, 52]
        grey = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in panning_frames(256, 832, offsets)]
        # 5 px: not yet; 10 px from frame 0: kept; 15 stays < 8.7 from 10; 40 and 52 move on.
        assert StaticFrameRule().moving(grey) == [0, 2, 6, 7]


def static_tree(root):
    """One sequence whose camera moves, stands still for three frames, then moves again."""
    write_pngs(root / "s", panning_frames(256, 832, [0, 20, 40, 40, 40, 40, 60]))


def test_static_frames_are_dropped_and_the_decision_cached(tmp_path, monkeypatch):
    static_tree(tmp_path / "in")
    cache = tmp_path / "state"
    seq = build_source("folder", tmp_path / "in", drop_static_frames=True, cache_dir=cache).sequence("s")
    assert seq.stems == ["0000", "0001", "0002", "0006"]
    record = json.loads((cache / "s" / "source-frames.json").read_text())
    from vis_annotate.sources.sequence import CODE_VERSION

    assert record == {"fingerprint": seq.fingerprint(), "code": CODE_VERSION, "count": 7, "kept": [0, 1, 2, 6]}

    def no_flow(self, frames):
        raise AssertionError("the decision should come from the cache")

    monkeypatch.setattr(StaticFrameRule, "moving", no_flow)
    again = build_source("folder", tmp_path / "in", drop_static_frames=True, cache_dir=cache).sequence("s")
    assert again.stems == seq.stems
    # A changed frame changes the fingerprint: the decision is made again.
    os.utime(tmp_path / "in" / "s" / "0003.png", ns=(1, 1))
    changed = build_source("folder", tmp_path / "in", drop_static_frames=True, cache_dir=cache).sequence("s")
    with pytest.raises(AssertionError, match="from the cache"):
        _ = changed.stems


def test_listing_and_fingerprints_do_not_decide_static_frames(tmp_path, monkeypatch):
    static_tree(tmp_path)

    def no_flow(self, frames):
        raise AssertionError("planning must not read frames")

    monkeypatch.setattr(StaticFrameRule, "moving", no_flow)
    src = build_source("folder", tmp_path, drop_static_frames=True)
    assert [src.sequence(n).fingerprint() for n in src.names()]


def test_a_camera_that_never_moves_keeps_every_frame_with_a_warning(tmp_path, caplog):
    frame = texture(256, 832)
    write_pngs(tmp_path / "s", [frame] * 4)
    seq = build_source("folder", tmp_path, drop_static_frames=True).sequence("s")
    assert len(seq) == 4
    assert "s: the camera never moves; all 4 frames kept" in caplog.text


def test_too_few_frames_selected_is_one_clear_error(tmp_path):
    write_frames(tmp_path / "s", ["0.png", "1.png", "2.png"])
    with pytest.raises(ValueError, match=r"s: 1 frame\(s\) of 3 kept; at least 2 are needed"):
        len(build_source("folder", tmp_path, every=3).sequence("s"))


def test_frame_options_reject_bad_values():
    with pytest.raises(ValueError, match="--height and --width must be positive"):
        FrameOptions(size=(0, 10))
