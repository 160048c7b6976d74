"""Tests of the synthetic dataset generator (vis_annotate.synth)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

from vis_annotate import synth
from vis_annotate.classes import MOVING_COCO_IDS
from vis_annotate.synth import files as synth_files
from vis_annotate.writers.mots import read_mots

FRAMES = 30
SEQUENCES = 2


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[synth.SynthInfo, list[synth.SynthSequence]]]:
    """The clean and noisy datasets on disk, with the same sequences rendered in memory."""
    out = {}
    for preset in ("clean", "noisy"):
        root = tmp_path_factory.mktemp(preset)
        info = synth.generate(root, preset=preset, sequences=SEQUENCES, frames=FRAMES, seed=7)
        seqs = [synth.render_sequence(preset, frames=FRAMES, seed=7, index=i) for i in range(SEQUENCES)]
        out[preset] = info, seqs
    return out


def _files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _gt_by_track(seq: synth.SynthSequence, t: int) -> dict[int, np.ndarray]:
    return dict(zip(seq.gt[t].track_ids.tolist(), seq.gt[t].masks))


def _detectable(seq: synth.SynthSequence, t: int, tid: int, mask: np.ndarray, cfg: synth.SynthConfig) -> bool:
    x0, y0, x1, y1 = seq.boxes[t][tid]
    area = int(mask.sum())
    return area >= cfg.noise.det_min_area and area >= cfg.noise.det_min_visible * (x1 - x0) * (y1 - y0)


def _track_frames(seq: synth.SynthSequence) -> dict[int, list[int]]:
    frames = defaultdict(list)
    for t, gt in enumerate(seq.gt):
        for tid in gt.track_ids.tolist():
            frames[tid].append(t)
    return frames


class TestLayout:
    def test_files(self, datasets):
        info, _ = datasets["noisy"]
        root = info.root
        assert info.sequences == ("seq0000", "seq0001")
        for name in info.sequences:
            frames = sorted((root / "input" / name).glob("*.png"))
            assert [p.name for p in frames] == [f"{t:06d}.png" for t in range(FRAMES)]
            image = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
            assert image.shape == (256, 832, 3) and image.dtype == np.uint8
            K = np.loadtxt(root / "input" / name / "cam.txt")
            assert K.shape == (3, 3) and K[2].tolist() == [0, 0, 1] and K[0, 0] == K[1, 1] > 0
            assert (root / "gt" / f"{name}.txt").stat().st_size > 0

    def test_frames_are_rgb(self, datasets):
        info, seqs = datasets["clean"]
        bgr = cv2.imread(str(info.root / "input" / "seq0000" / "000005.png"))
        np.testing.assert_array_equal(bgr[:, :, ::-1], seqs[0].images[5])

    def test_synth_json_records_the_run(self, datasets):
        info, _ = datasets["noisy"]
        meta = json.loads((info.root / "synth.json").read_text())
        assert (meta["preset"], meta["seed"], meta["sequences"], meta["frames"]) == ("noisy", 7, 2, FRAMES)
        assert synth.SynthConfig(**meta["config"]) == synth.NOISY
        assert meta["stats"] == info.stats and info.stats["false_detections"] > 0


class TestGroundTruth:
    def test_mots_decodes_disjoint_and_matches_memory(self, datasets):
        for preset in ("clean", "noisy"):
            info, seqs = datasets[preset]
            for seq in seqs:
                objects = read_mots(info.root / "gt" / f"{seq.name}.txt")
                by_frame = defaultdict(dict)
                for obj in objects:
                    assert obj.class_id in (1, 2), obj.class_id
                    assert obj.track_id not in by_frame[obj.frame], "duplicate track in a frame"
                    by_frame[obj.frame][obj.track_id] = obj.mask()
                assert sorted(by_frame) == [t for t in range(FRAMES) if len(seq.gt[t])]
                for t, masks in by_frame.items():
                    stack = np.stack(list(masks.values()))
                    assert stack.sum(axis=0).max() == 1, f"{seq.name} frame {t}: masks overlap"
                    expected = _gt_by_track(seq, t)
                    assert masks.keys() == expected.keys()
                    for tid, mask in masks.items():
                        np.testing.assert_array_equal(mask, expected[tid])

    def test_classes_and_track_ids(self, datasets):
        _, seqs = datasets["noisy"]
        for seq in seqs:
            firsts = {tid: ts[0] for tid, ts in _track_frames(seq).items()}
            assert sorted(firsts) == list(range(1, len(firsts) + 1))
            assert sorted(firsts, key=lambda tid: (firsts[tid], tid)) == sorted(firsts), "ids by first appearance"
            cats = np.concatenate([g.category_ids for g in seq.gt])
            assert set(cats.tolist()) == {synth.CAR, synth.PERSON}
            areas = [int(m.sum()) for g in seq.gt for m in g.masks]
            assert min(areas) >= synth.NOISY.noise.gt_min_area

    def test_visible_mask_inside_box_and_not_under_nearer(self, datasets):
        _, seqs = datasets["noisy"]
        for seq in seqs:
            for t, gt in enumerate(seq.gt):
                boxes = seq.boxes[t]
                for tid, mask in zip(gt.track_ids.tolist(), gt.masks):
                    x0, y0, x1, y1 = boxes[tid]
                    ys, xs = np.nonzero(mask)
                    assert xs.min() >= max(x0, 0) and xs.max() < x1 and ys.min() >= max(y0, 0) and ys.max() < y1
                    for other, (a0, b0, a1, b1) in boxes.items():
                        if seq.draw_order[other] > seq.draw_order[tid]:
                            assert not mask[max(b0, 0) : max(b1, 0), max(a0, 0) : max(a1, 0)].any()

    def test_objects_enter_and_leave(self, datasets):
        _, seqs = datasets["noisy"]
        spans = [(ts[0], ts[-1]) for seq in seqs for ts in _track_frames(seq).values()]
        assert any(first > 0 for first, _ in spans), "no track starts after frame 0"
        assert any(last < FRAMES - 1 for _, last in spans), "no track ends before the last frame"
        assert any(first == 0 for first, _ in spans) and any(last == FRAMES - 1 for _, last in spans)

    def test_occlusion_events(self, datasets):
        """A track's visible area drops while its full box overlaps that of a nearer track."""
        _, seqs = datasets["noisy"]
        events = 0
        for seq in seqs:
            for t in range(1, FRAMES):
                before, now = _gt_by_track(seq, t - 1), _gt_by_track(seq, t)
                for tid in before.keys() & now.keys():
                    x0, y0, x1, y1 = seq.boxes[t][tid]
                    occluders = [
                        o
                        for o, (a0, b0, a1, b1) in seq.boxes[t].items()
                        if seq.draw_order[o] > seq.draw_order[tid] and a0 < x1 and x0 < a1 and b0 < y1 and y0 < b1
                    ]
                    if occluders and now[tid].sum() < 0.9 * before[tid].sum():
                        events += 1
        assert events >= 2, events

    def test_full_occlusion_keeps_the_track_id(self, datasets):
        """Some track disappears for a few frames (hidden) and comes back under the same id."""
        _, seqs = datasets["noisy"]
        gaps = [b - a for seq in seqs for ts in _track_frames(seq).values() for a, b in zip(ts, ts[1:]) if b - a > 1]
        assert gaps, "no track is hidden for a while"

    def test_shapes_cars_wide_pedestrians_thin(self, datasets):
        _, seqs = datasets["noisy"]
        for seq in seqs:
            cats = {tid: int(c) for g in seq.gt for tid, c in zip(g.track_ids.tolist(), g.category_ids)}
            for boxes in seq.boxes:
                for tid, (x0, y0, x1, y1) in boxes.items():
                    aspect = (x1 - x0) / (y1 - y0)
                    assert aspect > 1.2 if cats[tid] == synth.CAR else aspect < 0.5, (tid, aspect)


