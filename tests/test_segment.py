"""Importing detections from COCO JSON, and the Mask R-CNN wrapper on weights made here."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from vis_annotate import rle
from vis_annotate.segment import CocoJsonDetections, MaskRCNNSegmenter

H, W = 24, 32


def box_mask(y0, y1, x0, x1):
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def write_json(path, annotations, images=None):
    images = images or [{"id": 7, "file_name": "seq/000000.png", "height": H, "width": W}]
    path.write_text(json.dumps({"images": images, "annotations": annotations, "categories": []}))
    return path


def test_every_segmentation_encoding_decodes(tmp_path):
    a, b, c = box_mask(2, 10, 3, 9), box_mask(12, 20, 4, 20), box_mask(5, 15, 22, 30)
    anns = [
        {"id": 1, "image_id": 7, "category_id": 3, "segmentation": rle.encode(a), "score": 0.9},
        {"id": 2, "image_id": 7, "category_id": 1, "segmentation": rle.encode_uncompressed(b), "score": 0.8},
        # Polygon around pixel centres 22..29 x 5..14 covers exactly those pixels.
        {"id": 3, "image_id": 7, "category_id": 8, "segmentation": [[21.5, 4.5, 29.5, 4.5, 29.5, 14.5, 21.5, 14.5]]},
    ]
    dets = CocoJsonDetections(write_json(tmp_path / "d.json", anns))("seq", "000000.png", H, W)
    assert dets.category_ids.tolist() == [3, 1, 8]
    np.testing.assert_allclose(dets.scores, [0.9, 0.8, 1.0])
    np.testing.assert_array_equal(dets.masks[0], a)
    np.testing.assert_array_equal(dets.masks[1], b)
    poly = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(anns[2]["segmentation"], H, W))).astype(bool)
    np.testing.assert_array_equal(dets.masks[2], poly)
    assert abs(int(dets.masks[2].sum()) - int(c.sum())) <= 20


def test_score_and_class_filters(tmp_path):
    m = rle.encode(box_mask(2, 10, 3, 9))
    anns = [
        {"id": 1, "image_id": 7, "category_id": 3, "segmentation": m, "score": 0.4},
        {"id": 2, "image_id": 7, "category_id": 10, "segmentation": m, "score": 0.9},  # traffic light
        {"id": 3, "image_id": 7, "category_id": 1, "segmentation": m, "score": 0.6},
    ]
    dets = CocoJsonDetections(write_json(tmp_path / "d.json", anns), min_score=0.5)("seq", "000000.png", H, W)
    assert dets.category_ids.tolist() == [1]


def test_masks_follow_resized_frames(tmp_path):
    anns = [{"id": 1, "image_id": 7, "category_id": 3, "segmentation": rle.encode(box_mask(0, 12, 0, 16))}]
    dets = CocoJsonDetections(write_json(tmp_path / "d.json", anns))("seq", "000000.png", H // 2, W // 2)
    assert dets.masks.shape == (1, H // 2, W // 2)
    np.testing.assert_array_equal(dets.masks[0], np.pad(np.ones((6, 8), bool), ((0, 6), (0, 8))))


def test_frames_absent_from_the_file_have_no_detections(tmp_path):
    imported = CocoJsonDetections(write_json(tmp_path / "d.json", []))
    assert not imported.has("seq", "000001.png")
    assert len(imported("seq", "000001.png", H, W)) == 0


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        ('{"images": []}', "'images' and 'annotations'"),
        ('{"images": [{"id": 1}], "annotations": []}', "no 'file_name'"),
        (
            '{"images": [], "annotations": [{"id": 5, "image_id": 3, "category_id": 1, "segmentation": []}]}',
            "unknown image_id 3",
        ),
        ('{"images": [], "annotations": [{"id": 5}]}', "lacks image_id"),
        (
            '{"images": [{"id": 1, "file_name": "s/a.png"}, {"id": 2, "file_name": "s/a.png"}], "annotations": []}',
            "twice",
        ),
        (
            '{"images": [{"id": 1, "file_name": "s/a.png"}], '
            '"annotations": [{"id": 5, "image_id": 1, "category_id": "car", "segmentation": []}]}',
            "category_id must be an integer",
        ),
    ],
)
def test_malformed_files_name_the_file(tmp_path, content, message):
    p = tmp_path / "bad.json"
    p.write_text(content)
    with pytest.raises(ValueError, match=message) as e:
        CocoJsonDetections(p)
    assert "bad.json" in str(e.value)


def test_undecodable_segmentation_names_annotation_and_frame(tmp_path):
    anns = [{"id": 42, "image_id": 7, "category_id": 3, "segmentation": {"size": [H, W], "counts": 17}}]
    imported = CocoJsonDetections(write_json(tmp_path / "d.json", anns))
    with pytest.raises(ValueError, match=r"annotation 42 of seq/000000.png"):
        imported("seq", "000000.png", H, W)


def test_mask_size_must_match_the_image_entry(tmp_path):
    anns = [{"id": 1, "image_id": 7, "category_id": 3, "segmentation": rle.encode(np.ones((H + 1, W), bool))}]
    with pytest.raises(ValueError, match="but the image entry says"):
        CocoJsonDetections(write_json(tmp_path / "d.json", anns))("seq", "000000.png", H, W)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="does not exist"):
        CocoJsonDetections("/nonexistent/d.json")


def test_maskrcnn_loads_a_local_state_dict_and_keeps_moving_classes(tmp_path):
    import torch
    from torchvision.models.detection import maskrcnn_resnet50_fpn

    torch.manual_seed(0)
    net = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=91)
    path = tmp_path / "maskrcnn.pth"
    torch.save(net.state_dict(), path)
    seg = MaskRCNNSegmenter(path, model="v1", min_score=0.0, device="cpu")
    # Random weights detect arbitrary classes; the wrapper keeps only the moving ones, binarised.
    seg.net.roi_heads.score_thresh = 0.0
    seg.net.transform.min_size, seg.net.transform.max_size = (128,), 160
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    dets = seg(rgb)
    assert dets.masks.shape[1:] == (96, 128) and dets.masks.dtype == bool
    assert set(dets.category_ids.tolist()) <= {1, 2, 3, 4, 6, 7, 8}


def test_maskrcnn_without_weights_says_where_to_put_them(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="torch hub cache"):
        MaskRCNNSegmenter(model="v2")
