"""Scoring with TrackEval: KITTI-MOTS txt and YouTube-VIS json written by our writers."""

from __future__ import annotations

import importlib.util
import json
import sys

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from vis_annotate.evaluate import evaluate_mots, evaluate_ytvis, format_scores
from vis_annotate.instances import TrackedInstances
from vis_annotate.writers.atomic import write_json
from vis_annotate.writers.mots import mots_lines, write_mots
from vis_annotate.writers.ytvis import merge_ytvis, ytvis_results, ytvis_sequence

needs_trackeval = pytest.mark.skipif(
    importlib.util.find_spec("trackeval") is None, reason="pip install --no-deps trackeval==1.3.0 tabulate"
)

H, W = 32, 48
CAR, PERSON = 3, 1  # COCO ids


def frame(*objects: tuple[int, int, int]) -> TrackedInstances:
    """One 32x48 frame from ``(track_id, coco_id, x0)`` objects: 10x8 boxes at rows 4..14 or 20..30."""
    if not objects:
        return TrackedInstances.empty(H, W)
    masks = np.zeros((len(objects), H, W), bool)
    for k, (_, cat, x0) in enumerate(objects):
        y0 = 4 if cat == CAR else 20
        masks[k, y0 : y0 + 10, x0 : x0 + 8] = True
    return TrackedInstances(
        masks,
        np.array([o[0] for o in objects]),
        np.array([o[1] for o in objects]),
        np.full(len(objects), 0.9, np.float32),
    )


def car_and_person(n: int = 10, switch_at: int | None = None) -> list[TrackedInstances]:
    """A car and a pedestrian moving right; the pedestrian's id changes at ``switch_at``."""
    frames = []
    for t in range(n):
        person_id = 2 if switch_at is None or t < switch_at else 3
        frames.append(frame((1, CAR, 2 + t), (person_id, PERSON, 30 - t)))
    return frames


@pytest.fixture
def mots_dirs(tmp_path):
    gt, results = tmp_path / "gt", tmp_path / "out" / "mots"
    write_mots(gt / "0001.txt", car_and_person())
    write_mots(gt / "drive_b.txt", car_and_person(6))
    return gt, results


def test_opencv_contrib_optflow_survives():
    """TrackEval declares opencv-python; installing its deps would drop opencv-contrib's cv2.optflow."""
    assert hasattr(cv2, "optflow")
    assert hasattr(cv2, "DISOpticalFlow_create")


