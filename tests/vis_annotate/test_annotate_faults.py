"""vis-annotate where its output meets the trainer: a detections file with its own label map, a
detections file with a segmenter that would ignore it, damaged video frames. Each test builds the
fault and checks the message, the exit status and what is on disk."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from vis_annotate.cli import main
from vis_annotate.config import resolve_config
from vis_annotate.models.segment import COCO_CATEGORIES, CocoJsonSegmenter
from vis_annotate.synth import generate

H, W = 48, 128


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    generate(root, preset="clean", sequences=1, frames=4, height=H, width=W, seed=1)
    return root


def _relabelled(detections: dict, ids: dict[int, int], names: dict[int, str]) -> dict:
    """The detections with the category ids renumbered ``ids`` and ``categories`` naming them."""
    annotations = [{**a, "category_id": ids[a["category_id"]]} for a in detections["annotations"]]
    out = {**detections, "annotations": annotations}
    out["categories"] = [{"id": i, "name": n} for i, n in names.items()]
    return out


def test_a_label_map_of_its_own_is_placed_by_category_name(synth, tmp_path):
    detections = json.loads((synth / "detections.json").read_text())
    used = sorted({a["category_id"] for a in detections["annotations"]})
    assert 3 in used and 1 in used  # cars and people
    ids = {coco: k + 1 for k, coco in enumerate(reversed(used))}  # a segmenter's own numbering: 1 is not person
    names = {k: COCO_CATEGORIES[coco] for coco, k in ids.items()}
    names[ids[1]] = "pedestrian"
    mapped = tmp_path / "own_labels.json"
    mapped.write_text(json.dumps(_relabelled(detections, ids, names)))
    a, b = CocoJsonSegmenter(synth / "detections.json"), CocoJsonSegmenter(mapped)
    for name in a.example_names(4):
        da, db = a.lookup(name, H, W), b.lookup(name, H, W)
        np.testing.assert_array_equal(da.category_ids, db.category_ids)
        np.testing.assert_array_equal(da.masks, db.masks)

    # Through the command: the same id maps as with the COCO-numbered file (cars stay cars).
    outs = []
    for k, path in enumerate([synth / "detections.json", mapped]):
        out = tmp_path / f"out{k}"
        args = ["run", "--input", str(synth / "input"), "--output", str(out), "--detections", str(path)]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
        outs.append(out)
    maps = [sorted((out / "instances").rglob("*.png")) for out in outs]
    assert len(maps[0]) == 4
    for pa, pb in zip(*maps):
        ia, ib = (cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in (pa, pb))
        np.testing.assert_array_equal(ia, ib)
    classes = {int(v) // 1000 for p in maps[0] for v in np.unique(cv2.imread(str(p), cv2.IMREAD_UNCHANGED)) if v}
    assert classes >= {1, 2}  # KITTI-MOTS cars and pedestrians both present


def test_a_label_map_it_cannot_place_is_refused_naming_the_file(synth, tmp_path):
    detections = json.loads((synth / "detections.json").read_text())
    used = sorted({a["category_id"] for a in detections["annotations"]})
    ids = {coco: k + 1 for k, coco in enumerate(used)}
    names = {k: COCO_CATEGORIES[coco] for coco, k in ids.items()}
    names[ids[3]] = "vehicle"  # no COCO category
    bad = tmp_path / "own_labels.json"
    bad.write_text(json.dumps(_relabelled(detections, ids, names)))
    out = tmp_path / "out"
    args = ["run", "--input", str(synth / "input"), "--output", str(out), "--detections", str(bad)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    assert f"{bad}: annotation " in result.output
    assert f"category {ids[3]} 'vehicle' is no COCO category" in result.output
    assert "Traceback" not in result.output and not (out / "image").exists()

    detections["categories"] = [{"id": 3, "name": "car"}]  # annotations of ids it does not list
    bad.write_text(json.dumps(detections))
    with pytest.raises(ValueError, match=rf"^{bad}: annotation \S+: category_id 1 is not in 'categories'"):
        CocoJsonSegmenter(bad)


def test_detections_with_a_mask_rcnn_preset_import_them_or_are_refused(synth, tmp_path):
    detections = str(synth / "detections.json")
    cfg = resolve_config("video", synth / "input", tmp_path / "out", detections=detections)
    assert cfg.segmenter == "coco-json" and cfg.detections == detections  # given, so imported
    out = tmp_path / "out"
    args = ["run", "--dataset", "video", "--input", str(synth / "input"), "--output", str(out)]
    result = CliRunner().invoke(main, [*args, "--detections", detections, "--segmenter", "maskrcnn"])
    assert result.exit_code == 2
    assert f"--detections {detections} would be unused: the segmenter is maskrcnn" in result.output
    assert "Traceback" not in result.output and not out.exists()


def _moving_frames(n: int = 16, h: int = 64, w: int = 96) -> list[np.ndarray]:
    """BGR frames of a textured scene panning 4 pixels a frame (every block changes)."""
    rng = np.random.default_rng(0)
    scene = cv2.GaussianBlur((rng.random((h, w + 4 * n, 3)) * 255).astype(np.uint8), (7, 7), 2)
    return [np.ascontiguousarray(scene[:, 4 * t : 4 * t + w]) for t in range(n)]


def _garble_frame(path: Path, index: int) -> None:
    """Overwrite part of the entropy-coded data of MJPG frame ``index`` (its headers kept, so it still decodes)."""
    data = bytearray(path.read_bytes())
    starts = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    scan = data.index(b"\xff\xda", starts[index])  # start of scan: the compressed pixels follow
    data[scan + 300 : scan + 700] = np.random.default_rng(1).integers(0, 256, 400, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))


def test_a_damaged_video_frame_fails_its_sequence_naming_file_and_frame(tmp_path):
    from source_trees import box_detections, write_video

    from vis_annotate.sources import build_source

    videos = tmp_path / "videos"
    videos.mkdir()
    frames = _moving_frames()
    write_video(videos / "good.avi", frames)
    write_video(videos / "bad.avi", frames)
    write_video(videos / "still.avi", [frames[0]] * 3 + frames[:5] + [frames[4]] * 3)  # stops: not damage
    _garble_frame(videos / "bad.avi", 9)
    source = build_source("video", videos)
    assert len(source.sequence("good")) == 16 and len(source.sequence("still")) == 11
    damaged = rf"^{videos / 'bad.avi'}: frame 9 is damaged: \d+% of it is a copy of frame 8"
    with pytest.raises(ValueError, match=damaged):
        len(source.sequence("bad"))

    names = {name: [f"{t:06d}.jpg" for t in range(n)] for name, n in [("good", 16), ("bad", 16), ("still", 11)]}
    detections = tmp_path / "detections.json"
    box_detections(detections, names, 64, 96)
    out = tmp_path / "out"
    args = ["run", "--dataset", "video", "--input", str(videos), "--output", str(out), "--detections", str(detections)]
    args += ["--flow", "dis"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1, result.output
    assert "2 annotated" in result.output and "1 failed" in result.output
    failed = json.loads((out / ".state" / "bad" / "failed.json").read_text())["error"]
    assert "bad.avi: frame 9 is damaged" in failed
    manifest = json.loads((out / "manifest.json").read_text())
    assert "frame 9 is damaged" in json.dumps(manifest)
    assert not (out / "image" / "bad").exists() or not any((out / "image" / "bad").glob("*.jpg"))
