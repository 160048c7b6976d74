"""Writers of the on-disk contract, each read back with the reference reader."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from official_loader import load_scene_like_official
from pycocotools import mask as mask_utils

from vis_annotate.classes import track_category
from vis_annotate.instances import TrackedInstances
from vis_annotate.writers.atomic import atomic_path, write_bytes, write_json
from vis_annotate.writers.instadm import (
    read_flow,
    segmentation_stack,
    write_cam,
    write_flow,
    write_image,
    write_segmentation,
)
from vis_annotate.writers.instance_map import read_instance_map, write_instance_map
from vis_annotate.writers.mots import write_mots
from vis_annotate.writers.split import read_split, split_group, split_sequences, write_split
from vis_annotate.writers.ytvis import merge_ytvis, read_json, video_ids, ytvis_results, ytvis_sequence

H, W = 32, 48
CAR, PERSON = 3, 1  # COCO ids
K = np.array([[241.5, 0.0, 23.5], [0.0, 240.25, 15.5], [0.0, 0.0, 1.0]])


def boxes(*objects: tuple[int, int, int, int, int, int], scores: list[float] | None = None) -> TrackedInstances:
    """Tracked instances of one 32x48 frame from ``(track_id, coco_id, y0, y1, x0, x1)`` boxes."""
    if not objects:
        return TrackedInstances.empty(H, W)
    masks = np.zeros((len(objects), H, W), bool)
    for k, (_, _, y0, y1, x0, x1) in enumerate(objects):
        masks[k, y0:y1, x0:x1] = True
    return TrackedInstances(
        masks,
        np.array([o[0] for o in objects], np.int64),
        np.array([o[1] for o in objects], np.int64),
        np.array(scores or [0.9] * len(objects), np.float32),
    )


def no_temp_files(folder: Path) -> bool:
    return not any(p.name.endswith(".tmp") for p in folder.rglob("*"))


# --------------------------------------------------------------------------- Insta-DM files


class TestImage:
    def test_round_trip_keeps_rgb_order(self, tmp_path):
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[..., 0] = 200  # red
        rgb[:, W // 2 :, 2] = 100  # some blue on the right half
        path = tmp_path / "image" / "seq" / "0000000000.jpg"
        write_image(path, rgb, quality=100)
        back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        assert back.shape == rgb.shape
        error = np.abs(back.astype(int) - rgb)
        assert error.mean() < 2, "JPEG at quality 100 should be near lossless"
        assert error[:, :8].max() <= 4 and error[:, -8:].max() <= 4, "channels swapped?"
        assert no_temp_files(tmp_path)

    def test_bytes_are_those_of_the_bgr_copy_encoded(self, tmp_path):
        """The channel swap by cv2.cvtColor writes the bytes numpy's reversed copy did."""
        rgb = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
        write_image(tmp_path / "a.jpg", rgb, quality=90)
        ok, expected = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok and (tmp_path / "a.jpg").read_bytes() == expected.tobytes()

    @pytest.mark.parametrize("bad", [np.zeros((H, W), np.uint8), np.zeros((H, W, 3), np.float32)])
    def test_rejects_bad_input_naming_file(self, tmp_path, bad):
        with pytest.raises(ValueError, match="x.jpg"):
            write_image(tmp_path / "x.jpg", bad)
        assert not (tmp_path / "x.jpg").exists()


def test_cam_reads_back_with_genfromtxt(tmp_path):
    path = tmp_path / "image" / "seq" / "cam.txt"
    write_cam(path, K)
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and all(len(line.split()) == 3 for line in lines)
    np.testing.assert_array_equal(np.genfromtxt(path).astype(np.float64).reshape(3, 3), K)
    with pytest.raises(ValueError, match="cam.txt"):
        write_cam(path, np.eye(4))