@needs_trackeval
class TestEvaluateMots:
    def test_identical_tracks_score_one(self, mots_dirs):
        gt, results = mots_dirs
        write_mots(results / "0001.txt", car_and_person())
        write_mots(results / "drive_b.txt", car_and_person(6))
        scores = evaluate_mots(gt, results)
        for row in [*scores["classes"].values(), scores["average"]]:
            for metric in ("HOTA", "DetA", "AssA", "LocA", "IDF1", "MOTSA", "sMOTSA"):
                assert row[metric] == pytest.approx(1.0), metric
            assert row["IDSW"] == 0
        assert scores["classes"]["car"]["GT_Dets"] == 16
        assert scores["lengths"] == {"0001": 10, "drive_b": 6}
        assert scores["missing"] == [] and scores["extra"] == []

    def test_id_switch_halfway_matches_the_spec_numbers(self, tmp_path):
        gt, results = tmp_path / "gt", tmp_path / "res"
        write_mots(gt / "s.txt", [frame((1, PERSON, 5)) for _ in range(10)])
        write_mots(results / "s.txt", [frame((1 if t < 5 else 2, PERSON, 5)) for t in range(10)])
        scores = evaluate_mots(gt, results, classes=["pedestrian"])
        ped = scores["classes"]["pedestrian"]
        assert ped["HOTA"] == pytest.approx(0.5**0.5, abs=1e-3)
        assert ped["MOTSA"] == pytest.approx(0.9)
        assert ped["IDSW"] == 1
        assert ped["IDF1"] == pytest.approx(0.5)
        assert scores["average"]["HOTA"] == pytest.approx(ped["HOTA"])

    def test_class_average_skips_classes_without_objects(self, tmp_path):
        gt, results = tmp_path / "gt", tmp_path / "res"
        write_mots(gt / "s.txt", [frame((1, PERSON, 5)) for _ in range(4)])
        write_mots(results / "s.txt", [frame((1, PERSON, 5)) for _ in range(4)])
        scores = evaluate_mots(gt, results)
        assert scores["classes"]["car"]["GT_Dets"] == 0
        assert scores["average"]["HOTA"] == pytest.approx(1.0)
        table = format_scores(scores)
        assert "car" in table and "pedestrian" in table and "100.00" in table

    def test_missing_results_count_as_empty(self, mots_dirs):
        gt, results = mots_dirs
        write_mots(results / "0001.txt", car_and_person())
        write_mots(results / "other.txt", car_and_person())
        scores = evaluate_mots(gt, results)
        assert scores["missing"] == ["drive_b"] and scores["extra"] == ["other"]
        assert scores["classes"]["car"]["DetA"] == pytest.approx(10 / 16)
        assert "drive_b" in format_scores(scores)

    def test_lengths_from_manifest_then_argument(self, mots_dirs):
        gt, results = mots_dirs
        write_mots(results / "0001.txt", car_and_person())
        manifest = {"sequences": {"0001": {"frames": 12}, "drive_b": {"frames": 6, "tracks": 2}}}
        (results.parent / "manifest.json").write_text(json.dumps(manifest))
        assert evaluate_mots(gt, results)["lengths"] == {"0001": 12, "drive_b": 6}
        assert evaluate_mots(gt, results, lengths={"0001": 11})["lengths"] == {"0001": 11, "drive_b": 6}
        with pytest.raises(ValueError, match="0001.*9.*5 frames"):
            evaluate_mots(gt, results, lengths={"0001": 5})

    def test_errors_name_the_file(self, tmp_path, mots_dirs):
        gt, results = mots_dirs
        results.mkdir(parents=True)
        (results / "0001.txt").write_text("0 1001 1 32 48\n")
        with pytest.raises(ValueError, match=r"0001\.txt:1"):
            evaluate_mots(gt, results)
        (tmp_path / "empty").mkdir()
        with pytest.raises(FileNotFoundError, match="empty"):
            evaluate_mots(tmp_path / "empty", results)
        with pytest.raises(ValueError, match="classes"):
            evaluate_mots(gt, results, classes=["bus"])

    @pytest.mark.parametrize(
        ("line", "message"),
        [
            ("0 1001 1 32 48 zzzz", r"s\.txt:1: the mask is not an RLE of 32x48"),  # pycocotools looped on it
            ("0 1001 1 32 48 0", r"s\.txt:1: the mask is not an RLE of 32x48 \(RLE runs add up to 0 pixels"),
        ],
    )
    def test_a_mask_that_is_no_rle_of_its_size_names_the_line(self, tmp_path, line, message):
        gt, results = tmp_path / "gt", tmp_path / "res"
        write_mots(gt / "s.txt", [frame((1, CAR, 5))])
        results.mkdir()
        (results / "s.txt").write_text(line + "\n")
        with pytest.raises(ValueError, match=message):
            evaluate_mots(gt, results)

    def test_results_at_another_size_than_the_ground_truth_are_named(self, tmp_path):
        gt, results = tmp_path / "gt", tmp_path / "res"
        write_mots(gt / "s.txt", [frame((1, CAR, 5))])
        big = np.zeros((64, 96), np.uint8)
        big[:10, :10] = 1
        counts = mask_utils.encode(np.asfortranarray(big))["counts"].decode()
        results.mkdir()
        (results / "s.txt").write_text(f"0 1001 1 64 96 {counts}\n")
        with pytest.raises(ValueError, match=r"s\.txt: masks of 64x96, but the ground truth .*s\.txt is 32x48"):
            evaluate_mots(gt, results)

    def test_overlapping_masks_are_rejected(self, tmp_path):
        gt, results = tmp_path / "gt", tmp_path / "res"
        write_mots(gt / "s.txt", [frame((1, CAR, 5))])
        # Another tool's results (write_mots itself refuses overlaps): two masks written apart, one frame.
        lines = mots_lines(0, frame((1, CAR, 5))) + mots_lines(0, frame((2, CAR, 8)))
        results.mkdir()
        (results / "s.txt").write_text("".join(line + "\n" for line in lines))
        with pytest.raises(ValueError, match="overlapping"):
            evaluate_mots(gt, results)

    def test_missing_trackeval_is_a_clear_error(self, mots_dirs, monkeypatch):
        monkeypatch.setitem(sys.modules, "trackeval", None)
        with pytest.raises(ImportError, match="--no-deps trackeval"):
            evaluate_mots(*mots_dirs)


@needs_trackeval
class TestEvaluateYouTubeVIS:
    def write(self, tmp_path, results_frames=None):
        sequences = {"seq_a": car_and_person(6), "seq_b": car_and_person(4, switch_at=2)}
        gt = merge_ytvis(
            ytvis_sequence(name, [f"{t:06d}" for t in range(len(f))], H, W, f) for name, f in sequences.items()
        )
        write_json(tmp_path / "youtube_vis.json", gt)
        ours = gt
        if results_frames is not None:
            ours = merge_ytvis(
                ytvis_sequence(name, [f"{t:06d}" for t in range(len(f))], H, W, f) for name, f in results_frames.items()
            )
        write_json(tmp_path / "results.json", ytvis_results(ours))
        return tmp_path / "youtube_vis.json", tmp_path / "results.json"

    def test_perfect_results_score_ap_one(self, tmp_path):
        scores = evaluate_ytvis(*self.write(tmp_path))
        assert scores == pytest.approx({"AP": 1.0, "AP50": 1.0, "AP75": 1.0, "AR": 1.0})

    def test_split_track_lowers_ap(self, tmp_path):
        results = {"seq_a": car_and_person(6, switch_at=3), "seq_b": car_and_person(4, switch_at=2)}
        scores = evaluate_ytvis(*self.write(tmp_path, results))
        assert scores["AP"] < 1.0

    def test_missing_file(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="nope.json"):
            evaluate_ytvis(tmp_path / "nope.json", tmp_path / "nope.json")