class TestDetections:
    def test_json_loads_and_matches_memory(self, datasets):
        for preset in ("clean", "noisy"):
            info, seqs = datasets[preset]
            coco = COCO(str(info.root / "detections.json"))
            assert {c["id"]: c["name"] for c in coco.dataset["categories"]}[8] == "truck"
            images = sorted(coco.dataset["images"], key=lambda im: im["id"])
            assert len(images) == SEQUENCES * FRAMES
            for k, image in enumerate(images):
                seq, t = seqs[k // FRAMES], k % FRAMES
                assert image["file_name"] == f"{seq.name}/{t:06d}.png"
                assert (info.root / "input" / image["file_name"]).is_file()
                anns = coco.loadAnns(coco.getAnnIds(imgIds=image["id"]))
                dets = seq.detections[t]
                assert len(anns) == len(dets)
                for ann, mask, cat, score in zip(anns, dets.masks, dets.category_ids, dets.scores):
                    decoded = coco.annToMask(ann).astype(bool)
                    np.testing.assert_array_equal(decoded, mask)
                    assert (ann["category_id"], ann["iscrowd"]) == (int(cat), 0)
                    assert ann["score"] == pytest.approx(float(score), abs=1e-6)
                    assert ann["area"] == int(mask.sum())
                    assert ann["bbox"] == list(cv2.boundingRect(mask.astype(np.uint8)))

    def test_encodings_are_mixed(self, datasets):
        info, _ = datasets["noisy"]
        anns = json.loads((info.root / "detections.json").read_text())["annotations"]
        kinds = {
            "polygon"
            if isinstance(a["segmentation"], list)
            else "rle_list"
            if isinstance(a["segmentation"]["counts"], list)
            else "rle"
            for a in anns
        }
        assert kinds == {"polygon", "rle_list", "rle"}

    def test_clean_detections_are_the_visible_masks(self, datasets):
        _, seqs = datasets["clean"]
        cfg = synth.CLEAN
        for seq in seqs:
            for t, (dets, tracks) in enumerate(zip(seq.detections, seq.detection_tracks)):
                gt = _gt_by_track(seq, t)
                detectable = [tid for tid, mask in gt.items() if _detectable(seq, t, tid, mask, cfg)]
                assert sorted(tracks.tolist()) == sorted(detectable)
                assert all(c in (synth.CAR, synth.PERSON) for c in dets.category_ids)
                for tid, mask in zip(tracks.tolist(), dets.masks):
                    np.testing.assert_array_equal(mask, gt[tid])

    def test_noisy_detections_follow_the_ground_truth_up_to_1px(self, datasets):
        """Each true detection lies between the eroded and the dilated visible mask."""
        _, seqs = datasets["noisy"]
        kernel = np.ones((3, 3), np.uint8)
        ious = []
        for seq in seqs:
            for t, (dets, tracks) in enumerate(zip(seq.detections, seq.detection_tracks)):
                gt = _gt_by_track(seq, t)
                for tid, mask in zip(tracks.tolist(), dets.masks):
                    if tid == 0:
                        continue
                    truth = gt[tid].astype(np.uint8)
                    assert not (mask & ~cv2.dilate(truth, kernel).astype(bool)).any()
                    assert not (cv2.erode(truth, kernel).astype(bool) & ~mask).any()
                    ious.append(_iou(mask, truth.astype(bool)))
        # 1 px matters only for thin slivers (a car mostly hidden, a far pedestrian).
        assert np.mean(np.array(ious) > 0.8) > 0.9, np.mean(np.array(ious) > 0.8)

    def test_noise_statistics(self):
        cfg = synth.NOISY
        seqs = [synth.render_sequence(cfg, frames=40, height=128, width=416, seed=3, index=i) for i in range(3)]
        detectable = detected = flipped = cars = 0
        true_scores, false_cats, shuffled = [], set(), False
        for seq in seqs:
            for t, (dets, tracks) in enumerate(zip(seq.detections, seq.detection_tracks)):
                detectable += sum(_detectable(seq, t, tid, m, cfg) for tid, m in _gt_by_track(seq, t).items())
                true = tracks > 0
                detected += int(true.sum())
                cats = dets.category_ids[true]
                flipped += int((cats == synth.TRUCK).sum())
                cars += int(np.isin(cats, [synth.CAR, synth.TRUCK]).sum())
                true_scores += dets.scores[true].tolist()
                false_cats |= set(dets.category_ids[~true].tolist())
                ranks = [seq.draw_order[tid] if tid else 10**6 for tid in tracks.tolist()]
                shuffled |= ranks != sorted(ranks)
        miss = 1 - detected / detectable
        assert 0.03 < miss < 0.16, miss  # 8% plus the few masks eroded away
        assert 0.04 < flipped / cars < 0.2
        true_scores = np.array(true_scores)
        assert np.mean((true_scores >= 0.6) & (true_scores <= 0.99 + 1e-6)) > 0.9
        assert false_cats & MOVING_COCO_IDS and false_cats - MOVING_COCO_IDS
        assert shuffled


class TestScene:
    def test_camera_pan_shows_in_the_frames(self):
        seq = synth.render_sequence(synth.NOISY, frames=12, seed=1)
        for t in range(len(seq.images) - 1):
            a, b = (cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32) for im in seq.images[t : t + 2])
            (dx, dy), _ = cv2.phaseCorrelate(a, b)
            expected = -(seq.camera[t + 1] - seq.camera[t])
            np.testing.assert_allclose([dx, dy], expected, atol=0.5)

    def test_configured_pan_speed(self):
        cfg = dataclasses.replace(synth.NOISY, pan_speed=(3.0, 3.0), pan_jitter=0.0, pan_vertical=0.0)
        seq = synth.render_sequence(cfg, frames=8, seed=2)
        steps = np.diff(seq.camera, axis=0)
        assert np.all(np.abs(steps[:, 0]) == 3) and np.all(steps[:, 1] == 0)
        a, b = (cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32) for im in seq.images[:2])
        (dx, _), _ = cv2.phaseCorrelate(a, b)
        assert abs(abs(dx) - 3.0) < 0.3

    def test_clean_and_noisy_share_the_scene(self, datasets):
        (_, clean), (_, noisy) = datasets["clean"], datasets["noisy"]
        for a, b in zip(clean, noisy):
            np.testing.assert_array_equal(np.stack(a.images), np.stack(b.images))
            for ga, gb in zip(a.gt, b.gt):
                np.testing.assert_array_equal(ga.masks, gb.masks)
                np.testing.assert_array_equal(ga.track_ids, gb.track_ids)

    def test_fast_preset_moves_fast(self):
        seq = synth.render_sequence("fast", frames=20, seed=0)
        speeds = defaultdict(list)  # world speed: image motion of the box plus the camera motion
        cats = {tid: int(c) for g in seq.gt for tid, c in zip(g.track_ids.tolist(), g.category_ids)}
        for t in range(1, len(seq.boxes)):
            for tid in seq.boxes[t].keys() & seq.boxes[t - 1].keys():
                (a0, _, a1, _), (b0, _, b1, _) = seq.boxes[t - 1][tid], seq.boxes[t][tid]
                speeds[cats[tid]].append(abs((b0 + b1 - a0 - a1) / 2 + seq.camera[t, 0] - seq.camera[t - 1, 0]))
        moving_cars = [v for v in speeds[synth.CAR] if v > 2]
        assert 8 <= np.median(moving_cars) <= 25
        assert 4 <= np.median(speeds[synth.PERSON]) <= 16

    def test_sizes_scale_with_the_height(self):
        small = synth.render_sequence("clean", frames=1, height=128, width=416, seed=5)
        big = synth.render_sequence("clean", frames=1, height=256, width=832, seed=5)
        area = lambda seq: sum(int(m.sum()) for m in seq.gt[0].masks)  # noqa: E731
        assert small.images[0].shape == (128, 416, 3)
        assert 0.15 < area(small) / area(big) < 0.4