class TestSegmentation:
    def test_shape_dtype_channel0_and_area_order(self, tmp_path):
        frame = boxes(
            (1, CAR, 0, 4, 0, 4),  # area 16
            (2, PERSON, 10, 20, 10, 20),  # area 100
            (3, CAR, 25, 30, 30, 40),  # area 50
        )
        path = tmp_path / "segmentation" / "seq" / "0000000000.npy"
        write_segmentation(path, frame)
        stack = np.load(path)
        assert stack.dtype == np.uint8 and stack.shape == (4, H, W)
        assert not stack[0].any(), "channel 0 must be empty"
        assert set(np.unique(stack)) == {0, 1}
        assert stack.reshape(4, -1).sum(1).tolist() == [0, 100, 50, 16]
        np.testing.assert_array_equal(stack[1], frame.masks[1])
        assert no_temp_files(tmp_path)

    def test_equal_areas_ordered_by_track_id_and_empty_masks_dropped(self):
        frame = boxes((7, CAR, 0, 5, 0, 5), (2, CAR, 10, 15, 10, 15), (4, CAR, 0, 0, 0, 0))
        stack = segmentation_stack(frame)
        assert stack.shape == (3, H, W)
        np.testing.assert_array_equal(stack[1], frame.masks[1])  # track 2 before track 7
        np.testing.assert_array_equal(stack[2], frame.masks[0])

    def test_bytes_are_those_of_np_save(self, tmp_path):
        """Header and array written apart give the file np.save gives."""
        frame = boxes((1, CAR, 0, 4, 0, 4), (2, PERSON, 10, 20, 10, 20))
        write_segmentation(tmp_path / "a.npy", frame)
        expected = io.BytesIO()
        np.save(expected, segmentation_stack(frame))
        assert (tmp_path / "a.npy").read_bytes() == expected.getvalue()

    def test_frame_without_instances(self, tmp_path):
        write_segmentation(tmp_path / "a.npy", TrackedInstances.empty(H, W))
        stack = np.load(tmp_path / "a.npy")
        assert stack.shape == (1, H, W) and stack.dtype == np.uint8 and not stack.any()


class TestFlow:
    def test_round_trip_and_header(self, tmp_path):
        rng = np.random.default_rng(0)
        flow = rng.normal(scale=3.0, size=(H, W, 2)).astype(np.float32)
        path = tmp_path / "flow_f" / "seq" / "0000000000.flo"
        write_flow(path, flow)
        data = path.read_bytes()
        assert data[:4] == b"PIEH"
        assert struct.unpack("<f", data[:4])[0] == 202021.25
        assert struct.unpack("<ii", data[4:12]) == (W, H)
        assert len(data) == 12 + H * W * 2 * 4
        np.testing.assert_array_equal(cv2.readOpticalFlow(str(path)), flow)
        np.testing.assert_array_equal(read_flow(path), flow)
        assert no_temp_files(tmp_path)

    @pytest.mark.parametrize("dtype", [np.float32, np.float64])
    def test_a_strided_or_float64_flow_is_written_as_contiguous_float32(self, tmp_path, dtype):
        flow = np.random.default_rng(2).normal(size=(H, 2 * W, 2)).astype(dtype)[:, ::2]
        write_flow(tmp_path / "a.flo", flow)
        np.testing.assert_array_equal(read_flow(tmp_path / "a.flo"), flow.astype(np.float32))

    def test_read_errors_name_the_file(self, tmp_path):
        with pytest.raises(ValueError, match="missing.flo"):
            read_flow(tmp_path / "missing.flo")
        (tmp_path / "junk.flo").write_bytes(b"not a flow file")
        with pytest.raises(ValueError, match="junk.flo: not a Middlebury .flo file"):
            read_flow(tmp_path / "junk.flo")
        # A right magic number with garbage after it (OpenCV would try to allocate exabytes).
        (tmp_path / "garbage.flo").write_bytes(b"PIEH not a flow")
        with pytest.raises(ValueError, match="garbage.flo: truncated or corrupt"):
            read_flow(tmp_path / "garbage.flo")
        write_flow(tmp_path / "cut.flo", np.zeros((H, W, 2), np.float32))
        (tmp_path / "cut.flo").write_bytes((tmp_path / "cut.flo").read_bytes()[:-8])
        with pytest.raises(ValueError, match=f"cut.flo: truncated or corrupt .flo file .* header of {W}x{H}"):
            read_flow(tmp_path / "cut.flo")

    def test_rejects_bad_shape(self, tmp_path):
        with pytest.raises(ValueError, match="x.flo"):
            write_flow(tmp_path / "x.flo", np.zeros((H, W, 3), np.float32))


