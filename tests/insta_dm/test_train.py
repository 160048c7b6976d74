"""``insta-dm train`` on a dataset vis-annotate wrote: logs, checkpoints, resume, NaN stop, DDP, errors."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from conftest import SMALL

from insta_dm.checkpoint import list_checkpoints, load_checkpoint
from insta_dm.cli import main
from insta_dm.model import TERMS, InstaDM
from insta_dm.train import TrainConfig, train

H, W = SMALL


@pytest.fixture
def dataset(small_vis_dataset) -> Path:
    return small_vis_dataset


def _config(data: Path, output: Path, **kw) -> TrainConfig:
    values = dict(
        data=str(data), output=str(output), epochs=1, epoch_size=3, batch_size=2, height=H, width=W,
        workers=0, log_every=1, val_batches=0, seed=1,
    )  # fmt: skip
    return TrainConfig(**(values | kw))


def _rows(run_dir: Path, split: str | None = None) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r.get("split") == split]


def test_cli_writes_metrics_checkpoints_and_samples(dataset, tmp_path):
    run_dir = tmp_path / "run"
    args = ["train", "--data", str(dataset), "--output", str(run_dir), "--epochs", "2", "--epoch-size", "2"]
    args += ["--batch-size", "2", "--height", str(H), "--width", str(W), "--log-every", "1", "--workers", "0"]
    result = CliRunner().invoke(main, [*args, "--val-batches", "1"])
    assert result.exit_code == 0, result.output
    rows = _rows(run_dir)
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    for row in rows:
        assert {"loss", "lr", "epoch", *TERMS} <= set(row)
        weighted = 2.0 * row["photometric"] + row["geometric"] + 0.1 * row["smoothness"]
        weighted += 0.1 * row["translation"] + 0.02 * row["height"] + row["stillness"]
        assert row["loss"] == pytest.approx(weighted, rel=1e-5)
    assert [r["epoch"] for r in _rows(run_dir, "val")] == [1, 2]  # 1-based, as the progress bar
    assert [step for step, _ in list_checkpoints(run_dir)] == [2, 4]
    assert sorted(p.name for p in (run_dir / "samples").iterdir()) == ["step_00000002.png", "step_00000004.png"]
    config = json.loads((run_dir / "config.json").read_text())
    assert config["config"]["epoch_size"] == 2 and "torch" in config["versions"]
    assert "metrics.jsonl" in result.output and "samples" in result.output


def test_checkpoint_restores_everything_with_weights_only(dataset, tmp_path):
    summary = train(_config(dataset, tmp_path / "run"), progress=False)
    state = load_checkpoint(summary.checkpoint)  # weights_only=True inside
    assert state["step"] == 3 and state["epoch"] == 1
    assert {"model", "optimizer", "schedule", "scaler", "rng", "config"} <= set(state)
    cfg = TrainConfig.from_dict(state["config"])
    assert cfg == _config(dataset, tmp_path / "run")
    assert any(k.startswith("obj_pose_net.") for k in state["model"]) and "height_prior" in state["model"]


def test_resume_equals_uninterrupted_training(dataset, tmp_path):
    whole = tmp_path / "whole"
    train(_config(dataset, whole, epochs=2), progress=False)
    parts = tmp_path / "parts"
    train(_config(dataset, parts, epochs=1), progress=False)
    with pytest.raises(ValueError, match="--resume"):
        train(_config(dataset, parts, epochs=2), progress=False)
    train(_config(dataset, parts, epochs=2, resume=True), progress=False)
    a, b = _rows(whole), _rows(parts)
    assert [r["step"] for r in b] == [1, 2, 3, 4, 5, 6]  # no step repeated or lost
    # Bit for bit, whatever the thread count: the CPU kernels are deterministic during training
    # (insta_dm.distributed.deterministic_kernels), so nothing but a resume bug can tell them apart.
    assert [r["loss"] for r in a] == [r["loss"] for r in b]
    final_a = load_checkpoint(list_checkpoints(whole)[-1][1])["model"]
    final_b = load_checkpoint(list_checkpoints(parts)[-1][1])["model"]
    for key in final_a:
        torch.testing.assert_close(final_a[key], final_b[key], rtol=0, atol=0, msg=key)


def test_training_kernels_are_deterministic_on_the_cpu_and_restored_after(dataset, tmp_path, monkeypatch):
    # The cause of the resume test's old flakiness: with 2 threads, index_put_(accumulate=True)
    # adds in thread order. The trainer switches deterministic kernels on for its run only.
    assert not torch.are_deterministic_algorithms_enabled()
    seen = []
    forward = InstaDM.forward

    def spy(self, batch, **kw):
        seen.append(torch.are_deterministic_algorithms_enabled())
        return forward(self, batch, **kw)

    monkeypatch.setattr(InstaDM, "forward", spy)
    train(_config(dataset, tmp_path / "run", epoch_size=1), progress=False)
    assert seen == [True] and not torch.are_deterministic_algorithms_enabled()


def test_resume_mid_epoch_drops_the_rows_it_recomputes(dataset, tmp_path):
    run_dir = tmp_path / "run"
    train(_config(dataset, run_dir, epoch_size=4, checkpoint_every=2), progress=False)
    # A run killed after step 3: the rows past its last checkpoint (step 2) are recomputed on resume.
    for _, path in list_checkpoints(run_dir)[1:]:
        path.unlink()
    with (run_dir / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({"step": 3, "loss": -1.0}) + "\n")
    train(_config(dataset, run_dir, epoch_size=4, checkpoint_every=2, epochs=1, resume=True), progress=False)
    rows = _rows(run_dir)
    assert [r["step"] for r in rows] == [1, 2, 3, 4] and rows[2]["loss"] > 0


def test_resume_refuses_other_settings_and_needs_a_checkpoint(dataset, tmp_path):
    train(_config(dataset, tmp_path / "run"), progress=False)
    with pytest.raises(ValueError, match=r"batch_size: 2 -> 1"):
        train(_config(dataset, tmp_path / "run", batch_size=1, resume=True), progress=False)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(_config(dataset, tmp_path / "empty", resume=True), progress=False)


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(dataset, tmp_path, monkeypatch):
    forward = InstaDM.forward
    calls = {"n": 0}

    def poisoned(self, batch, **kw):
        out = forward(self, batch, **kw)
        calls["n"] += 1
        if calls["n"] == 3:
            out.terms["geometric"] = torch.tensor(float("nan"))
            out.loss = out.loss + out.terms["geometric"]
        return out

    monkeypatch.setattr(InstaDM, "forward", poisoned)
    runner = CliRunner()
    args = ["train", "--data", str(dataset), "--output", str(tmp_path / "run"), "--epochs", "2", "--epoch-size", "2"]
    args += ["--batch-size", "1", "--height", str(H), "--width", str(W), "--workers", "0", "--val-batches", "0"]
    result = runner.invoke(main, args)
    assert result.exit_code == 1
    assert "step 3" in result.output and "geometric = nan" in result.output
    assert "step_00000002.pt" in result.output
    assert [s for s, _ in list_checkpoints(tmp_path / "run")] == [2]


def test_a_loss_that_counts_no_pixel_for_steps_on_end_stops_the_run(dataset, tmp_path, monkeypatch):
    import insta_dm.train as training

    forward = InstaDM.forward
    calls = {"n": 0}

    def diverged(self, batch, **kw):  # from the third step on, every pixel has left the view
        out = forward(self, batch, **kw)
        calls["n"] += 1
        if calls["n"] >= 3:
            out.terms["valid_fraction"] = torch.tensor(0.0)
        return out

    monkeypatch.setattr(InstaDM, "forward", diverged)
    monkeypatch.setattr(training, "EMPTY_STEPS", 2)
    with pytest.raises(training.NonFiniteLoss, match=r"step 4: no pixel counted in the loss for 2 steps") as e:
        train(_config(dataset, tmp_path / "run", epochs=3, epoch_size=2), progress=False)
    assert "step_00000002.pt" in str(e.value)
    assert [s for s, _ in list_checkpoints(tmp_path / "run")] == [2]


def test_not_a_dataset_is_one_clear_error(tmp_path):
    (tmp_path / "data" / "image").mkdir(parents=True)
    args = ["train", "--data", str(tmp_path / "data"), "--output", str(tmp_path / "run"), "--workers", "0"]
    result = CliRunner().invoke(main, [*args, "--height", "64", "--width", "192"])
    assert result.exit_code == 2
    assert "instances" in result.output and str(tmp_path / "data") in result.output
    assert "Traceback" not in result.output


def test_bad_options_are_one_clear_error(dataset, tmp_path):
    args = ["train", "--data", str(dataset), "--output", str(tmp_path / "run"), "--height", "60", "--width", "192"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "multiples of 32" in result.output


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_one_ddp_step_with_two_cpu_processes(dataset, tmp_path):
    run_dir = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", str(_free_port())]
    cmd += ["-m", "insta_dm.cli", "train", "--data", str(dataset), "--output", str(run_dir), "--epochs", "1"]
    cmd += ["--epoch-size", "1", "--batch-size", "1", "--height", str(H), "--width", str(W), "--workers", "0"]
    cmd += ["--log-every", "1", "--val-batches", "0", "--device", "cpu"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    # Rank 0 reports, once: not the other process's summary (it saved no checkpoint) or its warnings.
    assert result.stdout.count("trained to step 1") == 1 and "checkpoint: None" not in result.stdout, result.stdout
    assert result.stderr.count("no ImageNet ResNet-18 weights") <= 1, result.stderr[-3000:]
    state = load_checkpoint(list_checkpoints(run_dir)[-1][1])
    assert state["step"] == 1 and len(state["rng"]) == 2  # both processes' generators
    assert [r["step"] for r in _rows(run_dir)] == [1]
    config = json.loads((run_dir / "config.json").read_text())
    assert config["world_size"] == 2


#: Process 1's loss is NaN at its second step (a sitecustomize on the workers' PYTHONPATH).
_NAN_ON_RANK_1 = """
import os
if os.environ.get("RANK") == "1":
    import math
    import insta_dm.model as model

    forward, calls = model.InstaDM.forward, [0]

    def nan_at_step_2(self, batch, **kw):
        out = forward(self, batch, **kw)
        calls[0] += 1
        if calls[0] == 2:
            out.loss = out.loss * math.nan
        return out

    model.InstaDM.forward = nan_at_step_2
