"""The segmenters: detections imported from COCO JSON, and the Mask R-CNN wrapper on weights made here."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from model_weights import save_maskrcnn

from vis_annotate import rle
from vis_annotate.models.segment import CocoJsonSegmenter, MaskRCNNSegmenter, build_segmenter
from vis_annotate.sources import FolderSource, build_source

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
        # pycocotools fills pixel (x, y) when its square [x, x+1) x [y, y+1) lies inside the polygon:
        # this rectangle is exactly pixels 22..29 x 5..14, the L-shape exactly d.
        {"id": 3, "image_id": 7, "category_id": 8, "segmentation": [[22, 5, 30, 5, 30, 15, 22, 15]]},
        {"id": 4, "image_id": 7, "category_id": 3, "segmentation": [[2, 2, 10, 2, 10, 6, 6, 6, 6, 12, 2, 12]]},
    ]
    d = box_mask(2, 6, 2, 10) | box_mask(6, 12, 2, 6)
    dets = CocoJsonSegmenter(write_json(tmp_path / "d.json", anns)).lookup("seq/000000.png", H, W)
    assert dets.category_ids.tolist() == [3, 1, 8, 3]
    np.testing.assert_allclose(dets.scores, [0.9, 0.8, 1.0, 1.0])
    for got, expected in zip(dets.masks, [a, b, c, d]):
        np.testing.assert_array_equal(got, expected)


def test_score_and_class_filters(tmp_path):
    m = rle.encode(box_mask(2, 10, 3, 9))
    anns = [
        {"id": 1, "image_id": 7, "category_id": 3, "segmentation": m, "score": 0.4},
        {"id": 2, "image_id": 7, "category_id": 10, "segmentation": m, "score": 0.9},  # traffic light
        {"id": 3, "image_id": 7, "category_id": 1, "segmentation": m, "score": 0.6},
    ]
    dets = CocoJsonSegmenter(write_json(tmp_path / "d.json", anns), min_score=0.5).lookup("seq/000000.png", H, W)
    assert dets.category_ids.tolist() == [1]


def test_masks_are_cropped_and_resized_as_the_frames(tmp_path):
    import cv2

    folder = tmp_path / "input" / "seq"
    folder.mkdir(parents=True)
    for t in range(2):
        cv2.imwrite(str(folder / f"{t:06d}.png"), np.zeros((H, W, 3), np.uint8))
    # The bottom quarter is cut (the hood), then the 18x32 rows kept are halved to 9x16.
    seq = build_source("folder", tmp_path / "input", height=9, width=16, crop_bottom=0.25).sequence("seq")
    anns = [{"id": 1, "image_id": 7, "category_id": 3, "segmentation": rle.encode(box_mask(0, 12, 0, 16))}]
    dets = CocoJsonSegmenter(write_json(tmp_path / "d.json", anns))(seq, 0, seq.read(0))
    assert dets.masks.shape == (1, 9, 16)
    np.testing.assert_array_equal(dets.masks[0], np.pad(np.ones((6, 8), bool), ((0, 3), (0, 8))))
    # Masks of a segmenter run on the frames as written (9x16) are taken as they are...
    written = np.zeros((9, 16), bool)
    written[1:4, 2:5] = True
    images = [{"id": 7, "file_name": "seq/000000.png"}]
    anns = [{"id": 1, "image_id": 7, "category_id": 3, "segmentation": rle.encode(written)}]
    dets = CocoJsonSegmenter(write_json(tmp_path / "d.json", anns, images))(seq, 0, seq.read(0))
    np.testing.assert_array_equal(dets.masks[0], written)
    # ...and masks of any other size are named, never stretched.
    anns = [{"id": 1, "image_id": 7, "category_id": 3, "segmentation": rle.encode(np.ones((12, 16), bool))}]
    with pytest.raises(ValueError, match=r"annotation 1 of seq/000000.png: mask is 16x12 but the frame is 32x24"):
        CocoJsonSegmenter(write_json(tmp_path / "d.json", anns, images))(seq, 0, seq.read(0))


def test_frames_absent_from_the_file_have_no_detections(tmp_path):
    imported = CocoJsonSegmenter(write_json(tmp_path / "d.json", []))
    assert not imported.has("seq/000001.png")
    assert len(imported.lookup("seq/000001.png", H, W)) == 0


def test_the_segmenter_interface_looks_frames_up_by_their_sequence_name(tmp_path):
    # (sequence, index, rgb) -> Detections: the importer finds frame 1 of "seq" by its file name.
    import cv2

    folder = tmp_path / "input" / "seq"
    folder.mkdir(parents=True)
    for t in range(3):
        cv2.imwrite(str(folder / f"{t:06d}.png"), np.zeros((H, W, 3), np.uint8))
    seq = FolderSource(tmp_path / "input").sequence("seq")
    images = [{"id": t, "file_name": f"seq/{t:06d}.png", "height": H, "width": W} for t in range(3)]
    anns = [{"id": 1, "image_id": 1, "category_id": 1, "segmentation": rle.encode(box_mask(3, 9, 4, 8))}]
    detect = build_segmenter("coco-json", path=write_json(tmp_path / "d.json", anns, images))
    rgb = seq.read(1)
    assert [len(detect(seq, t, rgb)) for t in range(3)] == [0, 1, 0]
    np.testing.assert_array_equal(detect(seq, 1, rgb).masks[0], box_mask(3, 9, 4, 8))
    with pytest.raises(ValueError, match="unknown segmenter 'sam'"):
        build_segmenter("sam")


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
        CocoJsonSegmenter(p)
    assert "bad.json" in str(e.value)


def test_undecodable_segmentation_names_annotation_and_frame(tmp_path):
    anns = [{"id": 42, "image_id": 7, "category_id": 3, "segmentation": {"size": [H, W], "counts": 17}}]
    imported = CocoJsonSegmenter(write_json(tmp_path / "d.json", anns))
    with pytest.raises(ValueError, match=r"annotation 42 of seq/000000.png"):
        imported.lookup("seq/000000.png", H, W)


def test_mask_size_must_match_the_image_entry(tmp_path):
    anns = [{"id": 1, "image_id": 7, "category_id": 3, "segmentation": rle.encode(np.ones((H + 1, W), bool))}]
    with pytest.raises(ValueError, match=rf"annotation 1 of seq/000000.png: mask is {W}x{H + 1} but the frame"):
        CocoJsonSegmenter(write_json(tmp_path / "d.json", anns)).lookup("seq/000000.png", H, W)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="does not exist"):
        CocoJsonSegmenter("/nonexistent/d.json")


SMALL = {"min_size": 128, "max_size": 160}  # Mask R-CNN's resize for the 96x128 test frames (fast on a CPU)


@pytest.fixture(scope="module")
def maskrcnn_weights(tmp_path_factory):
    return save_maskrcnn(tmp_path_factory.mktemp("weights") / "maskrcnn.pth")


@pytest.fixture(scope="module")
def maskrcnn(maskrcnn_weights):
    seg = MaskRCNNSegmenter(maskrcnn_weights, model="v1", min_score=0.5, device="cpu")
    seg.net.transform.min_size, seg.net.transform.max_size = (SMALL["min_size"],), SMALL["max_size"]
    return seg


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(2)]


@pytest.fixture(scope="module")
def one_at_a_time(maskrcnn, frames):
    return [maskrcnn(None, 0, rgb) for rgb in frames]  # the network needs only the pixels


def test_maskrcnn_keeps_what_torchvision_keeps_at_its_own_threshold(maskrcnn_weights, frames, one_at_a_time):
    # The wrapper drops boxes under min_score before the mask head; torchvision's own model, at its
    # default box threshold 0.05 and filtered afterwards, must keep the same boxes with the same scores.
    from torchvision.models.detection import maskrcnn_resnet50_fpn

    ref = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=91, **SMALL)
    ref.load_state_dict(torch.load(maskrcnn_weights, weights_only=True))
    ref.eval().roi_heads.mask_roi_pool = None  # boxes only
    with torch.no_grad():
        outputs = ref([torch.from_numpy(rgb).permute(2, 0, 1).float() / 255 for rgb in frames])
    for out, dets in zip(outputs, one_at_a_time):
        labels, scores = out["labels"].numpy(), out["scores"].numpy()
        assert (labels[scores >= 0.5] == 10).any()  # traffic lights scored high: the class filter works
        keep = np.isin(labels, [1, 2, 3, 4, 6, 7, 8]) & (scores >= 0.5)
        assert 5 <= keep.sum() < 100 and set(labels[keep]) <= {1, 3}
        assert dets.category_ids.tolist() == labels[keep].tolist()
        np.testing.assert_allclose(dets.scores, scores[keep], rtol=1e-6)
        # masks fill their boxes: the box of each mask is the detection's box, to the pixel
        for mask, (x0, y0, x1, y1) in zip(dets.masks, out["boxes"][keep].numpy()):
            ys, xs = np.nonzero(mask)
            np.testing.assert_allclose([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], [x0, y0, x1, y1], atol=1.5)
        assert dets.masks.shape[1:] == (96, 128) and dets.masks.dtype == bool


def test_maskrcnn_on_a_batch_gives_what_it_gives_one_frame_at_a_time(maskrcnn, frames, one_at_a_time):
    # Tolerance: the same detections in the same order, scores to 1e-5, masks to 0.1% of their pixels
    # (a batch may pick other convolution kernels, rounding differently).
    batched = maskrcnn.batch(None, [0, 1], frames)
    assert len(batched) == len(frames)
    for got, expected in zip(batched, one_at_a_time):
        assert got.category_ids.tolist() == expected.category_ids.tolist()
        np.testing.assert_allclose(got.scores, expected.scores, atol=1e-5)
        assert (got.masks != expected.masks).sum() <= 1e-3 * expected.masks.sum()
    assert maskrcnn.predict([]) == []


def test_maskrcnn_filters_and_binarises_what_the_network_returns(maskrcnn, monkeypatch):
    soft = torch.zeros(4, 1, 6, 8)
    soft[:, 0, 1:3, 2:5] = 0.8
    soft[:, 0, 4, 4] = 0.5  # exactly at the threshold: not in the mask
    output = {
        "labels": torch.tensor([1, 10, 3, 8]),
        "scores": torch.tensor([0.9, 0.95, 0.2, 0.51]),
        "masks": soft,
    }
    monkeypatch.setattr(maskrcnn, "net", lambda images: [output] * len(images))
    dets = maskrcnn.predict([np.zeros((6, 8, 3), np.uint8)])[0]
    assert dets.category_ids.tolist() == [1, 8]  # traffic light dropped, the car scored under 0.5 too
    np.testing.assert_allclose(dets.scores, [0.9, 0.51])
    expected = np.zeros((6, 8), bool)
    expected[1:3, 2:5] = True
    np.testing.assert_array_equal(dets.masks[0], expected)
    np.testing.assert_array_equal(dets.masks[1], expected)
    with pytest.raises(ValueError, match="of one size"):
        maskrcnn.predict([np.zeros((6, 8, 3), np.uint8), np.zeros((6, 9, 3), np.uint8)])


def test_maskrcnn_describes_what_produces_its_detections(maskrcnn, maskrcnn_weights):
    import hashlib

    record = maskrcnn.describe()
    sha = hashlib.sha256(maskrcnn_weights.read_bytes()).hexdigest()
    assert record == {
        "method": "maskrcnn",
        "model": "maskrcnn_resnet50_fpn",
        "weights": {"file": "maskrcnn.pth", "sha256": sha[:12]},
        "min_score": 0.5,
        "mask_threshold": 0.5,
        "classes": [1, 2, 3, 4, 6, 7, 8],
        "device": "cpu",
        "dtype": "float32",
    }


def test_maskrcnn_without_weights_says_where_to_put_them(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="torch hub cache"):
        MaskRCNNSegmenter(model="v2")


def test_maskrcnn_weights_of_another_model_are_one_clear_error(tmp_path):
    path = tmp_path / "other.pth"
    torch.save({"conv.weight": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match="other.pth: not the weights of this Mask R-CNN v1 model"):
        MaskRCNNSegmenter(path, model="v1")
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="other.pth: not a Mask R-CNN v1 state_dict torch can load"):
        MaskRCNNSegmenter(path, model="v1")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_maskrcnn_on_cuda_in_fp32_and_fp16_keeps_the_contract(maskrcnn_weights, frames, one_at_a_time):
    # Not yet run on a GPU: the detections' contract, and about the CPU's number of detections.
    for precision in ("fp32", "fp16"):
        seg = MaskRCNNSegmenter(maskrcnn_weights, model="v1", min_score=0.5, device="cuda", precision=precision)
        seg.net.transform.min_size, seg.net.transform.max_size = (SMALL["min_size"],), SMALL["max_size"]
        for dets, on_cpu in zip(seg.batch(None, [0, 1], frames), one_at_a_time):
            assert dets.masks.shape[1:] == (96, 128) and dets.masks.dtype == bool
            assert dets.scores.dtype == np.float32 and (dets.scores >= 0.5).all()
            assert set(dets.category_ids.tolist()) <= {1, 3}
            assert abs(len(dets) - len(on_cpu)) <= max(2, 0.2 * len(on_cpu))