def test_write_bytes_writes_its_chunks_in_order(tmp_path):
    write_bytes(tmp_path / "a.bin", b"head", memoryview(b"er"), np.arange(3, dtype="<u2"))
    assert (tmp_path / "a.bin").read_bytes() == b"header\x00\x00\x01\x00\x02\x00"
    assert no_temp_files(tmp_path)


def test_atomic_path_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert path.read_text() == "old"
    assert no_temp_files(tmp_path)


# --------------------------------------------------------------------------- instance maps, MOTS


class TestInstanceMap:
    def test_uint16_png_values(self, tmp_path):
        frame = boxes((1, CAR, 0, 10, 0, 10), (12, PERSON, 20, 30, 20, 30), (3, 8, 0, 5, 40, 48))
        path = tmp_path / "instances" / "seq" / "0000000000.png"
        write_instance_map(path, frame)
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert ids.dtype == np.uint16 and ids.shape == (H, W)
        assert sorted(np.unique(ids).tolist()) == [0, 1001, 1003, 2012]  # truck (COCO 8) is a MOTS car
        assert ids[5, 5] == 1001 and ids[25, 25] == 2012 and ids[2, 45] == 1003
        np.testing.assert_array_equal(read_instance_map(path), ids)

    def test_overlap_and_unreadable_file_are_errors(self, tmp_path):
        with pytest.raises(ValueError, match="o.png"):
            write_instance_map(tmp_path / "o.png", boxes((1, CAR, 0, 10, 0, 10), (2, CAR, 5, 15, 5, 15)))
        with pytest.raises(ValueError, match="missing.png"):
            read_instance_map(tmp_path / "missing.png")


def test_mots_txt_decodes_with_pycocotools(tmp_path):
    frames = [boxes((1, CAR, 2, 12, 3, 9), (2, PERSON, 15, 30, 20, 26)), boxes(), boxes((1, CAR, 4, 14, 5, 11))]
    path = tmp_path / "mots" / "seq.txt"
    write_mots(path, frames)
    lines = path.read_text().splitlines()
    assert [line.split()[:5] for line in lines] == [
        ["0", "1001", "1", "32", "48"],
        ["0", "2002", "2", "32", "48"],
        ["2", "1001", "1", "32", "48"],
    ]
    for line, (t, k) in zip(lines, [(0, 0), (0, 1), (2, 0)]):
        fields = line.split()
        mask = mask_utils.decode({"size": [int(fields[3]), int(fields[4])], "counts": fields[5].encode()})
        np.testing.assert_array_equal(mask.astype(bool), frames[t].masks[k])


def test_mots_refuses_overlapping_masks_naming_file_and_frame(tmp_path):
    # TrackEval rejects such a file ("Tracker has overlapping masks"); the writer says so first.
    frames = [boxes((1, CAR, 0, 10, 0, 10)), boxes((1, CAR, 0, 10, 0, 10), (2, PERSON, 9, 20, 9, 20))]
    path = tmp_path / "seq.txt"
    with pytest.raises(ValueError, match=rf"^{path}: frame 1: instance masks overlap"):
        write_mots(path, frames)
    assert not path.exists() and no_temp_files(tmp_path)


# --------------------------------------------------------------------------- YouTube-VIS


def ytvis_parts() -> list[dict]:
    a = [boxes((1, CAR, 0, 10, 0, 10)), boxes((1, CAR, 1, 11, 1, 11), (2, PERSON, 20, 30, 20, 26)), boxes()]
    b = [boxes((1, PERSON, 5, 25, 5, 15)), boxes((1, PERSON, 5, 25, 6, 16))]
    return [
        ytvis_sequence("seq_b", ["0000000000", "0000000001"], H, W, b),
        ytvis_sequence("seq_a", ["0000000000", "0000000001", "0000000002"], H, W, a),
    ]


