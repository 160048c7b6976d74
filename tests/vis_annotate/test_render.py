"""Overlays: colours, the flow wheel, instance drawing, the occlusion panel, JPEG and MP4 output."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from vis_annotate.cli import main
from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.render import (
    OCCLUDED_COLOR,
    SequenceFiles,
    draw_instances,
    draw_occlusion,
    flow_to_color,
    render_dataset,
    render_sequence,
    sequence_flow_scale,
    track_color,
)
from vis_annotate.writers.instadm import write_flow, write_image

H, W, FRAMES = 40, 41, 3
SHIFT = 2  # px per frame, rightward


def write_tiny_dataset(root: Path, name: str = "seqA") -> Path:
    """A 3-frame sequence: a car (track 1) moving SHIFT px right per frame on a flat grey frame,
    flow exactly (SHIFT, 0) forward and (-SHIFT, 0) backward."""
    for t in range(FRAMES):
        stem = f"{t:06d}"
        write_image(root / "image" / name / f"{stem}.jpg", np.full((H, W, 3), 120, np.uint8))
        ids = np.zeros((H, W), np.uint16)
        ids[24:32, 5 + SHIFT * t : 15 + SHIFT * t] = 1001
        (root / "instances" / name).mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "instances" / name / f"{stem}.png"), ids)
        if t < FRAMES - 1:
            write_flow(root / "flow_f" / name / f"{stem}.flo", np.tile(np.float32([SHIFT, 0]), (H, W, 1)))
            write_flow(root / "flow_b" / name / f"{stem}.flo", np.tile(np.float32([-SHIFT, 0]), (H, W, 1)))
    return root


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path))
    assert bgr is not None, path
    return bgr[..., ::-1].astype(np.float64)


class TestTrackColor:
    def test_depends_on_the_id_only(self):
        assert track_color(7) == track_color(7)
        assert all(0 <= c <= 255 for c in track_color(123))

    def test_neighbouring_ids_are_far_apart(self):
        colors = np.array([track_color(i) for i in range(1, 13)], float)
        distances = [np.linalg.norm(a - b) for a, b in itertools.combinations(colors, 2)]
        assert min(distances) > 25


class TestFlowToColor:
    def field(self, u: float, v: float) -> np.ndarray:
        return np.tile(np.float32([u, v]), (2, 3, 1))

    @pytest.mark.parametrize(
        ("u", "v", "expected"),
        [
            (1, 0, (255, 0, 0)),  # right: wheel position 0, red
            (-1, 0, (0, 197, 255)),  # left: 27.5 of 55, 2.5/11 of the way from cyan to blue
            (0, -1, (103, 0, 255)),  # up: 41.25, 5.25/13 from blue to magenta
            (0, 1, (255, 234, 0)),  # down: 13.75, 13.75/15 from red to yellow
        ],
    )
    def test_directions_at_full_speed(self, u, v, expected):
        np.testing.assert_array_equal(flow_to_color(self.field(u, v), 1.0)[0, 0], expected)

    def test_speed_sets_saturation(self):
        np.testing.assert_array_equal(flow_to_color(self.field(0, 0), 1.0)[0, 0], (255, 255, 255))
        np.testing.assert_array_equal(flow_to_color(self.field(0.5, 0), 1.0)[0, 0], (255, 128, 128))
        # Beyond the scale: saturated, like the maximum.
        np.testing.assert_array_equal(flow_to_color(self.field(5, 0), 1.0)[0, 0], (255, 0, 0))

    def test_default_scale_is_the_fields_maximum(self):
        flow = np.zeros((1, 2, 2), np.float32)
        flow[0, 0] = (4, 0)
        flow[0, 1] = (2, 0)
        np.testing.assert_array_equal(flow_to_color(flow)[0], [(255, 0, 0), (255, 128, 128)])

    def test_rejects_a_bad_shape(self):
        with pytest.raises(ValueError, match=r"\[H, W, 2\]"):
            flow_to_color(np.zeros((4, 4, 3), np.float32))

    def test_sequence_scale(self):
        a = np.zeros((10, 10, 2), np.float32)
        b = np.zeros((10, 10, 2), np.float32)
        b[..., 1] = 3.0
        assert sequence_flow_scale([a, b]) == pytest.approx(3.0)
        assert sequence_flow_scale([a]) == 1.0


class TestDrawInstances:
    def setup_method(self):
        self.rgb = np.full((40, 120, 3), 100, np.uint8)
        self.ids = np.zeros((40, 120), np.uint16)
        self.ids[20:30, 20:32] = 2003  # pedestrian (2), track 3

    def test_fill_and_outline(self):
        out = draw_instances(self.rgb, self.ids, alpha=0.4, labels=False)
        color = np.array(track_color(3))
        np.testing.assert_array_equal(out[25, 25], np.round(0.6 * 100 + 0.4 * color))
        for y, x in [(20, 25), (29, 25), (25, 20), (25, 31)]:  # boundary pixels
            np.testing.assert_array_equal(out[y, x], color)
        outside = np.ones((40, 120), bool)
        outside[20:30, 20:32] = False
        assert (out[outside] == 100).all()
        assert (self.rgb == 100).all()  # the input is left as it was

    def test_label_sits_above_the_instance(self):
        plain = draw_instances(self.rgb, self.ids, labels=False)
        labelled = draw_instances(self.rgb, self.ids, labels=True)
        changed = np.nonzero((plain != labelled).any(axis=2))
        assert changed[0].size > 0
        assert changed[0].max() < 20  # rows above the mask only
        assert changed[1].min() >= 20

    def test_label_goes_inside_at_the_top_edge(self):
        ids = np.roll(self.ids, -20, axis=0)  # the mask now starts at row 0
        changed = np.nonzero((draw_instances(self.rgb, ids) != draw_instances(self.rgb, ids, labels=False)).any(2))
        assert changed[0].min() == 0 and changed[0].max() < 20

    def test_rejects_mismatched_sizes(self):
        with pytest.raises(ValueError, match="id map"):
            draw_instances(self.rgb, self.ids[:-1])


def test_draw_occlusion_tints_exactly_the_occluded_pixels():
    rgb = np.full((6, 8, 3), 200, np.uint8)
    occluded = np.zeros((6, 8), bool)
    occluded[:, -2:] = True
    out = draw_occlusion(rgb, occluded, alpha=0.5)
    grey = 200 * 0.6
    assert (out[~occluded] == round(grey)).all()
    np.testing.assert_array_equal(out[0, -1], np.round(0.5 * grey + 0.5 * np.array(OCCLUDED_COLOR)))


def test_the_dataset_orders_frames_as_the_run_did(tmp_path):
    # Stems where one is a prefix of another and a character below "." follows it: sorted as stems,
    # "a" comes first; the run (frame_files) and the official loader order by file name.
    from vis_annotate.sources.sequence import frame_files

    source, image = tmp_path / "frames", tmp_path / "out" / "image" / "s"
    for folder, suffix in ((source, ".png"), (image, ".jpg")):
        folder.mkdir(parents=True)
        for stem in ("a", "a-1", "a 2", "b"):
            (folder / f"{stem}{suffix}").touch()
    assert SequenceFiles.open(tmp_path / "out", "s").stems == [p.stem for p in frame_files(source)]
    assert SequenceFiles.open(tmp_path / "out", "s").stems == ["a 2", "a-1", "a", "b"]


def test_jpeg_frames_stack_the_panels(tmp_path):
    root = write_tiny_dataset(tmp_path)
    folder = render_sequence(root, "seqA", flow=True, occlusion=True)
    assert folder == root / "render" / "seqA"
    frames = sorted(folder.glob("*.jpg"))
    assert [p.stem for p in frames] == SequenceFiles.open(root, "seqA").stems
    first = read_rgb(frames[0])
    assert first.shape == (3 * H, W, 3)
    overlay, flow, occlusion = first[:H], first[H : 2 * H], first[2 * H :]
    # The car: blended towards its colour inside, the grey frame elsewhere.
    color = np.array(track_color(1))
    np.testing.assert_allclose(overlay[28, 10], 0.55 * 120 + 0.45 * color, atol=12)
    np.testing.assert_allclose(overlay[36, 30], 120, atol=6)
    # Flow (SHIFT, 0) everywhere at a scale of SHIFT px: fully saturated red.
    np.testing.assert_allclose(flow[4:-4, 4:-4].mean(axis=(0, 1)), (255, 0, 0), atol=8)
    # Occluded: the last SHIFT columns land outside the next frame.
    expected = ~non_occluded(np.tile(np.float32([SHIFT, 0]), (H, W, 1)), np.tile(np.float32([-SHIFT, 0]), (H, W, 1)))
    assert expected[:, -SHIFT:].all() and not expected[:, :-SHIFT].any()
    np.testing.assert_allclose(occlusion[:, : W - 6].mean(axis=(0, 1)), 120 * 0.6, atol=4)
    assert occlusion[:, -1, 1].mean() < 60 < occlusion[:, -1, 0].mean()  # magenta: no green, red high
    # The last frame has no flow: a dark placeholder panel.
    last = read_rgb(frames[-1])
    assert last[H : 2 * H].mean() < 70


def test_mp4_has_every_frame_at_an_even_size(tmp_path):
    root = write_tiny_dataset(tmp_path)
    path = render_sequence(root, "seqA", mp4=True, occlusion=True)
    assert path == root / "render" / "seqA.mp4"
    capture = cv2.VideoCapture(str(path))
    shapes = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        shapes.append(frame.shape)
    capture.release()
    assert shapes == [(2 * H, W + 1, 3)] * FRAMES
    assert not list(path.parent.glob(".*tmp*"))


def test_mp4_codecs_tried_and_missing_print_no_errors(tmp_path):
    # In a process of its own: FFmpeg reads its log level once, when OpenCV first uses it.
    root = write_tiny_dataset(tmp_path)
    result = subprocess.run(
        [sys.executable, "-m", "vis_annotate.cli", "render", str(root), "--mp4"], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    assert (root / "render" / "seqA.mp4").is_file()
    assert "ERROR" not in result.stderr and "Could not" not in result.stderr, result.stderr


def test_missing_and_mismatched_files_are_named(tmp_path):
    root = write_tiny_dataset(tmp_path)
    (root / "instances" / "seqA" / "000001.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"instances/seqA/000001\.png"):
        render_sequence(root, "seqA")
    root = write_tiny_dataset(tmp_path / "b")
    cv2.imwrite(str(root / "instances" / "seqA" / "000000.png"), np.zeros((H, W - 1), np.uint16))
    with pytest.raises(ValueError, match=r"instances/seqA/000000.*differs"):
        render_sequence(root, "seqA")
    with pytest.raises(ValueError, match="no sequence 'nope'"):
        render_dataset(root, ["nope"])
    with pytest.raises(FileNotFoundError, match="no image/ folder"):
        render_dataset(tmp_path / "empty")


def test_cli_render(tmp_path):
    root = write_tiny_dataset(tmp_path)
    result = CliRunner().invoke(main, ["render", str(root), "--seq", "seqA", "--flow"])
    assert result.exit_code == 0, result.output
    assert len(list((root / "render" / "seqA").glob("*.jpg"))) == FRAMES
    result = CliRunner().invoke(main, ["render", str(root), "--seq", "other"])
    assert result.exit_code == 2 and "no sequence 'other'" in result.output