"""


@pytest.mark.slow
def test_a_nan_loss_in_one_ddp_process_stops_every_process_with_the_same_line(dataset, tmp_path):
    """Not rank 0 stuck in the next all-reduce (a gloo connection error here; with NCCL, a hang
    until its watchdog's timeout)."""
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "sitecustomize.py").write_text(_NAN_ON_RANK_1)
    run_dir = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", str(_free_port())]
    cmd += ["-m", "insta_dm.cli", "train", "--data", str(dataset), "--output", str(run_dir), "--epochs", "1"]
    cmd += ["--epoch-size", "3", "--batch-size", "1", "--height", str(H), "--width", str(W), "--workers", "0"]
    cmd += ["--log-every", "1", "--val-batches", "0", "--device", "cpu"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(tmp_path / "site")}
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode != 0
    output = result.stdout + result.stderr
    assert "step 2: non-finite loss in process 1; training stopped" in output, result.stderr[-3000:]
    assert "step 2: non-finite loss (loss = nan" in output
    assert "gloo" not in result.stderr.lower() and "Connection" not in result.stderr, result.stderr[-3000:]
    assert [r["step"] for r in _rows(run_dir)] == [1]


def test_tensorboard_gets_every_term_and_the_sample_images(dataset, tmp_path):
    accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    run_dir = tmp_path / "run"
    train(_config(dataset, run_dir, epoch_size=2, image_every=1), progress=False)
    events = accumulator.EventAccumulator(str(run_dir / "tensorboard"))
    events.Reload()
    tags = events.Tags()
    assert {f"train/{name}" for name in ("loss", *TERMS)} <= set(tags["scalars"])
    assert [e.step for e in events.Scalars("train/loss")] == [1, 2]
    assert "samples" in tags["images"]
    rows = _rows(run_dir)
    assert events.Scalars("train/photometric")[1].value == pytest.approx(rows[1]["photometric"], rel=1e-6)