class TestYouTubeVIS:
    def test_sequence_part_fields(self):
        part = ytvis_parts()[1]
        assert part["video"] == {
            "height": H,
            "width": W,
            "length": 3,
            "file_names": ["seq_a/0000000000.jpg", "seq_a/0000000001.jpg", "seq_a/0000000002.jpg"],
        }
        car, person = part["annotations"]
        assert (car["track_id"], car["category_id"], person["category_id"]) == (1, CAR, PERSON)
        assert (car["height"], car["width"], car["length"], car["iscrowd"]) == (H, W, 3, 0)
        assert car["areas"] == [100.0, 100.0, None]
        assert car["bboxes"][1] == [1.0, 1.0, 10.0, 10.0]
        assert person["segmentations"][0] is None and person["segmentations"][2] is None
        seg = car["segmentations"][0]
        assert isinstance(seg["counts"], list), "GT must use uncompressed RLE"
        decoded = mask_utils.decode(mask_utils.frPyObjects(seg, H, W)).astype(bool)
        np.testing.assert_array_equal(decoded, boxes((1, CAR, 0, 10, 0, 10)).masks[0])

    def test_merge_is_order_independent_and_numbers_by_name(self, tmp_path):
        parts = ytvis_parts()
        merged = merge_ytvis(parts)
        assert merged == merge_ytvis(parts[::-1])
        assert video_ids(merged) == {"seq_a": 1, "seq_b": 2}
        assert [(a["id"], a["video_id"]) for a in merged["annotations"]] == [(1, 1), (2, 1), (3, 2)]
        assert {c["id"]: c["name"] for c in merged["categories"]}[CAR] == "car"
        write_json(tmp_path / "youtube_vis.json", merged)
        assert read_json(tmp_path / "youtube_vis.json") == json.loads(json.dumps(merged))
        # Parts saved as JSON by the runner merge to the same file.
        assert merge_ytvis(json.loads(json.dumps(p)) for p in parts) == merged

    def test_duplicate_sequence_is_an_error(self):
        part = ytvis_parts()[0]
        with pytest.raises(ValueError, match="seq_b"):
            merge_ytvis([part, part])

    def test_track_category_is_the_tracker_rule(self):
        frames = [
            boxes((1, CAR, 0, 5, 0, 5), scores=[0.5]),
            boxes((1, 8, 0, 5, 0, 5), scores=[0.9]),
            boxes((1, CAR, 0, 5, 0, 5), scores=[0.5]),
            boxes((1, CAR, 0, 5, 0, 5), scores=[0.2]),
        ]
        # 3 x car (total 1.2) vs 1 x truck (0.9): the highest total score, as the tracker labels tracks.
        (ann,) = ytvis_sequence("s", list("abcd"), H, W, frames)["annotations"]
        assert ann["category_id"] == CAR == track_category([CAR, 8, CAR, CAR], [0.5, 0.9, 0.5, 0.2])
        assert ann["score"] == pytest.approx(0.525)
        # A confident truck outvotes two unsure cars; an exact tie goes to the smaller id.
        assert track_category([CAR, CAR, 8], [0.3, 0.3, 0.9]) == 8
        assert track_category([8, CAR], [0.5, 0.5]) == CAR

    def test_results_use_compressed_rle_and_target_ids(self):
        merged = merge_ytvis(ytvis_parts())
        results = ytvis_results(merged, {"seq_b": 7})
        assert [r["video_id"] for r in results] == [7]
        seg = results[0]["segmentations"][0]
        assert isinstance(seg["counts"], str)
        assert mask_utils.area(seg) == 200
        assert results[0]["score"] == pytest.approx(0.9)

    def test_mismatched_frames_are_errors(self):
        with pytest.raises(ValueError, match="2 frame names"):
            ytvis_sequence("s", ["a", "b"], H, W, [boxes()])
        with pytest.raises(ValueError, match="frame 0"):
            ytvis_sequence("s", ["a"], H + 1, W, [boxes()])


# --------------------------------------------------------------------------- train / val split

KITTI = [f"2011_09_26_drive_{d:04d}_sync_{cam}" for d in range(1, 30) for cam in ("02", "03")]


