"""Bad input as a user hands it over: each case ends in one message that names the file and what is
wrong, and a run fails only the sequences it concerns, leaving everything else written and true."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from official_loader import load_scene_like_official
from source_trees import calibration_text, write_video

from vis_annotate import rle
from vis_annotate.cli import main
from vis_annotate.config import resolve_config
from vis_annotate.models.segment import CocoJsonSegmenter
from vis_annotate.run.plan import STATE, build_plan
from vis_annotate.run.runner import run
from vis_annotate.sources import CameraSpec, FolderSource, build_source, read_cam
from vis_annotate.sources.cityscapes import read_camera_json
from vis_annotate.sources.image_file import read_image
from vis_annotate.sources.kitti import rectified_intrinsics
from vis_annotate.writers.mots import write_mots
from vis_annotate.writers.split import read_split

H, W = 48, 128
DATASET_FILES = ("youtube_vis.json", "coco_instances.json", "train.txt", "val.txt", "manifest.json")


SYNTH = dict(preset="clean", sequences=2, frames=5, height=H, width=W, seed=1)  # conftest.synth


@pytest.fixture
def data(synth, tmp_path) -> Path:
    """A copy of the synthetic input to damage."""
    shutil.copytree(synth / "input", tmp_path / "input")
    return tmp_path / "input"


def cfg_for(synth: Path, data: Path, out: Path, **kw):
    return resolve_config("folder", data, out, detections=str(synth / "detections.json"), **kw)


def failure(out: Path, name: str) -> str:
    return json.loads((out / STATE / name / "failed.json").read_text())["error"]


def listed(out: Path) -> list[str]:
    return sorted(read_split(out / "train.txt") + read_split(out / "val.txt"))


# -- frame files ----------------------------------------------------------------------------------


def test_a_truncated_jpeg_fails_its_sequence_naming_the_file(synth, data, tmp_path):
    frame = data / "seq0001" / "000002.png"
    jpeg = cv2.imencode(".jpg", cv2.imread(str(frame)))[1].tobytes()
    frame.unlink()
    cut = data / "seq0001" / "000002.jpg"
    cut.write_bytes(jpeg[: len(jpeg) // 2])  # an interrupted copy: OpenCV's imread decodes it half grey
    assert cv2.imread(str(cut)) is not None
    with pytest.raises(ValueError, match=r"000002.jpg: truncated or corrupt JPEG.*\(copy the frame again"):
        read_image(cut)
    out = tmp_path / "out"
    summary = run(cfg_for(synth, data, out), progress=False)
    assert summary.failed == ["seq0001"] and summary.done == ["seq0000"] and summary.merged
    assert "000002.jpg: truncated or corrupt JPEG" in failure(out, "seq0001")
    assert listed(out) == ["seq0000"]
    result = CliRunner().invoke(main, ["run", "--input", str(data), "--output", str(out), "--detections",
                                       str(synth / "detections.json")])  # fmt: skip
    assert result.exit_code == 1 and "failed: seq0001" in result.output


def test_a_truncated_png_and_trailing_bytes(tmp_path):
    img = np.random.default_rng(0).integers(0, 255, (20, 30, 3), np.uint8)
    png = cv2.imencode(".png", img)[1].tobytes()
    (tmp_path / "cut.png").write_bytes(png[:-20])
    with pytest.raises(ValueError, match=r"cut.png: truncated or corrupt PNG, it ends before its IEND chunk"):
        read_image(tmp_path / "cut.png")
    # Bytes after the end (a phone's appended video) are not a damage.
    (tmp_path / "more.png").write_bytes(png + b"\xff\xda trailing")
    np.testing.assert_array_equal(read_image(tmp_path / "more.png"), img)
    jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    (tmp_path / "more.jpg").write_bytes(jpeg + jpeg)
    assert read_image(tmp_path / "more.jpg").shape == (20, 30, 3)
    (tmp_path / "text.png").write_text("not an image")
    with pytest.raises(ValueError, match=r"text.png: cannot be read as an image \(replace the frame"):
        read_image(tmp_path / "text.png")


def test_hidden_files_and_folders_are_not_frames_or_sequences(synth, data, tmp_path):
    for frame in (data / "seq0000").glob("*.png"):
        (data / "seq0000" / f"._{frame.name}").write_bytes(b"\x00\x05\x16\x07 AppleDouble")  # macOS
    shutil.copytree(data / "seq0001", data / ".Trash")
    assert FolderSource(data).names() == ["seq0000", "seq0001"]
    assert FolderSource(data).sequence("seq0000").stems == [f"{t:06d}" for t in range(5)]
    summary = run(cfg_for(synth, data, tmp_path / "out"), progress=False)
    assert summary.failed == [] and summary.merged


def test_sequence_names_with_spaces_and_unicode_go_through(synth, data, tmp_path):
    (data / "seq0000").rename(data / "drive 1 Zürich")
    detections = json.loads((synth / "detections.json").read_text())
    for img in detections["images"]:
        img["file_name"] = img["file_name"].replace("seq0000/", "drive 1 Zürich/")
    (tmp_path / "d.json").write_text(json.dumps(detections, ensure_ascii=False))
    out = tmp_path / "out"
    summary = run(resolve_config("folder", data, out, detections=str(tmp_path / "d.json")), progress=False)
    assert summary.failed == [] and summary.merged
    assert listed(out) == ["drive 1 Zürich", "seq0001"]
    scenes = [s for split in ("train.txt", "val.txt") for s in load_scene_like_official(out, split)]
    assert sorted(s["name"] for s in scenes) == ["drive 1 Zürich", "seq0001"]
    names = [v["file_names"][0] for v in json.loads((out / "youtube_vis.json").read_text())["videos"]]
    assert names[0].startswith("drive 1 Zürich/")


def test_a_line_break_in_a_sequence_name_fails_that_sequence_only(synth, data, tmp_path):
    (data / "seq0000").rename(data / "seq\n0000")
    out = tmp_path / "out"
    summary = run(cfg_for(synth, data, out), progress=False)
    assert summary.failed == ["seq\n0000"] and summary.done == ["seq0001"] and summary.merged
    assert "sequence 'seq\\n0000' holds a line break (rename it)" in failure(out, "seq\n0000")
    assert listed(out) == ["seq0001"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert list(manifest["failed"]) == ["seq\n0000"]


def test_symlinked_frames_are_read_and_a_broken_link_is_named(synth, data, tmp_path):
    real = tmp_path / "elsewhere.png"
    shutil.move(data / "seq0000" / "000003.png", real)
    (data / "seq0000" / "000003.png").symlink_to(real)
    out = tmp_path / "out"
    assert run(cfg_for(synth, data, out), progress=False).failed == []
    real.unlink()
    summary = run(cfg_for(synth, data, out), progress=False)
    assert summary.failed == ["seq0000"]
    assert "000003.png: cannot be read (a broken symbolic link)" in failure(out, "seq0000")


@pytest.mark.parametrize("size", [None, (24, 64)])
def test_frames_of_another_size_are_named_with_or_without_resizing(tmp_path, size):
    seq_dir = tmp_path / "in" / "s"
    seq_dir.mkdir(parents=True)
    for t, (h, w) in enumerate([(20, 30), (20, 30), (40, 60)]):
        cv2.imwrite(str(seq_dir / f"{t}.png"), np.zeros((h, w, 3), np.uint8))
    kw = {} if size is None else {"height": size[0], "width": size[1]}
    seq = build_source("folder", tmp_path / "in", **kw).sequence("s")
    seq.intrinsics()  # the intrinsics follow the first frame's size...
    seq.read(1)
    with pytest.raises(ValueError, match=r"2.png: frame is 60x40 but .*0.png is 30x20 \(every frame of a sequence"):
        seq.read(2)  # ...so every frame must have it


def test_a_frame_replaced_mid_run_is_caught_or_redone(synth, data, tmp_path, monkeypatch):
    import vis_annotate.sources.sequence as sequence

    out = tmp_path / "out"
    real_read = sequence.read_image

    def replace_the_next_frame_while_reading(path):
        if path == data / "seq0000" / "000003.png":  # frames are read in order: 000004 comes next
            cv2.imwrite(str(data / "seq0000" / "000004.png"), np.zeros((H * 2, W * 2, 3), np.uint8))
        return real_read(path)

    monkeypatch.setattr(sequence, "read_image", replace_the_next_frame_while_reading)
    summary = run(cfg_for(synth, data, out), progress=False)
    monkeypatch.undo()
    assert summary.failed == ["seq0000"]
    assert "000004.png: frame is 256x96 but" in failure(out, "seq0000")
    # Copied back (same size, new modification time): the next run redoes only that sequence.
    shutil.copy(synth / "input" / "seq0000" / "000004.png", data / "seq0000" / "000004.png")
    again = run(cfg_for(synth, data, out), progress=False)
    assert again.done == ["seq0000"] and again.skipped == ["seq0001"] and again.merged


# -- intrinsics -----------------------------------------------------------------------------------

GOOD_K = "100 0 63.5\n0 100 23.5\n0 0 1\n"


@pytest.mark.parametrize(
    "text, message",
    [
        ("-100 0 63.5\n0 100 23.5\n0 0 1\n", r"focal lengths must be positive, got fx = -100, fy = 100"),
        ("0 0 63.5\n0 100 23.5\n0 0 1\n", r"focal lengths must be positive, got fx = 0"),
        (
            "100 0 63.5\n0 100 23.5\n0 0 2\n",
            r"not a camera matrix, its bottom rows are .* \(expected 0 fy cy and 0 0 1\)",
        ),
        ("100 0 63.5\n0 100 23.5\n1 0 0\n", r"not a camera matrix"),
        ("100 0 nan\n0 100 23.5\n0 0 1\n", r"the intrinsics hold NaN or infinity"),
        ("100 0 63.5\n0 100 inf\n0 0 1\n", r"the intrinsics hold NaN or infinity"),
    ],
)
def test_a_bad_cam_txt_names_the_input_file(tmp_path, text, message):
    cam = tmp_path / "cam.txt"
    cam.write_text(text)
    with pytest.raises(ValueError, match=rf"^{cam}: {message}"):
        read_cam(cam)


def test_a_bad_cam_txt_fails_its_sequence_at_planning(synth, data, tmp_path):
    (data / "seq0001" / "cam.txt").write_text("100 0 nan\n0 100 23.5\n0 0 1\n")
    (data / "seq0000" / "cam.txt").write_text("100 0 700\n0 100 23.5\n0 0 1\n")  # a camera of larger frames
    out = tmp_path / "out"
    summary = run(cfg_for(synth, data, out), progress=False)
    assert summary.failed == ["seq0000", "seq0001"] and not summary.merged
    assert f"{data / 'seq0001' / 'cam.txt'}: the intrinsics hold NaN" in failure(out, "seq0001")
    assert "principal point (700, 23.5) lies outside the 128x48 frames" in failure(out, "seq0000")
    assert not (out / "image" / "seq0001" / "cam.txt").exists()
    assert not any((out / name).exists() for name in DATASET_FILES)


def test_calibration_files_of_kitti_and_cityscapes_are_checked(tmp_path):
    P = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])
    calib = tmp_path / "calib_cam_to_cam.txt"
    calib.write_text(calibration_text({"02": P * [[1], [1], [0]]}))
    with pytest.raises(ValueError, match=rf"{calib}: P_rect_02: not a camera matrix"):
        rectified_intrinsics(calib, "02")
    calib.write_text(calibration_text({"02": P * [[-1], [1], [1]]}))
    with pytest.raises(ValueError, match=r"P_rect_02: focal lengths must be positive"):
        rectified_intrinsics(calib, "02")
    camera = tmp_path / "aachen_000000_000019_camera.json"
    camera.write_text(json.dumps({"intrinsic": {"fx": 2262.5, "fy": 2265.3, "u0": "NaN", "v0": 513.1}}))
    with pytest.raises(ValueError, match=rf"{camera}: the intrinsics hold NaN"):
        read_camera_json(camera)


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"fx": math.nan}, "--fx must be a positive focal length"),
        ({"fx": math.inf}, "--fx must be a positive focal length"),
        ({"fx": 100.0, "cx": math.nan}, "--cx must be a principal point coordinate"),
    ],
)
def test_intrinsics_options_must_be_finite(spec, message):
    with pytest.raises(ValueError, match=message):
        CameraSpec(**spec)


def test_a_principal_point_option_outside_the_frames(tmp_path):
    with pytest.raises(ValueError, match=r"--cx/--cy: the principal point \(500, 9.5\) lies outside the 30x20 frames"):
        CameraSpec(fx=30.0, cx=500.0).matrix(20, 30)


# -- folders --------------------------------------------------------------------------------------


def test_an_output_that_is_or_holds_the_input_is_refused(synth, data, tmp_path):
    for out in (data, data.parent):
        with pytest.raises(ValueError, match=r"the output folder is the input .* or holds it \(choose an output"):
            build_plan(cfg_for(synth, data, out))
    assert not (data / STATE).exists() and not (data.parent / "image").exists()


def test_an_output_inside_the_input_is_no_sequence(synth, data):
    out = data / "annotated"
    assert run(cfg_for(synth, data, out), progress=False).merged
    again = run(cfg_for(synth, data, out), progress=False)  # OUT/image/<seq>/ holds no frames of its own
    assert again.skipped == ["seq0000", "seq0001"] and again.failed == []
    assert listed(out) == ["seq0000", "seq0001"]


def test_hidden_files_are_not_frames_of_kitti_or_cityscapes(tmp_path):
    data = tmp_path / "kitti" / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data"
    data.mkdir(parents=True)
    for t in range(2):
        cv2.imwrite(str(data / f"{t:010d}.png"), np.zeros((20, 30, 3), np.uint8))
        (data / f"._{t:010d}.png").write_bytes(b"\x00\x05\x16\x07")
    (tmp_path / "kitti" / "2011_09_26" / "calib_cam_to_cam.txt").write_text(calibration_text({}))
    seq = build_source("kitti", tmp_path / "kitti", camera="02").sequence("2011_09_26_drive_0001_sync_02")
    assert seq.stems == ["0000000000", "0000000001"]
    city = tmp_path / "cityscapes" / "leftImg8bit_sequence" / "train" / "aachen"
    city.mkdir(parents=True)
    for t in range(2):
        cv2.imwrite(str(city / f"aachen_000000_{t:06d}_leftImg8bit.png"), np.zeros((20, 30, 3), np.uint8))
        (city / f"._aachen_000000_{t:06d}_leftImg8bit.png").write_bytes(b"\x00\x05\x16\x07")
    assert build_source("cityscapes", tmp_path / "cityscapes").names() == ["aachen_000000_000000"]


# -- video ----------------------------------------------------------------------------------------


def test_hidden_and_broken_video_files(tmp_path):
    frames = [np.full((32, 48, 3), 10 * t, np.uint8) for t in range(4)]
    write_video(tmp_path / "clip.avi", frames)
    (tmp_path / "._clip.avi").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    (tmp_path / "empty.mp4").write_bytes(b"")
    source = build_source("video", tmp_path)
    assert source.names() == ["clip", "empty"]
    with pytest.raises(ValueError, match=r"empty.mp4: OpenCV cannot open it as a video"):
        len(source.sequence("empty"))


# -- detections file ------------------------------------------------------------------------------


def detections_file(path: Path, annotations: list, images: list | None = None) -> Path:
    images = images if images is not None else [{"id": 7, "file_name": "s/0.png", "height": 20, "width": 30}]
    path.write_text(json.dumps({"images": images, "annotations": annotations}))
    return path


def ann(segmentation, **kw) -> dict:
    return {"id": 5, "image_id": 7, "category_id": 3, "segmentation": segmentation} | kw


@pytest.mark.parametrize(
    "content, message",
    [
        ("", r"the file is empty \(expected a COCO JSON object"),
        ("  \n", r"the file is empty"),
        ('{"images": [], "annotations": []}', r"lists no images \(expected entries with file_name"),
        ('{"images": {}, "annotations": []}', r"expected a COCO dataset JSON object with 'images' and 'annotations'"),
        ('{"images": [{"id": 1, "file_name": "s/0.png"}], "annotations": {}}', r"'annotations' must be a list"),
        (
            '{"images": [{"id": 1, "file_name": "s/0.png"}, {"id": 1, "file_name": "s/1.png"}], "annotations": []}',
            r"images 's/0.png' and 's/1.png' share the id 1 \(every image needs its own id\)",
        ),
        (
            '{"images": [{"file_name": "s/0.png"}], "annotations": []}',
            r"image 's/0.png' has no 'id' \(an integer\), got None",
        ),
        (
            '{"images": [{"id": 1, "file_name": "s/0.png", "height": -2, "width": 30}], "annotations": []}',
            r"image 's/0.png': height must be a positive integer, got -2",
        ),
        (
            '{"images": [{"id": 1, "file_name": "s/0.png"}], "annotations": '
            '[{"id": 5, "image_id": 1, "category_id": 3, "segmentation": [], "score": NaN}]}',
            r"annotation 5: category_id must be an integer and score a number",
        ),
        *(
            (
                '{"images": [{"id": 1, "file_name": "s/0.png"}], "annotations": '
                f'[{{"id": 5, "image_id": 1, "category_id": 3, "segmentation": [], "score": {score}}}]}}',
                rf"annotation 5: category_id must be an integer and score a number in \[0, 1\], got 3 and {got}",
            )
            for score, got in (('"0.7"', "'0.7'"), ("87", "87"), ("-0.1", "-0.1"), ("true", "True"))
        ),
    ],
)
def test_a_malformed_detections_file_is_named(tmp_path, content, message):
    path = tmp_path / "detections.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=rf"^{path}: {message}"):
        CocoJsonSegmenter(path)


def box(h=20, w=30) -> np.ndarray:
    mask = np.zeros((h, w), bool)
    mask[2:8, 3:9] = True
    return mask


@pytest.mark.parametrize(
    "segmentation, message",
    [
        ({"size": [20, 30], "counts": [3, -2, 599]}, r"RLE counts hold a negative run \(-2\)"),
        ({"size": [20, 30], "counts": [3, 2]}, r"RLE runs add up to 5 pixels, but its size 20x30 has 600"),
        ({"size": [20, 30], "counts": "zz~"}, r"compressed RLE counts hold the character 'z'"),
        ({"size": [20, 30], "counts": rle.encode(box(10, 10))["counts"]}, r"RLE runs add up to 100 pixels"),
        ({"size": [-20, 30], "counts": "04"}, r"RLE size must be \[height, width\]"),
        ([[1, 1, 3, 1, 4]], r"a polygon needs x, y pairs of finite numbers; got 5 numbers"),
        ([[1, 1, 3, 1, 4, math.inf]], r"a polygon needs x, y pairs of finite numbers; got 6 numbers"),
        ([["a", 1, 2, 3, 4, 5]], r"a polygon must be a list of numbers"),
        ("mask.png", r"segmentation must be an RLE object or a list of polygons"),
    ],
)
def test_an_undecodable_segmentation_names_file_annotation_and_frame(tmp_path, segmentation, message):
    path = detections_file(tmp_path / "d.json", [ann(segmentation)])
    with pytest.raises(
        ValueError, match=rf"^{path}: annotation 5 of s/0.png: cannot decode its segmentation: {message}"
    ):
        CocoJsonSegmenter(path).lookup("s/0.png", 20, 30)


def test_a_lone_mask_of_another_size_is_not_stretched(tmp_path):
    images = [{"id": 7, "file_name": "s/0.png"}]  # no height/width to compare with
    path = detections_file(tmp_path / "d.json", [ann(rle.encode(box(10, 15)))], images)
    with pytest.raises(ValueError, match=r"annotation 5 of s/0.png: mask is 15x10 but the frame is 30x20"):
        CocoJsonSegmenter(path).lookup("s/0.png", 20, 30)
    # Of two masks of mixed sizes, the one that is not the frame's is named.
    anns = [ann(rle.encode(box()), id=1), ann(rle.encode(box(10, 15)), id=2)]
    path = detections_file(tmp_path / "d.json", anns, images)
    with pytest.raises(ValueError, match=r"annotation 2 of s/0.png: mask is 15x10"):
        CocoJsonSegmenter(path).lookup("s/0.png", 20, 30)


def test_an_image_entry_of_another_size_is_named(tmp_path):
    path = detections_file(tmp_path / "d.json", [ann(rle.encode(box()))])
    with pytest.raises(ValueError, match=r"image 's/0.png' is 30x20 but the frame is 60x40 \(was the file made"):
        CocoJsonSegmenter(path).lookup("s/0.png", 40, 60)


def test_polygons_without_image_size_are_drawn_at_the_frame_size(tmp_path):
    images = [{"id": 7, "file_name": "s/0.png"}]
    path = detections_file(tmp_path / "d.json", [ann([[3, 2, 9, 2, 9, 8, 3, 8]])], images)
    np.testing.assert_array_equal(CocoJsonSegmenter(path).lookup("s/0.png", 20, 30).masks[0], box())


def test_a_bad_detections_file_stops_the_run_before_any_sequence(synth, data, tmp_path):
    detections = json.loads((synth / "detections.json").read_text())
    detections["images"][1]["id"] = detections["images"][0]["id"]
    bad = tmp_path / "d.json"
    bad.write_text(json.dumps(detections))
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", "--input", str(data), "--output", str(out), "--detections", str(bad)])
    assert result.exit_code == 2 and f"{bad}: images " in result.output and "share the id" in result.output
    assert "Traceback" not in result.output and not (out / "image").exists()


# -- options --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, message",
    [
        (["--val-fraction", "1.5"], "--val-fraction must be in [0, 1), got 1.5"),
        (["--min-score", "-0.1"], "--min-score must be in [0, 1], got -0.1"),
        (["--raft-iters", "0"], "--raft-iters must be at least 1, got 0"),
        (["--jobs", "0"], "--jobs must be at least 1, got 0"),
        (["--every", "0"], "--every must be >= 1, got 0"),
        (["--height", "0", "--width", "10"], "--height and --width must be positive, got 0x10"),
        (["--fov", "180"], "--fov must be a horizontal field of view"),
        (["--camera", "02"], "--camera picks a KITTI raw camera"),
        (["--dataset", "kitty"], "unknown dataset preset 'kitty'"),
    ],
)
def test_bad_options_are_one_line_before_anything_is_written(synth, data, tmp_path, options, message):
    out = tmp_path / "out"
    args = ["run", "--input", str(data), "--output", str(out), "--detections", str(synth / "detections.json")]
    result = CliRunner().invoke(main, args + options)
    assert result.exit_code == 2 and message in result.output, result.output
    assert "Traceback" not in result.output and not (out / "image").exists()


@pytest.mark.parametrize(
    "class_map, message",
    [
        ({3: 1, 10: 6}, r"\[classes\] maps COCO categories \[10\], which are not among the moving classes kept"),
        ({3: 0}, r"\[classes\] gives class ids \{3: 0\}: a class id must be in 1..64 and not 10"),
        ({3: 1, 8: 10}, r"\[classes\] gives class ids \{8: 10\}"),
        ({3: 66}, r"larger ids overflow the uint16 id maps"),
    ],
)
def test_a_class_map_the_writers_cannot_write_is_refused_at_once(tmp_path, class_map, message):
    # Else a COCO id the writers lack fails the merge after every sequence; class 0 writes background.
    with pytest.raises(ValueError, match=message):
        resolve_config("folder", tmp_path, tmp_path / "out", class_map=class_map)


def test_more_tracks_than_kitti_mots_holds_names_the_file(tmp_path):
    from vis_annotate.instances import TrackedInstances

    frame = TrackedInstances(box()[None], np.array([1000]), np.array([3]), np.array([0.9], np.float32))
    with pytest.raises(ValueError, match=r"seq.txt: track id 1000 does not fit the KITTI-MOTS encoding.*split the"):
        write_mots(tmp_path / "seq.txt", [frame])
    assert not (tmp_path / "seq.txt").exists()


# -- polygons of fewer than 3 points: skipped with a warning, never a box nor an error -------------


def test_an_annotation_without_a_polygon_of_3_points_is_skipped_with_a_warning(tmp_path, caplog):
    square = [3, 2, 9, 2, 9, 8, 3, 8]  # the pixels of box()
    anns = [
        ann([[4.0, 5.0]], id=11),  # one point
        ann([[3, 2, 9, 8]], id=12),  # two points: pycocotools alone would draw the box (3, 2, 9, 8)
        ann([], id=13),
        ann([square], id=14),
        ann([[5, 5, 6, 6], [1, 1]], id=15),
    ]
    path = detections_file(tmp_path / "d.json", anns)
    with caplog.at_level("WARNING", logger="vis_annotate.models.segment"):
        dets = CocoJsonSegmenter(path).lookup("s/0.png", 20, 30)
    assert len(dets.masks) == 1
    np.testing.assert_array_equal(dets.masks[0], box())
    skipped = [r.getMessage() for r in caplog.records]
    assert skipped == [
        f"{path}: annotation 11 of s/0.png skipped: none of its 1 polygon(s) has 3 points",
        f"{path}: annotation 12 of s/0.png skipped: none of its 1 polygon(s) has 3 points",
        f"{path}: annotation 13 of s/0.png skipped: an empty list of polygons",
        f"{path}: annotation 15 of s/0.png skipped: none of its 2 polygon(s) has 3 points",
    ]


def test_a_short_polygon_beside_others_is_dropped_from_its_annotation(tmp_path, caplog):
    from pycocotools import mask as mask_utils

    square = [3, 2, 9, 2, 9, 8, 3, 8]
    triangle = [15, 10, 25, 10, 15, 18]
    path = detections_file(tmp_path / "d.json", [ann([[20, 2, 21, 2], square, [7, 7], triangle], id=21)])
    with caplog.at_level("WARNING", logger="vis_annotate.models.segment"):
        (mask,) = CocoJsonSegmenter(path).lookup("s/0.png", 20, 30).masks
    expected = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects([square, triangle], 20, 30)))
    np.testing.assert_array_equal(mask, expected.astype(bool))
    assert mask[2:8, 3:9].all() and mask.sum() > box().sum()  # both real polygons drawn
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}: annotation 21 of s/0.png: 2 of its 4 polygons have fewer than 3 points: dropped"
    ]


def test_crowd_regions_and_masks_of_no_pixel_are_skipped_with_a_warning(tmp_path, caplog):
    crowd = ann(rle.encode_uncompressed(box()), id=31)  # crowd regions come as uncompressed RLE
    nothing = ann(rle.encode(np.zeros((20, 30), bool)), id=32)
    outside = ann([[40, 40, 50, 40, 50, 50]], id=33)  # a polygon beyond the 30x20 frame
    anns = [crowd | {"iscrowd": 1}, nothing, outside, ann(rle.encode(box()), id=34, iscrowd=0)]
    path = detections_file(tmp_path / "d.json", anns)
    with caplog.at_level("WARNING", logger="vis_annotate.models.segment"):
        dets = CocoJsonSegmenter(path).lookup("s/0.png", 20, 30)
    assert len(dets.masks) == 1 and dets.masks[0].sum() == box().sum()  # annotation 34 only
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}: 1 annotation(s) with iscrowd set skipped: a crowd region is many objects, not one to track",
        f"{path}: annotation(s) [32, 33] of s/0.png skipped: their masks cover no pixel",
    ]
