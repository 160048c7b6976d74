"""What `insta-dm train` tells and keeps: the start report, progress with the loss, one line per
epoch, metrics.jsonl numbered as the bar, validation depth metrics against the synth scenes' true
depth, best.pt beside the newest checkpoints, --keep-checkpoints, resume from RUN/config.json, and
warnings for data without instances or validation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import SMALL

from insta_dm.checkpoint import list_checkpoints
from insta_dm.cli import main
from insta_dm.train import TrainConfig, train

H, W = SMALL


def _rows(run: Path, split: str | None = None) -> list[dict]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r.get("split") == split]


@pytest.fixture(scope="module")
def driving_run(driving_vis_dataset, tmp_path_factory):
    """Two one-step epochs on the driving scenes through the CLI, a third by --resume."""
    run = tmp_path_factory.mktemp("train-out") / "run"
    args = ["train", "--data", str(driving_vis_dataset), "--output", str(run), "--epochs", "2", "--epoch-size", "1"]
    args += ["--batch-size", "1", "--height", str(H), "--width", str(W), "--workers", "0", "--log-every", "1"]
    args += ["--val-batches", "1", "--keep-checkpoints", "1", "--best-metric", "abs_rel"]
    first = CliRunner().invoke(main, args, env={"VIS_PROGRESS": "lines", "VIS_PROGRESS_SECONDS": "0"})
    assert first.exit_code == 0, first.output
    resume = ["train", "--data", str(driving_vis_dataset), "--output", str(run), "--epochs", "3", "--resume"]
    second = CliRunner().invoke(main, resume, env={"VIS_PROGRESS": "lines", "VIS_PROGRESS_SECONDS": "0"})
    assert second.exit_code == 0, second.output
    return run, first, second


def test_the_start_report_names_device_config_and_plan(driving_run):
    _, first, _ = driving_run
    err = first.stderr
    assert "insta-dm train: device cpu, mixed precision off" in err
    assert "2 epochs x 1 steps = 2 steps of 1 snippets at 64x192" in err
    config = json.loads(next(line for line in err.splitlines() if line.startswith("config: "))[len("config: ") :])
    assert config["height"] == H and config["amp"] is False and config["device"] == "cpu"


def test_config_json_records_what_is_in_force(driving_run):
    run, _, _ = driving_run
    record = json.loads((run / "config.json").read_text())
    assert record["device"] == "cpu" and record["config"]["amp"] is False
    assert record["requested"]["amp"] is True and record["requested"]["device"] == "auto"


def test_progress_shows_the_loss_and_each_epoch_gets_a_line(driving_run):
    run, first, _ = driving_run
    err = first.stderr
    assert "epoch 1/2: 1/1 steps (100%)" in err and "loss=" in err
    assert "validate epoch 1: 1/1 batches (100%)" in err
    line = next(line for line in err.splitlines() if line.startswith("epoch 2/2 (step 2)"))
    assert "train loss" in line and "(1 snippets)" in line and "val loss" in line and "abs_rel" in line
    assert "run ETA" in line
    assert "\r" not in err


def test_metrics_rows_count_epochs_as_the_bar(driving_run):
    run, _, _ = driving_run
    assert [(r["step"], r["epoch"]) for r in _rows(run)] == [(1, 1), (2, 2), (3, 3)]
    assert [r["epoch"] for r in _rows(run, "val")] == [1, 2, 3]


def test_validation_scores_depth_against_the_synth_truth(driving_run):
    run, first, _ = driving_run
    assert "with depth ground truth" in first.stderr and "; none crop)" in first.stderr
    for row in _rows(run, "val"):
        assert 0 < row["abs_rel"] < 10 and 0 <= row["a1"] <= 1 and row["snippets"] == 1


def test_resume_takes_the_run_folder_however_its_path_is_written(driving_run, driving_vis_dataset, monkeypatch):
    run, _, _ = driving_run
    monkeypatch.chdir(run.parent)
    for output in (f"{run}/", f"./{run.name}", f"../{run.parent.name}/{run.name}"):
        args = ["train", "--data", str(driving_vis_dataset), "--output", output, "--epochs", "3", "--resume"]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output  # 3 epochs done: nothing to train


def test_resume_with_another_best_metric_starts_its_best_afresh(driving_run, driving_vis_dataset, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(driving_run[0], run)
    args = ["train", "--data", str(driving_vis_dataset), "--output", str(run), "--epochs", "4", "--resume"]
    result = CliRunner().invoke(main, [*args, "--best-metric", "a1"])
    assert result.exit_code == 0, result.output
    assert "best.pt was the best by abs_rel (step " in result.stderr and "from now on, by a1" in result.stderr
    best = json.loads((run / "checkpoints" / "best.json").read_text())
    assert best["metric"] == "a1" and best["step"] == 4  # the only a1 value counted; abs_rel's old best is not
    assert best["value"] == pytest.approx(_rows(run, "val")[-1]["a1"])


@pytest.mark.parametrize(
    ("reader", "option", "crop"),
    [("kitti", "auto", "garg"), ("folder", "auto", "none"), (None, "auto", "none"), ("kitti", "none", "none"),
     ("folder", "garg", "garg")],
)  # fmt: skip
def test_validation_crops_kitti_frames_as_the_eigen_split_is_scored(tmp_path, reader, option, crop):
    from insta_dm.train import _val_crop

    if reader is not None:
        (tmp_path / "manifest.json").write_text(json.dumps({"config": {"reader": reader, "input": "raw"}}))
    cfg = TrainConfig(data=str(tmp_path), output=str(tmp_path / "run"), val_crop=option)
    assert _val_crop(cfg) == crop


def test_best_checkpoint_beside_the_kept_ones(driving_run):
    run, _, _ = driving_run
    assert [step for step, _ in list_checkpoints(run)] == [3]  # --keep-checkpoints 1
    best = json.loads((run / "checkpoints" / "best.json").read_text())
    values = {r["step"]: r["abs_rel"] for r in _rows(run, "val")}
    assert best["metric"] == "abs_rel" and best["value"] == pytest.approx(min(values.values()))
    assert best["step"] == min(values, key=values.get)
    assert (run / "checkpoints" / "best.pt").is_file()


def test_resume_reads_the_runs_options_and_says_where_it_goes_on(driving_run, driving_vis_dataset):
    run, _, second = driving_run
    assert "resumed from step 2" in second.stderr
    assert json.loads((run / "config.json").read_text())["config"]["height"] == H
    args = ["train", "--data", str(driving_vis_dataset), "--output", str(run), "--resume", "--height", "128"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    assert "--height 64 -> 128" in result.output and "leave them out" in result.output


def test_data_without_instances_or_validation_is_warned(tmp_path):
    from vis_annotate.config import resolve_config
    from vis_annotate.run.runner import run as annotate
    from vis_annotate.synth import generate

    synth = tmp_path / "synth"
    generate(synth, preset="clean", sequences=1, frames=4, height=H, width=W, seed=1)
    data = tmp_path / "vis"
    cfg = resolve_config("folder", synth / "input", data, detections=str(synth / "detections.json"), min_score=0.9999)
    assert annotate(cfg, progress=False).empty == ["seq0000"]
    said = []
    cfg = TrainConfig(
        data=str(data), output=str(tmp_path / "run"), epochs=1, epoch_size=1, batch_size=1, height=H, width=W,
        workers=0,
    )  # fmt: skip
    train(cfg, progress=False, echo=said.append)
    assert any("holds no instance in any train frame" in line for line in said)
    assert any("no validation" in line and "val.txt" in line for line in said)