class TestSplit:
    def test_reproducible_in_any_order(self):
        train, val = split_sequences(KITTI)
        rng = np.random.default_rng(1)
        assert split_sequences(rng.permutation(KITTI).tolist()) == (train, val)
        assert sorted(train + val) == sorted(KITTI)
        assert train == sorted(train) and val == sorted(val)
        assert 0 < len(val) < len(KITTI)

    def test_cameras_of_a_drive_share_a_split(self):
        assert split_group("2011_09_26_drive_0001_sync_02") == "2011_09_26_drive_0001_sync"
        assert split_group("clip_12") == "clip_12"
        assert [split_group(f"clip_{i:02d}") for i in range(4)] == ["clip_00", "clip_01", "clip_02", "clip_03"]
        train, val = split_sequences([f"clip_{i:02d}" for i in range(4)], val_fraction=0.5)
        assert val and train  # four clips, not one group
        train, val = split_sequences(KITTI, val_fraction=0.3)
        for name in val:
            assert name[:-2] + ("03" if name.endswith("02") else "02") in val

    def test_fraction_is_roughly_kept(self):
        names = [f"clip{i}" for i in range(2000)]
        _, val = split_sequences(names, val_fraction=0.2)
        assert 0.15 < len(val) / len(names) < 0.25

    def test_guarantees(self):
        assert split_sequences([]) == ([], [])
        assert split_sequences(["only"]) == (["only"], [])
        drive = "2011_09_26_drive_0001_sync"
        assert split_sequences([f"{drive}_02", f"{drive}_03"]) == ([f"{drive}_02", f"{drive}_03"], [])  # one group
        train, val = split_sequences(["a", "b"])
        assert len(train) == 1 and len(val) == 1
        train, val = split_sequences([f"s{i}" for i in range(5)], val_fraction=0.99)
        assert len(train) >= 1
        assert split_sequences(["a", "b"], val_fraction=0.0) == (["a", "b"], [])

    def test_seed_changes_the_split(self):
        names = [f"clip{i}" for i in range(200)]
        assert split_sequences(names, seed=0) != split_sequences(names, seed=1)

    @pytest.mark.parametrize("bad", [["a", "a"], ["a\nb"], [" a"], [""]])
    def test_bad_names(self, bad):
        with pytest.raises(ValueError):
            split_sequences(bad)

    def test_files_end_with_newline(self, tmp_path):
        write_split(tmp_path, ["s1", "s2"], [])
        assert (tmp_path / "train.txt").read_bytes() == b"s1\ns2\n"
        assert (tmp_path / "val.txt").read_bytes() == b""
        with open(tmp_path / "train.txt") as f:
            assert [line[:-1] for line in f] == ["s1", "s2"]  # what the official loader does
        assert read_split(tmp_path / "train.txt") == ["s1", "s2"]


# --------------------------------------------------------------------------- the official loader


def test_dataset_reads_like_the_official_loader(tmp_path):
    n = 4
    stems = [f"{i:010d}" for i in range(n)]
    rng = np.random.default_rng(0)
    names = ["2011_09_26_drive_0001_sync_02", "2011_09_26_drive_0002_sync_02"]
    flows = {}
    for name in names:
        write_cam(tmp_path / "image" / name / "cam.txt", K)
        for t, stem in enumerate(stems):
            write_image(tmp_path / "image" / name / f"{stem}.jpg", rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
            frame = boxes((1, CAR, 0, 8, t, t + 20), (2, PERSON, 20, 30, 30, 34))  # areas 160, 40
            write_segmentation(tmp_path / "segmentation" / name / f"{stem}.npy", frame)
        for t, stem in enumerate(stems[:-1]):
            flows[name, t] = np.full((H, W, 2), (1.0, -0.5), np.float32) * (t + 1)
            write_flow(tmp_path / "flow_f" / name / f"{stem}.flo", flows[name, t])
            write_flow(tmp_path / "flow_b" / name / f"{stem}.flo", -flows[name, t])
    write_split(tmp_path, names[:1], names[1:])

    for split_file, expected in (("train.txt", names[:1]), ("val.txt", names[1:])):
        (scene,) = load_scene_like_official(tmp_path, split_file)
        assert scene["name"] == expected[0]
        np.testing.assert_allclose(scene["K"], K.astype(np.float32))
        assert len(scene["images"]) == len(scene["segs"]) == n
        assert len(scene["flow_f"]) == len(scene["flow_b"]) == n - 1
        assert scene["images"][0].shape == (H, W, 3)
        for seg in scene["segs"]:
            assert seg.shape == (3, H, W)
            assert seg[0].sum() == 0 and seg.sum(axis=(1, 2)).tolist() == [0, 160, 40]
        for t in range(n - 1):
            u, v = scene["flow_f"][t]
            assert scene["flow_f"][t].shape == (2, H, W)
            assert u.mean() == pytest.approx(t + 1) and v.mean() == pytest.approx(-0.5 * (t + 1))
            np.testing.assert_array_equal(scene["flow_b"][t], -scene["flow_f"][t])
    assert no_temp_files(tmp_path)