class TestReproducibility:
    def test_same_seed_same_files(self, tmp_path):
        kwargs = dict(preset="noisy", sequences=2, frames=6, height=96, width=320, seed=11)
        synth.generate(tmp_path / "a", **kwargs)
        synth.generate(tmp_path / "b", **kwargs)
        synth.generate(tmp_path / "c", **{**kwargs, "seed": 12})
        assert _files(tmp_path / "a") == _files(tmp_path / "b")
        assert _files(tmp_path / "a") != _files(tmp_path / "c")

    def test_synth_json_reproduces_the_run(self, tmp_path):
        synth.generate(
            tmp_path / "a",
            preset="fast",
            sequences=1,
            frames=5,
            height=64,
            width=200,
            seed=3,
            miss_rate=0.2,
            encodings=(0, 1, 0),
        )
        meta = json.loads((tmp_path / "a" / "synth.json").read_text())
        synth.generate(
            tmp_path / "b",
            preset=meta["preset"],
            sequences=meta["sequences"],
            frames=meta["frames"],
            height=meta["height"],
            width=meta["width"],
            seed=meta["seed"],
            **meta["config"],
        )
        assert _files(tmp_path / "a") == _files(tmp_path / "b")

    def test_refuses_to_overwrite(self, tmp_path):
        kwargs = dict(sequences=1, frames=2, height=32, width=64)
        synth.generate(tmp_path, **kwargs)
        with pytest.raises(FileExistsError):
            synth.generate(tmp_path, **kwargs)
        synth.generate(tmp_path, overwrite=True, **{**kwargs, "frames": 1})
        assert len(list((tmp_path / "input" / "seq0000").glob("*.png"))) == 1