def test_the_loss_goes_down_on_driving_scenes(driving_vis_dataset, tmp_path):
    """A short run on 3D driving scenes (whose photometric consistency holds): the loss falls."""
    run_dir = tmp_path / "run"
    train(_config(driving_vis_dataset, run_dir, epochs=3, epoch_size=10, lr=2e-4), progress=False)
    rows = _rows(run_dir)
    assert [r["step"] for r in rows] == list(range(1, 31))
    first, last = rows[:6], rows[-6:]
    mean = lambda rs, key: sum(r[key] for r in rs) / len(rs)  # noqa: E731
    assert mean(last, "loss") < 0.97 * mean(first, "loss"), (mean(first, "loss"), mean(last, "loss"))
    assert mean(last, "photometric") < 0.95 * mean(first, "photometric")
    assert any(r["instances"] > 0 for r in rows)  # the scenes' cars are in the batches


_TRAIN_AFTER_OPENCV = """
import sys
import cv2
import numpy as np
from insta_dm.cli import main

cv2.setNumThreads(2)  # OpenCV's thread pool busy in this process before the workers start
image = np.random.default_rng(0).random((1500, 1500), dtype=np.float32)
for _ in range(3):
    cv2.resize(image, (400, 400), interpolation=cv2.INTER_AREA)
main(sys.argv[1:], standalone_mode=True)
"""


def test_data_workers_load_every_epoch_as_the_main_process_does(dataset, tmp_path):
    """Two workers over three epochs (one loader for the run, started clean): the same batches and
    losses as loading in the main process. A forked worker hung at the second epoch before."""
    args = ["train", "--data", str(dataset), "--epochs", "3", "--epoch-size", "2", "--batch-size", "2"]
    args += ["--height", str(H), "--width", str(W), "--log-every", "1", "--val-batches", "0", "--seed", "3"]
    here = CliRunner().invoke(main, [*args, "--output", str(tmp_path / "here"), "--workers", "0"])
    assert here.exit_code == 0, here.output
    cmd = [sys.executable, "-c", _TRAIN_AFTER_OPENCV, *args, "--output", str(tmp_path / "workers"), "--workers", "2"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    here, there = _rows(tmp_path / "here"), _rows(tmp_path / "workers")
    assert [r["step"] for r in there] == [r["step"] for r in here] == list(range(1, 7))
    assert [r["loss"] for r in there] == pytest.approx([r["loss"] for r in here], rel=1e-5)
