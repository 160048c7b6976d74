"""Cityscapes as downloaded: snippets, camera files, the hood crop and its intrinsics, end to end."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from source_trees import CITYSCAPES_INTRINSIC, CITYSCAPES_SIZE, box_detections, write_cityscapes

from vis_annotate.cli import main
from vis_annotate.sources import CityscapesSource, FolderSource, build_source
from vis_annotate.sources.cityscapes import read_camera_json

# Background offsets in source pixels: 50 px is 20 px at 832 of 2048, past the static threshold.
MOVING = [0, 50, 100]
SNIPPETS = {
    ("train", "aachen", "000000", 0): MOVING,
    ("train", "aachen", "000000", 30): MOVING,  # same recording, after a gap: its own snippet
    ("val", "frankfurt", "000001", 7): [0, 50, 50, 100],  # frame 9 does not move
}
# aachen's second snippet has no camera file of its own: it takes its recording's.
CAMERAS = [("train", "aachen", "000000", 1), ("val", "frankfurt", "000001", 9)]
NAMES = ["aachen_000000_000000", "aachen_000000_000030", "frankfurt_000001_000007"]


def expected_K(out=(256, 832)) -> np.ndarray:
    """The camera file's K after cutting the bottom 256 of 1024 rows and resizing 2048x768 to 832x256."""
    c = CITYSCAPES_INTRINSIC
    sx, sy = out[1] / 2048, out[0] / 768
    return np.array(
        [
            [c["fx"] * sx, 0.0, (c["u0"] + 0.5) * sx - 0.5],
            [0.0, c["fy"] * sy, (c["v0"] + 0.5) * sy - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cityscapes")
    write_cityscapes(root, SNIPPETS, CAMERAS)
    return root


def preset_source(root):
    return build_source("cityscapes", root, height=256, width=832, crop_bottom=0.25)


def test_each_snippet_is_a_sequence_keeping_file_stems(tree):
    src = preset_source(tree)
    assert isinstance(src, CityscapesSource)
    assert src.names() == NAMES
    seq = src.sequence("aachen_000000_000030")
    assert seq.stems == [f"aachen_000000_0000{30 + t}_leftImg8bit" for t in range(3)]
    assert seq.frame_names[0] == "aachen_000000_000030_leftImg8bit.png"
    with pytest.raises(ValueError, match="no Cityscapes snippet 'aachen_000000_000005'"):
        src.sequence("aachen_000000_000005")


def test_hood_crop_and_resize_give_the_intrinsics_and_pixels(tree):
    src = preset_source(tree)
    for name in NAMES:
        K, guessed = src.sequence(name).intrinsics()
        assert not guessed
        np.testing.assert_allclose(K, expected_K(), rtol=0, atol=1e-9)
    # The output is the top 768 rows of the source frame, resized: compare with doing that by hand.
    seq = src.sequence(NAMES[0])
    source = cv2.imread(str(seq.files[0]))
    assert source.shape[:2] == CITYSCAPES_SIZE
    by_hand = cv2.resize(source[:768], (832, 256), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(seq.read(0), by_hand[..., ::-1])


def test_camera_file_errors_name_the_file(tree, tmp_path):
    bad = tmp_path / "x_camera.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=f"{bad}: not valid JSON"):
        read_camera_json(bad)
    bad.write_text(json.dumps({"intrinsic": {"fx": 1.0}}))
    with pytest.raises(ValueError, match=r'expected "intrinsic": \{"fx", "fy", "u0", "v0"\}'):
        read_camera_json(bad)
    write_cityscapes(tmp_path / "nocam", {("test", "berlin", "000000", 0): MOVING}, [])
    with pytest.raises(
        FileNotFoundError, match=r"no camera file for snippet berlin_000000_000000.*camera_trainvaltest"
    ):
        build_source("cityscapes", tmp_path / "nocam").sequence("berlin_000000_000000").intrinsics()


def test_prepared_scenes_are_read_as_they_are(tmp_path):
    scene = tmp_path / "aachen_000000_000019_0"
    scene.mkdir()
    for t in range(3):
        cv2.imwrite(str(scene / f"aachen_000000_{t:06d}.jpg"), np.full((256, 832, 3), 40, np.uint8))
    src = preset_source(tmp_path)
    assert isinstance(src, FolderSource)
    # No second hood crop on frames that were cropped when they were prepared.
    assert src.sequence("aachen_000000_000019_0").read(0).shape == (256, 832, 3)


def test_end_to_end_with_the_preset(tree, tmp_path):
    detections = tmp_path / "det.json"
    src = preset_source(tree)
    box_detections(detections, {n: src.sequence(n).frame_names for n in NAMES}, 256, 832)
    out = tmp_path / "out"
    args = ["run", "--dataset", "cityscapes", "--input", str(tree), "--output", str(out)]
    args += ["--segmenter", "coco-json", "--detections", str(detections), "--flow", "dis"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    for name in NAMES:
        np.testing.assert_allclose(np.loadtxt(out / "image" / name / "cam.txt"), expected_K(), rtol=0, atol=1e-9)
        jpgs = sorted((out / "image" / name).glob("*.jpg"))
        assert all(cv2.imread(str(p)).shape == (256, 832, 3) for p in jpgs)
        assert len(list((out / "flow_f" / name).glob("*.flo"))) == len(jpgs) - 1
    # The preset drops static frames: frame 9 of frankfurt repeats frame 8.
    stems = [p.stem for p in sorted((out / "image" / NAMES[2]).glob("*.jpg"))]
    assert stems == [f"frankfurt_000001_0000{f:02d}_leftImg8bit" for f in (7, 8, 10)]
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["sequences"]) == NAMES and manifest["split"]["held_out"] == []


def test_a_plan_lists_each_city_and_camera_folder_once(tree, monkeypatch):
    """A city holds hundreds of snippets: listing its folder again for each made planning quadratic."""
    listed: list[Path] = []
    iterdir = Path.iterdir

    def counted(self):
        listed.append(self)
        return iterdir(self)

    monkeypatch.setattr(Path, "iterdir", counted)
    src = preset_source(tree)
    sequences = [src.sequence(name) for name in src.names()]
    assert [len(seq) for seq in sequences] == [3, 3, 4]
    assert len(listed) == len(set(listed))  # aachen's frames and cameras once, for its two snippets
    assert sequences[1].calibration.name == "aachen_000000_000001_camera.json"  # its recording's
