"""The stages of a run: batches through the pipeline, what produced each stage in done.json and
manifest.json, where the models run, and the options that do not change what a run writes."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from model_weights import save_maskrcnn, save_raft_small
from synth_runs import dataset_files
from synth_runs import synth_config as config

from vis_annotate import annotate, runner
from vis_annotate.cli import main
from vis_annotate.config import RunConfig, resolve_config
from vis_annotate.run import threads
from vis_annotate.run.runner import STATE, run
from vis_annotate.synth import generate

FRAMES, H, W = 7, 128, 416


SYNTH = dict(preset="noisy", sequences=2, frames=FRAMES, height=H, width=W, seed=4)  # conftest.synth




def as_models(patch: pytest.MonkeyPatch) -> None:
    """Run batched as where a model runs, imported detections and DIS standing in (fast)."""
    patch.setattr(RunConfig, "runs_models", property(lambda cfg: True))


@pytest.fixture(scope="module")
def batched(synth, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("batch3")
    with pytest.MonkeyPatch.context() as patch:
        as_models(patch)
        summary = run(config(synth, out, batch_size=3), progress=False)  # 7 frames: batches of 3, 3 and 1
    assert summary.failed == [] and summary.merged
    return out


class _Recorder:
    """Stand-ins for the stages that :class:`threads.Lookahead` calls, recording the frames of each call."""

    def __init__(self) -> None:
        self.segmented: list[list[int]] = []
        self.paired: list[list[int]] = []

    def segment(self, ts, rgbs):
        self.segmented.append(ts)
        return [f"det{t}" for t in ts]

    def pairs(self, ts, firsts, seconds):
        self.paired.append(ts)
        return list(zip(firsts, seconds))


@pytest.mark.parametrize("frames", range(1, 8))
@pytest.mark.parametrize("batch", range(1, 5))
def test_lookahead_gives_each_frame_its_detections_and_the_flows_into_it(frames, batch):
    stages = _Recorder()
    ahead = threads.Lookahead(frames, batch, lambda t: f"rgb{t}", stages.segment, stages.pairs)
    try:
        got = list(ahead)
    finally:
        ahead.close()
    flows = [None] + [(f"rgb{t - 1}", f"rgb{t}") for t in range(1, frames)]
    assert got == [(f"rgb{t}", f"det{t}", flows[t]) for t in range(frames)]
    assert stages.segmented == [list(range(s, min(s + batch, frames))) for s in range(0, frames, batch)]
    assert [t for ts in stages.paired for t in ts] == list(range(1, frames))
    assert all(len(ts) <= batch for ts in stages.paired)


def test_lookahead_raises_a_read_error_first():
    def read(t):
        if t == 4:
            raise ValueError("frame 4 is broken")
        return t

    ahead = threads.Lookahead(8, 3, read, lambda ts, rgbs: rgbs, lambda ts, a, b: list(zip(a, b)))
    seen = []
    with pytest.raises(ValueError, match="frame 4 is broken"):
        for rgb, _, _ in ahead:
            seen.append(rgb)
    ahead.close()
    assert seen == [0, 1, 2]


def test_imported_detections_and_dis_take_a_frame_at_a_time(synth, tmp_path, monkeypatch):
    sizes = []
    real = threads.Lookahead
    monkeypatch.setattr(annotate, "Lookahead", lambda n, batch, *a: sizes.append(batch) or real(n, batch, *a))
    run(config(synth, tmp_path, batch_size=3), progress=False)
    assert sizes == [1, 1]


def test_batches_write_the_files_one_frame_at_a_time_writes(synth, batched, tmp_path):
    out = tmp_path / "batch1"
    run(config(synth, out, batch_size=1), progress=False)
    one, three = dataset_files(out), dataset_files(batched)
    assert sorted(one) == sorted(three) and len([k for k in one if k.startswith("flow_f/")]) == 2 * (FRAMES - 1)
    assert [k for k in one if one[k] != three[k]] == []


class _Counting:
    """A flow method that records how many pairs each call computes."""

    def __init__(self, method, calls: list[int]) -> None:
        self._method, self._calls = method, calls

    def pairs(self, firsts, seconds):
        self._calls.append(len(firsts))
        return self._method.pairs(firsts, seconds)


def test_a_batch_reads_back_the_flows_it_has_and_computes_the_rest(synth, batched, tmp_path, monkeypatch):
    # Frames 0-3 and 4-6 in batches of 4; the cached flow of pair (4, 5) is broken: pair (3, 4) of
    # that batch is read back, pairs (4, 5) and (5, 6) computed in one call, the other sequence
    # reads all its flows back.
    out = tmp_path / "resume"
    shutil.copytree(batched, out)
    seq = sorted(p.name for p in (out / "image").iterdir())[0]
    broken = sorted((out / "flow_b" / seq).glob("*.flo"))[4]
    broken.write_bytes(b"PIEH")
    as_models(monkeypatch)
    computed: list[int] = []
    real = annotate.flow_method
    monkeypatch.setattr(annotate, "flow_method", lambda cfg: _Counting(real(cfg), computed))
    summary = run(config(synth, out, batch_size=4, tau=0.45), progress=False)  # a new tau: only linking redone
    assert summary.failed == [] and computed == [2]
    flows = {k: v for k, v in dataset_files(batched).items() if k.startswith("flow_")}
    assert {k: v for k, v in dataset_files(out).items() if k.startswith("flow_")} == flows


def test_done_json_and_the_manifest_record_what_produced_each_stage(synth, batched):
    sha = hashlib.sha256((synth / "detections.json").read_bytes()).hexdigest()[:12]
    expected = {
        "segment": {
            "method": "coco-json",
            "detections": {"file": "detections.json", "sha256": sha},
            "min_score": 0.5,
            "classes": [1, 2, 3, 4, 6, 7, 8],
        },
        "flow": {"method": "dis", "preset": "medium"},
    }
    manifest = json.loads((batched / "manifest.json").read_text())
    assert manifest["stages"] == [expected]
    assert [s["stages"] for s in manifest["sequences"].values()] == [expected, expected]
    assert manifest["config"]["batch_size"] == 3 and manifest["config"]["device"] == "auto"


def test_a_run_describes_its_stages_once(synth, tmp_path, monkeypatch):
    calls = []
    real = runner.describe
    monkeypatch.setattr(runner, "describe", lambda cfg: calls.append(cfg) or real(cfg))
    monkeypatch.setattr(annotate, "describe", lambda cfg: pytest.fail("described again for a sequence"))
    assert run(config(synth, tmp_path / "out"), progress=False).failed == []
    assert len(calls) == 1


def test_where_the_models_run_and_their_batch_do_not_change_what_a_run_makes(synth, tmp_path):
    cfg = config(synth, tmp_path)
    same = [dataclasses.replace(cfg, device="cpu"), dataclasses.replace(cfg, batch_size=8)]
    assert {c.sequence_digest() for c in [cfg, *same]} == {cfg.sequence_digest()}
    assert {c.flow_digest() for c in [cfg, *same]} == {cfg.flow_digest()}
    # fp16 is another run's output where a model runs, and nothing where none does.
    assert dataclasses.replace(cfg, precision="fp16").sequence_digest() == cfg.sequence_digest()
    raft = dataclasses.replace(cfg, flow="raft")
    assert dataclasses.replace(raft, precision="fp16").flow_digest() != raft.flow_digest()
    maskrcnn = dataclasses.replace(cfg, segmenter="maskrcnn", detections=None)
    fp16 = dataclasses.replace(maskrcnn, precision="fp16")
    assert fp16.sequence_digest() != maskrcnn.sequence_digest() and fp16.flow_digest() == maskrcnn.flow_digest()
    assert RunConfig.from_dict(fp16.to_dict()) == fp16


def test_weights_rewritten_in_place_make_the_sequences_new_input(synth, tmp_path):
    # Fine-tuned weights saved over the old file: the same options, other masks and flows. Planning
    # builds no model, so any bytes stand in for the weights here.
    from vis_annotate.run.plan import build_plan
    from vis_annotate.run.weights import weights_hashes

    maskrcnn, raft = tmp_path / "maskrcnn.pth", tmp_path / "raft.pth"
    for path in (maskrcnn, raft):
        path.write_bytes(b"first")
    cfg = dataclasses.replace(
        config(synth, tmp_path / "out"), segmenter="maskrcnn", detections=None, segmenter_weights=str(maskrcnn),
        flow="raft", raft_weights=str(raft),
    )  # fmt: skip
    before = [p.inputs_digest for p in build_plan(cfg).sequences]
    flows_before = weights_hashes(cfg, "flow")
    raft.write_bytes(b"fine-tuned")
    after = [p.inputs_digest for p in build_plan(cfg).sequences]
    assert None not in before and all(a != b for a, b in zip(before, after))
    assert weights_hashes(cfg, "flow") != flows_before  # and the cached flows are not reused (flow.json's key)
    # By content, not by path or time: a copy elsewhere (another machine's cache) is the same input.
    copy = tmp_path / "elsewhere.pth"
    copy.write_bytes(maskrcnn.read_bytes())
    moved = dataclasses.replace(cfg, segmenter_weights=str(copy))
    assert weights_hashes(moved, "segment") == weights_hashes(cfg, "segment") == [hashlib.sha256(b"first").hexdigest()]


@pytest.mark.parametrize(
    "options, message",
    [
        (["--device", "gpu"], "--device must be auto, cpu, cuda or cuda:N, got 'gpu'"),
        (["--batch-size", "0"], "Invalid value for '--batch-size'"),
        (["--segmenter", "maskrcnn", "--precision", "fp16", "--device", "cpu"], "fp16 runs on CUDA only"),
    ],
)
def test_model_options_errors_are_one_line(synth, tmp_path, options, message):
    args = ["run", "--dataset", "folder", "--input", str(synth / "input"), "--output", str(tmp_path), *options]
    if "--segmenter" not in options:  # with Mask R-CNN a detections file would be unused (refused)
        args += ["--detections", str(synth / "detections.json")]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and message in result.output, result.output
    assert result.output.strip().count("\n") == 0 or "Usage:" in result.output
    assert not (tmp_path / "manifest.json").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error of a machine without CUDA")
def test_cuda_without_a_device_fails_the_run_before_any_sequence(synth, tmp_path):
    args = ["run", "--dataset", "folder", "--input", str(synth / "input"), "--output", str(tmp_path)]
    result = CliRunner().invoke(main, [*args, "--segmenter", "maskrcnn", "--device", "cuda"])
    assert result.exit_code == 2 and result.output.startswith("Error: --device cuda: torch sees 0 CUDA device")
    assert not list((tmp_path / STATE).glob("*/done.json"))


@pytest.mark.slow
def test_maskrcnn_and_raft_batches_through_the_pipeline(tmp_path):
    """Mask R-CNN and RAFT from weights saved here, batch 3 against batch 1: the same files (RAFT's
    flows to 1e-3 px, written as float32: compared as arrays), each stage's record in the manifest."""
    import numpy as np

    from vis_annotate.writers.instadm import read_flow

    synth = tmp_path / "synth"
    generate(synth, preset="noisy", sequences=1, frames=4, height=H, width=W, seed=4)  # batches of 3 and 1
    seg_w, raft_w = save_maskrcnn(tmp_path / "maskrcnn.pth"), save_raft_small(tmp_path / "raft.pth")
    options = dict(
        segmenter="maskrcnn", segmenter_model="v1", segmenter_weights=str(seg_w), flow="raft",
        raft_model="raft_small", raft_weights=str(raft_w), raft_iters=2, device="cpu",
    )  # fmt: skip
    outs = {b: tmp_path / f"b{b}" for b in (1, 3)}
    for batch, out in outs.items():
        cfg = resolve_config("folder", synth / "input", out, batch_size=batch, **options)
        assert run(cfg, progress=False).failed == []
    one, three = dataset_files(outs[1]), dataset_files(outs[3])
    assert sorted(one) == sorted(three)
    for name in one:
        if name.endswith(".flo"):
            np.testing.assert_allclose(read_flow(outs[3] / name), read_flow(outs[1] / name), atol=1e-3)
        elif not name.startswith(".state/"):
            assert one[name] == three[name], name
    segmentation = [np.load(outs[3] / n) for n in one if n.startswith("segmentation/")]
    assert sum(len(s) - 1 for s in segmentation) > 0  # the weights make detections: masks are compared
    manifest = json.loads((outs[3] / "manifest.json").read_text())
    (stages,) = manifest["stages"]
    sha = {p: hashlib.sha256(p.read_bytes()).hexdigest()[:12] for p in (seg_w, raft_w)}
    assert stages["segment"]["weights"] == {"file": "maskrcnn.pth", "sha256": sha[seg_w]}
    assert stages["flow"] == {
        "method": "raft",
        "model": "raft_small",
        "weights": {"file": "raft.pth", "sha256": sha[raft_w]},
        "iterations": 2,
        "device": "cpu",
        "dtype": "float32",
        "batch_size": 3,
    }
    assert stages["segment"]["model"] == "maskrcnn_resnet50_fpn" and stages["segment"]["batch_size"] == 3
