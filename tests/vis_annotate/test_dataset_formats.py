"""youtube_vis.json in a YouTube-VIS class list (--ytvis-classes), and coco_instances.json beside
it, checked with pycocotools against the instance maps."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO
from synth_runs import synth_config

from vis_annotate.classes import COCO_NAMES, DEFAULT_CLASS_MAP
from vis_annotate.config import resolve_config
from vis_annotate.run.runner import run
from vis_annotate.synth import generate
from vis_annotate.writers.ytvis_classes import COCO_TO_YTVIS, YTVIS_CLASS_LISTS, relabel


def test_the_class_lists_are_the_benchmarks():
    for scheme in ("2019", "2021"):
        names = YTVIS_CLASS_LISTS[scheme]
        assert sorted(names) == list(range(1, 41)) and len(set(names.values())) == 40
    assert YTVIS_CLASS_LISTS["2019"][6] == "sedan" and YTVIS_CLASS_LISTS["2021"][5] == "car"
    assert YTVIS_CLASS_LISTS["2019"][1] == "person" and YTVIS_CLASS_LISTS["2021"][26] == "person"


@pytest.mark.parametrize("scheme", ["2019", "2021"])
def test_coco_classes_map_to_their_counterparts(scheme):
    names = YTVIS_CLASS_LISTS[scheme]
    expected = {"person": "person", "car": {"2019": "sedan", "2021": "car"}[scheme], "motorcycle": "motorbike"}
    expected |= {"train": "train", "truck": "truck"}
    assert {COCO_NAMES[c]: names[y] for c, y in COCO_TO_YTVIS[scheme].items()} == expected


def test_relabel_drops_classes_without_a_counterpart_and_renumbers():
    seg = {"size": [2, 2], "counts": [0, 4]}
    ann = {"segmentations": [seg], "areas": [4.0], "bboxes": [[0, 0, 2, 2]], "video_id": 1}
    dataset = {
        "videos": [{"id": 1}],
        "annotations": [{**ann, "id": 1, "category_id": 2}, {**ann, "id": 2, "category_id": 3}],
        "categories": [],
    }
    relabelled, dropped = relabel(dataset, "2019")
    assert dropped == {"bicycle": 1}
    assert [(a["id"], a["category_id"]) for a in relabelled["annotations"]] == [(1, 6)]
    assert len(relabelled["categories"]) == 40
    assert relabel(dataset, "coco")[0]["annotations"] == dataset["annotations"]
    with pytest.raises(ValueError, match="--ytvis-classes"):
        relabel(dataset, "2020")


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("formats-synth")
    generate(root, preset="noisy", sequences=2, frames=6, height=64, width=128, seed=2)
    return root


def test_a_run_writes_youtube_vis_in_the_2019_list(synth, tmp_path):
    out = tmp_path / "out"
    assert run(synth_config(synth, out, ytvis_classes="2019"), progress=False).merged
    ytvis = json.loads((out / "youtube_vis.json").read_text())
    assert [c["name"] for c in ytvis["categories"]] == list(YTVIS_CLASS_LISTS["2019"].values())
    assert ytvis["annotations"] and {a["category_id"] for a in ytvis["annotations"]} <= {1, 6, 17, 21, 29}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["ytvis_classes"]["scheme"] == "2019"
    coco = json.loads((out / "coco_instances.json").read_text())
    video_of = {image["id"]: image["video_id"] for image in coco["images"]}
    tracks = {(video_of[a["image_id"]], a["track_id"]) for a in coco["annotations"]}  # every track, COCO ids
    assert len(tracks) == len(ytvis["annotations"]) + sum(manifest["ytvis_classes"]["dropped"].values())
    with pytest.raises(ValueError, match="--ytvis-classes"):
        resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"), ytvis_classes="x")


def test_coco_instances_hold_the_instance_maps_masks(synth, tmp_path):
    out = tmp_path / "out"
    assert run(synth_config(synth, out), progress=False).merged
    coco = COCO(str(out / "coco_instances.json"))
    frames = sorted(p for p in (out / "image").glob("*/*.jpg"))
    assert len(coco.imgs) == len(frames)
    assert coco.getAnnIds()
    for image_id, image in coco.imgs.items():
        ids = cv2.imread(str(out / "instances" / image["file_name"].replace(".jpg", ".png")), cv2.IMREAD_UNCHANGED)
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[image_id]))
        assert len(anns) == len(set(np.unique(ids)) - {0})
        for ann in anns:
            value = DEFAULT_CLASS_MAP[ann["category_id"]] * 1000 + ann["track_id"]
            np.testing.assert_array_equal(coco.annToMask(ann), (ids == value).astype(np.uint8))
            assert ann["area"] == float((ids == value).sum())
