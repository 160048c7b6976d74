"""Mask R-CNN and RAFT from state dicts saved here (random weights: no download) on a KITTI raw tree,
and the errors a user gets for missing or broken weight files."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from model_weights import save_maskrcnn, save_raft_small
from source_trees import P_RECT_02, P_RECT_03, kitti_K, write_kitti_raw

from vis_annotate.cli import main

DRIVE = "2011_09_26_drive_0001_sync"


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti_raw_models")
    write_kitti_raw(root, {DRIVE: [0, 30, 60]})
    return root


@pytest.fixture(scope="module")
def maskrcnn(tmp_path_factory) -> list[str]:
    """Options giving the preset's Mask R-CNN good weights, so that only the flow's can be at fault
    (every missing weights file is named before any model loads)."""
    return ["--segmenter-weights", str(save_maskrcnn(tmp_path_factory.mktemp("maskrcnn") / "v2.pth", model="v2"))]


def kitti_run(raw: Path, out: Path, *options: str):
    args = ["run", "--dataset", "kitti", "--input", str(raw), "--output", str(out), "--tau", "0.5", *options]
    return CliRunner().invoke(main, args)


def check_stages(out: Path, segment_weights: Path, raft_weights: Path | None) -> None:
    """manifest.json records each stage's model, its weights file and hash, device and batch."""
    (stages,) = json.loads((out / "manifest.json").read_text())["stages"]
    sha = hashlib.sha256(segment_weights.read_bytes()).hexdigest()[:12]
    assert stages["segment"]["weights"] == {"file": segment_weights.name, "sha256": sha}
    assert stages["segment"]["device"] == "cpu" and stages["segment"]["batch_size"] == 4
    if raft_weights is None:
        assert stages["flow"] == {"method": "dis", "preset": "medium"}
        return
    sha = hashlib.sha256(raft_weights.read_bytes()).hexdigest()[:12]
    assert stages["flow"]["weights"] == {"file": raft_weights.name, "sha256": sha}
    assert stages["flow"]["iterations"] == 2 and stages["flow"]["dtype"] == "float32"


def check_contract(out: Path) -> None:
    for cam, P in (("02", P_RECT_02), ("03", P_RECT_03)):
        seq = f"{DRIVE}_{cam}"
        np.testing.assert_allclose(np.loadtxt(out / "image" / seq / "cam.txt"), kitti_K(P), rtol=0, atol=1e-9)
        jpgs = sorted((out / "image" / seq).glob("*.jpg"))
        assert [p.stem for p in jpgs] == [f"{t:010d}" for t in range(3)]
        assert cv2.imread(str(jpgs[0])).shape == (256, 832, 3)
        for p in jpgs:
            masks = np.load(out / "segmentation" / seq / f"{p.stem}.npy")
            assert masks.shape[1:] == (256, 832) and not masks[0].any()
        assert len(list((out / "flow_f" / seq).glob("*.flo"))) == 2
    manifest = json.loads((out / "manifest.json").read_text())
    assert {"torch", "torchvision"} <= set(manifest["versions"]) and manifest["totals"]["sequences"] == 2
    for name in ("train.txt", "val.txt", "youtube_vis.json"):
        assert (out / name).is_file()


@pytest.mark.slow
def test_the_acceptance_command_maskrcnn_from_a_state_dict_and_dis(raw, tmp_path):
    """`vis-annotate run --dataset kitti --segmenter maskrcnn --segmenter-weights W --flow dis --tau 0.5`."""
    import torch
    from torchvision.models.detection import maskrcnn_resnet50_fpn_v2

    torch.manual_seed(0)
    weights = tmp_path / "maskrcnn_v2.pth"
    torch.save(maskrcnn_resnet50_fpn_v2(weights=None, weights_backbone=None, num_classes=91).state_dict(), weights)
    options = ["--segmenter", "maskrcnn", "--segmenter-weights", str(weights), "--flow", "dis"]
    result = kitti_run(raw, tmp_path / "out", *options)
    assert result.exit_code == 0, result.output
    check_contract(tmp_path / "out")
    check_stages(tmp_path / "out", weights, None)


@pytest.mark.slow
def test_maskrcnn_and_raft_from_state_dicts(raw, tmp_path):
    import torch
    from torchvision.models.detection import maskrcnn_resnet50_fpn
    from torchvision.models.optical_flow import raft_small

    torch.manual_seed(0)
    seg, flow = tmp_path / "maskrcnn_v1.pth", tmp_path / "raft_small.pth"
    torch.save(maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=91).state_dict(), seg)
    torch.save(raft_small(weights=None).state_dict(), flow)
    options = ["--segmenter", "maskrcnn", "--segmenter-model", "v1", "--segmenter-weights", str(seg)]
    options += ["--flow", "raft", "--raft-model", "raft_small", "--raft-weights", str(flow), "--raft-iters", "2"]
    result = kitti_run(raw, tmp_path / "out", *options, "--device", "cpu")
    assert result.exit_code == 0, result.output
    check_contract(tmp_path / "out")
    check_stages(tmp_path / "out", seg, flow)


def one_line_error(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    assert result.output.startswith("Error: ") and result.output.strip().count("\n") == 0, result.output
    for fragment in fragments:
        assert fragment in result.output


def test_missing_weights_are_one_clear_error(raw, tmp_path):
    missing = tmp_path / "nope.pth"
    result = kitti_run(raw, tmp_path / "out", "--flow", "dis", "--segmenter-weights", str(missing))
    one_line_error(result, "Mask R-CNN weights file", str(missing), "does not exist")
    result = kitti_run(raw, tmp_path / "out", "--flow", "raft", "--raft-weights", str(missing))
    one_line_error(result, "RAFT weights file", str(missing), "does not exist")


def test_corrupt_weights_are_one_clear_error(raw, tmp_path, maskrcnn):
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"this is not a checkpoint" * 20)
    result = kitti_run(raw, tmp_path / "out", "--flow", "dis", "--segmenter-weights", str(garbage))
    one_line_error(result, str(garbage), "not a Mask R-CNN v2 state_dict")
    result = kitti_run(raw, tmp_path / "out", "--flow", "raft", "--raft-weights", str(garbage), *maskrcnn)
    one_line_error(result, str(garbage), "not a RAFT raft_large state_dict")
    assert not list((tmp_path / "out").glob(".state/*/done.json"))


def test_truncated_weights_and_weights_of_another_model_are_one_clear_error(raw, tmp_path, maskrcnn):
    raft = save_raft_small(tmp_path / "raft_small.pth")
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(raft.read_bytes()[: raft.stat().st_size - 100])
    options = ["--flow", "raft", "--raft-model", "raft_small", "--raft-weights", str(truncated), *maskrcnn]
    result = kitti_run(raw, tmp_path / "out", *options)
    one_line_error(result, str(truncated), "not a RAFT raft_small state_dict torch can load safely")
    result = kitti_run(raw, tmp_path / "out", "--flow", "raft", "--raft-weights", str(raft), *maskrcnn)  # raft_large
    one_line_error(result, str(raft), "not the weights of this RAFT raft_large model", "entries missing")
    result = kitti_run(raw, tmp_path / "out", "--flow", "dis", "--segmenter-weights", str(raft))
    one_line_error(result, str(raft), "not the weights of this Mask R-CNN v2 model")