class TestValidation:
    @pytest.mark.parametrize(
        "override",
        [
            {"car_speed": (5.0, 1.0)},
            {"miss_rate": 0.9},
            {"flip_rate": 1.5},
            {"miss_run": 0.5},
            {"det_min_area": 5},
            {"encodings": (0, 0, 0)},
            {"false_life": 0.5},
        ],
    )
    def test_bad_config(self, override, tmp_path):
        with pytest.raises(ValueError):
            synth.generate(tmp_path, sequences=1, frames=2, height=32, width=64, **override)
        assert not (tmp_path / "synth.json").exists()

    def test_detection_noise_is_one_field_of_either_config(self):
        noise = synth.DetectionNoise(miss_rate=0.2)
        assert synth.SynthConfig(noise=dataclasses.asdict(noise)).noise == noise  # as synth.json holds it
        assert synth.DrivingConfig(noise=dataclasses.asdict(noise)).noise == noise
        assert synth.FAST.noise == dataclasses.replace(synth.NOISY.noise, miss_rate=0.05)
        with pytest.raises(TypeError):
            synth.SynthConfig(miss_rate=0.2)

    def test_bad_arguments(self, tmp_path):
        with pytest.raises(ValueError, match="unknown SynthConfig fields"):
            synth.generate(tmp_path, no_such_field=1)
        with pytest.raises(ValueError, match="unknown preset"):
            synth.generate(tmp_path, preset="blurry")
        with pytest.raises(ValueError):
            synth.render_sequence("clean", frames=0)

    def test_lists_become_tuples(self):
        assert synth.SynthConfig(car_speed=[1, 2]).car_speed == (1, 2)

    def test_polygon_encoding_falls_back_for_holes(self):
        ring = np.zeros((20, 20), bool)
        ring[4:16, 4:16] = True
        ring[8:12, 8:12] = False
        segmentation = synth_files._segmentation(ring, "polygon")
        assert isinstance(segmentation, dict) and isinstance(segmentation["counts"], str)
        square = np.zeros((20, 20), bool)
        square[3:9, 5:17] = True
        assert isinstance(synth_files._segmentation(square, "polygon"), list)
