"""insta-dm under faults and bad input, as a user meets them: each test builds the fault and checks
the message (one line naming the file or option), the exit status and what is on disk."""

from __future__ import annotations

import errno
import json
import os
import platform
import re
import shutil
import signal
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from conftest import SMALL

from insta_dm.checkpoint import list_checkpoints, load_checkpoint
from insta_dm.cli import main
from vis_annotate.errors import UserError, error_line

H, W = SMALL
_PROGRESS = re.compile(r"\d+%\|.*\| *\d+/\d+ \[")  # tqdm's bar
# What a command prints on its way before it stops: insta-dm train's report (the start lines and
# one line per epoch) and progress as plain lines (vis_annotate.progress, off a terminal).
_REPORT = re.compile(r"^(insta-dm train: |data |run |config: | {2}a step at |epoch \d+/\d+|validate epoch |\S+: \d+/\d+ \w+ \()")


def _train_args(data: Path, output: Path, *extra: str) -> list[str]:
    args = ["train", "--data", str(data), "--output", str(output), "--epochs", "1", "--epoch-size", "1"]
    args += ["--batch-size", "1", "--height", str(H), "--width", str(W), "--workers", "0", "--val-batches", "0"]
    return [*args, "--log-every", "1", *extra]


def _one_line(result) -> str:
    """The error line of a failed command (and that it is the only line of its output)."""
    lines = [
        line
        for line in result.output.splitlines()
        if line.strip() and not _PROGRESS.search(line) and not _REPORT.match(line)
    ]
    assert "Traceback" not in result.output
    assert len(lines) == 1, result.output
    return lines[0]


def test_user_errors_and_os_errors_are_one_line_and_a_bug_keeps_its_traceback(tmp_path, monkeypatch):
    import insta_dm.train

    args = _train_args(tmp_path / "data", tmp_path / "run")
    for error, code in [
        (UserError("train.txt: no snippet"), 2),
        (OSError(errno.EACCES, "Permission denied", str(tmp_path / "x.pt")), 2),
        (KeyError("model"), 1),
        (RuntimeError("size mismatch"), 1),
        (ZeroDivisionError("division by zero"), 1),
    ]:

        def fail(cfg, error=error, **_):
            raise error

        monkeypatch.setattr(insta_dm.train, "train", fail)
        result = CliRunner().invoke(main, args)
        assert result.exit_code == code, (error, result.output)
        if code == 2:
            assert _one_line(result) == f"Error: {error_line(error)}"
        else:
            assert result.exception is error  # not caught: a bug shows where it is
    assert error_line(OSError(errno.EACCES, "Permission denied", "/a/b")) == "/a/b: permission denied"
    assert error_line(OSError(errno.ENOSPC, "No space left on device", "/a")) == "/a: no space left on the device"


def _rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def uninterrupted(small_vis_dataset, tmp_path_factory) -> Path:
    """A run of two epochs of two steps, not interrupted."""
    run_dir = tmp_path_factory.mktemp("whole") / "run"
    result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir, "--epochs", "2", "--epoch-size", "2"))
    assert result.exit_code == 0, result.output
    return run_dir


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_checkpoints_the_last_step_and_resume_continues_exactly(
    small_vis_dataset, uninterrupted, tmp_path, monkeypatch, signum
):
    from insta_dm.model import InstaDM

    forward, calls = InstaDM.forward, {"n": 0}

    def interrupted(self, batch, **kw):
        calls["n"] += 1
        if calls["n"] == 3:  # the signal arrives during step 3 (mid-epoch): that step still finishes
            os.kill(os.getpid(), signum)
        return forward(self, batch, **kw)

    monkeypatch.setattr(InstaDM, "forward", interrupted)
    # What the process had before (SIG_IGN where it was started in the background, as nohup and CI do).
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    run_dir = tmp_path / "parts"
    args = _train_args(small_vis_dataset, run_dir, "--epochs", "2", "--epoch-size", "2")
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 128 + signum, result.output
    line = _one_line(result)
    assert signal.Signals(signum).name in line and "after step 3" in line and "step_00000003.pt" in line
    assert [s for s, _ in list_checkpoints(run_dir)] == [2, 3]
    assert [r["step"] for r in _rows(run_dir)] == [1, 2, 3]
    assert not (run_dir / "lock.json").exists()
    monkeypatch.setattr(InstaDM, "forward", forward)
    assert {s: signal.getsignal(s) for s in handlers} == handlers  # handlers restored

    resumed = CliRunner().invoke(main, [*args, "--resume"])
    assert resumed.exit_code == 0, resumed.output
    a, b = _rows(uninterrupted), _rows(run_dir)
    assert [r["step"] for r in b] == [1, 2, 3, 4]
    for ra, rb in zip(a, b):
        assert ra["loss"] == pytest.approx(rb["loss"], rel=1e-5, abs=1e-7), (ra, rb)
    final_a = load_checkpoint(list_checkpoints(uninterrupted)[-1][1])["model"]
    final_b = load_checkpoint(list_checkpoints(run_dir)[-1][1])["model"]
    for key in final_a:
        torch.testing.assert_close(final_a[key], final_b[key], rtol=1e-4, atol=1e-5)


def test_a_run_without_mixed_precision_resumes_with_it(small_vis_dataset, tmp_path, monkeypatch):
    """A CPU run's checkpoint holds a disabled GradScaler's {}; resumed where AMP is on (a GPU,
    which config.json's requested "amp": true asks for), the scaler starts afresh."""
    run_dir = tmp_path / "run"
    assert CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir)).exit_code == 0
    assert load_checkpoint(list_checkpoints(run_dir)[-1][1])["scaler"] == {}
    scaler = torch.amp.GradScaler
    monkeypatch.setattr(torch.amp, "GradScaler", lambda device, enabled: scaler("cpu", enabled=True))
    result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir, "--epochs", "2", "--resume"))
    assert result.exit_code == 0, result.output
    assert load_checkpoint(list_checkpoints(run_dir)[-1][1])["scaler"]["scale"] > 0


def test_a_stop_at_an_epochs_last_step_leaves_its_validation_to_the_resumed_run(
    small_vis_dataset, tmp_path, monkeypatch
):
    from insta_dm.model import InstaDM

    forward, calls = InstaDM.forward, {"n": 0}

    def interrupted(self, batch, **kw):
        calls["n"] += 1
        if calls["n"] == 2:  # during step 2, the first epoch's last
            os.kill(os.getpid(), signal.SIGTERM)
        return forward(self, batch, **kw)

    monkeypatch.setattr(InstaDM, "forward", interrupted)
    run_dir = tmp_path / "run"
    args = _train_args(small_vis_dataset, run_dir, "--epochs", "2", "--epoch-size", "2", "--val-batches", "1")
    assert CliRunner().invoke(main, args).exit_code == 128 + signal.SIGTERM
    assert [r["step"] for r in _rows(run_dir) if r.get("split") == "val"] == []
    monkeypatch.setattr(InstaDM, "forward", forward)
    resumed = CliRunner().invoke(main, [*args, "--resume"])
    assert resumed.exit_code == 0, resumed.output
    assert "validation of epoch 1, which the stop had left out: val loss" in resumed.output
    assert [(r["step"], r["epoch"]) for r in _rows(run_dir) if r.get("split") == "val"] == [(2, 1), (4, 2)]
    # resumed again at the end: the validation is there, nothing is repeated
    again = CliRunner().invoke(main, [*args, "--resume"])
    assert again.exit_code == 0 and "which the stop had left out" not in again.output
    assert len([r for r in _rows(run_dir) if r.get("split") == "val"]) == 2


def test_an_update_that_makes_a_weight_non_finite_stops_and_saves_nothing_of_it(
    small_vis_dataset, tmp_path, monkeypatch
):
    step, calls = torch.optim.Adam.step, {"n": 0}

    def poisoned(self, *a, **kw):
        out = step(self, *a, **kw)
        calls["n"] += 1
        if calls["n"] == 3:
            with torch.no_grad():
                self.param_groups[0]["params"][5].view(-1)[0] = float("inf")
        return out

    monkeypatch.setattr(torch.optim.Adam, "step", poisoned)
    run_dir = tmp_path / "run"
    result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir, "--epochs", "2", "--epoch-size", "2"))
    assert result.exit_code == 1
    line = _one_line(result)
    assert "step 3" in line and "non-finite" in line and "step_00000002.pt" in line
    assert [s for s, _ in list_checkpoints(run_dir)] == [2]
    weights = load_checkpoint(list_checkpoints(run_dir)[-1][1])["model"]
    assert all(bool(torch.isfinite(v).all()) for v in weights.values() if v.is_floating_point())
    assert [r["step"] for r in _rows(run_dir)] == [1, 2]


def test_lr_inf_and_other_out_of_range_options_are_refused_before_anything_is_written(small_vis_dataset, tmp_path):
    for option, value, message in [
        ("--lr", "inf", "--lr must be finite"),
        ("--lr-decay-every", "0", "--lr-decay-every must be >= 1"),
        ("--lr-decay-every", "-3", "--lr-decay-every must be >= 1"),
        ("--upscale", "0", "--upscale must be an integer >= 1"),
        ("--seed", "-1", "--seed must be >= 0"),
        ("--geometric-weight", "-1", "--geometric-weight must be >= 0"),
        ("--photometric-weight", "nan", "--photometric-weight must be finite"),
        ("--workers", "-1", "--workers must be >= 0"),
        ("--lr-decay", "2", "--lr-decay must be <= 1"),
    ]:
        run_dir = tmp_path / "run"
        result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir, option, value))
        assert result.exit_code == 2, (option, value, result.output)
        assert message in _one_line(result), (option, result.output)
        assert not run_dir.exists()
    run_dir = tmp_path / "run"
    args = _train_args(small_vis_dataset, run_dir, "--val-batches", "1", "--val-depth", str(tmp_path / "nothere"))
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "--val-depth" in _one_line(result) and "no such folder" in _one_line(result)
    assert not run_dir.exists()  # no config.json, no tensorboard/


def _live_process():
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])


def _lock_of(pid: int) -> str:
    from dataclasses import asdict

    from vis_annotate.run.lock import LockHolder, _process_start

    holder = LockHolder(platform.node(), pid, _process_start(pid), "2026-01-01T00:00:00+0000", "0" * 32)
    return json.dumps(asdict(holder))


def test_a_second_run_into_one_folder_is_refused_naming_the_holder(small_vis_dataset, tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    holder = _live_process()
    try:
        (run_dir / "lock.json").write_text(_lock_of(holder.pid))
        result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir))
        assert result.exit_code == 2
        line = _one_line(result)
        assert str(run_dir / "lock.json") in line and f"pid {holder.pid}" in line
        assert sorted(p.name for p in run_dir.iterdir()) == ["lock.json"]  # nothing written, the lock kept
    finally:
        holder.kill()
        holder.wait()
    # The holder is gone: its lock is taken over and the run trains.
    result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir))
    assert result.exit_code == 0, result.output
    assert [s for s, _ in list_checkpoints(run_dir)] == [1] and not (run_dir / "lock.json").exists()


def test_a_torn_last_metrics_row_is_dropped_and_a_torn_middle_row_is_refused(small_vis_dataset, tmp_path, caplog):
    run_dir = tmp_path / "run"
    args = _train_args(small_vis_dataset, run_dir, "--epoch-size", "3", "--checkpoint-every", "2")
    assert CliRunner().invoke(main, args).exit_code == 0
    assert [s for s, _ in list_checkpoints(run_dir)] == [2, 3]
    list_checkpoints(run_dir)[-1][1].unlink()  # killed during the append of step 3's row
    text = (run_dir / "metrics.jsonl").read_text().splitlines()
    (run_dir / "metrics.jsonl").write_text("\n".join(text[:2]) + "\n" + text[2][:17])
    result = CliRunner().invoke(main, [*args, "--resume"])
    assert result.exit_code == 0, result.output
    assert "torn last row" in caplog.text and "metrics.jsonl line 3" in caplog.text
    assert [r["step"] for r in _rows(run_dir)] == [1, 2, 3]

    for _, path in list_checkpoints(run_dir)[1:]:
        path.unlink()
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    lines[1] = lines[1][:10]
    (run_dir / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    before = (run_dir / "metrics.jsonl").read_bytes()
    result = CliRunner().invoke(main, [*args, "--resume"])
    assert result.exit_code == 2
    assert f"{run_dir / 'metrics.jsonl'} line 2: not a JSON row" in _one_line(result)
    assert (run_dir / "metrics.jsonl").read_bytes() == before  # left for the user to repair


def test_temporary_files_of_killed_checkpoint_saves_are_swept_when_a_run_starts(small_vis_dataset, tmp_path, caplog):
    run_dir = tmp_path / "run"
    assert CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir)).exit_code == 0
    dead = _live_process()
    dead.kill()
    dead.wait()
    stale = run_dir / "checkpoints" / f".step_00000003.pt.{dead.pid}.0123abcd.tmp"
    stale.write_bytes(b"\0" * 100_000)
    other = run_dir / "checkpoints" / "notes.txt"
    other.write_text("mine")
    result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir, "--resume"))
    assert result.exit_code == 0, result.output
    assert not stale.exists() and other.exists()
    assert str(stale) in caplog.text
    assert [s for s, _ in list_checkpoints(run_dir)] == [1]


def test_a_full_disk_during_a_checkpoint_save_is_one_line_and_keeps_the_previous(
    small_vis_dataset, tmp_path, monkeypatch
):
    run_dir = tmp_path / "run"
    assert CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir)).exit_code == 0
    save = torch.save

    def full_disk(obj, f, *a, **kw):
        f.write(b"\0" * 1000)  # part of it written, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    result = CliRunner().invoke(main, _train_args(small_vis_dataset, run_dir, "--epochs", "2", "--resume"))
    monkeypatch.setattr(torch, "save", save)
    assert result.exit_code == 2
    line = _one_line(result)
    assert f"{run_dir / 'checkpoints'}: no space left on the device" in line
    assert [s for s, _ in list_checkpoints(run_dir)] == [1]
    assert load_checkpoint(list_checkpoints(run_dir)[-1][1])["step"] == 1  # intact
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["step_00000001.pt"]  # no temporary


def _copy_dataset(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_a_train_split_without_a_snippet_names_train_txt(small_vis_dataset, tmp_path):
    data = _copy_dataset(small_vis_dataset, tmp_path / "data")
    (data / "train.txt").write_text("")
    result = CliRunner().invoke(main, _train_args(data, tmp_path / "run"))
    assert result.exit_code == 2
    assert _one_line(result) == f"Error: {data / 'train.txt'}: nothing to train on, it lists no sequence"
    name = sorted(p.name for p in (data / "image").iterdir())[0]
    frames = sorted((data / "image" / name).glob("*.jpg"))
    for frame in frames[2:]:
        frame.unlink()
        (data / "instances" / name / f"{frame.stem}.png").unlink()
    (data / "train.txt").write_text(f"{name}\n")
    result = CliRunner().invoke(main, _train_args(data, tmp_path / "run"))
    assert result.exit_code == 2
    line = _one_line(result)
    assert str(data / "train.txt") in line and "none of its 1 sequence(s) has 3 frames" in line
    assert not (tmp_path / "run").exists()


def _broken_checkpoint(small_checkpoint: Path, dst: Path, change) -> Path:
    state = torch.load(small_checkpoint, weights_only=True)
    change(state)
    torch.save(state, dst)
    return dst


def _another_arch(state):
    state["config"]["arch"] = "dispresnet"


def _no_config(state):
    del state["config"]


def _missing_key(state):
    del state["model"][next(k for k in state["model"] if k.startswith("ego_pose_net."))]


def _other_shape(state):
    key = next(k for k in state["model"] if k.endswith(".weight") and state["model"][k].ndim == 4)
    state["model"][key] = torch.zeros(3, 3, 3, 3)


@pytest.mark.parametrize(
    "change, message",
    [
        (_another_arch, "do not fit the dispresnet model"),
        (_no_config, "records no training configuration"),
        (_missing_key, "1 weight(s) missing (ego_pose_net."),
        (_other_shape, "1 of another shape"),
    ],
)
def test_predict_with_a_checkpoint_that_does_not_fit_names_it(
    small_checkpoint, small_vis_dataset, tmp_path, change, message
):
    checkpoint = _broken_checkpoint(small_checkpoint, tmp_path / "bad.pt", change)
    out = tmp_path / "pred"
    args = ["predict", "--checkpoint", str(checkpoint), "--input", str(small_vis_dataset), "--output", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, result.output
    line = _one_line(result)
    assert line.startswith(f"Error: {checkpoint}: ") and message in line, line
    assert not out.exists()


def test_predict_into_an_output_it_cannot_write_is_one_line(small_checkpoint, small_vis_dataset, tmp_path, monkeypatch):
    (tmp_path / "file").write_text("")
    under_a_file = tmp_path / "file" / "pred"
    args = ["predict", "--checkpoint", str(small_checkpoint), "--input", str(small_vis_dataset), "--output"]
    result = CliRunner().invoke(main, [*args, str(under_a_file)])
    assert result.exit_code == 2
    assert _one_line(result) == f"Error: {under_a_file}: not a directory"

    import numpy as np

    def read_only(path, *a, **kw):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(np, "save", read_only)
    out = tmp_path / "pred"
    result = CliRunner().invoke(main, [*args, str(out)])
    assert result.exit_code == 2
    assert _one_line(result) == f"Error: {out}: read-only file system (choose another --output)"


def test_bad_id_maps_and_frame_sizes_fail_before_step_1(small_vis_dataset, tmp_path):
    import cv2
    import numpy as np

    data = _copy_dataset(small_vis_dataset, tmp_path / "data")
    name = (data / "train.txt").read_text().split()[0]  # a training sequence
    id_map = data / "instances" / name / "000002.png"
    cv2.imwrite(str(id_map), np.zeros((H, W), np.uint8))  # 8-bit: class ids above 255 lost
    frame = data / "image" / name / "000004.jpg"
    cv2.imwrite(str(frame), np.zeros((H, W + 32, 3), np.uint8))
    run_dir = tmp_path / "run"
    result = CliRunner().invoke(main, _train_args(data, run_dir))
    assert result.exit_code == 2
    line = _one_line(result)
    assert f"instances/{name}/000002.png is not a 16-bit single-channel id map (bit depth 8" in line
    assert f"image/{name}/000004.jpg is {W + 32}x{H}, image/{name}/000000.jpg {W}x{H}" in line
    assert not run_dir.exists()


def test_a_bad_file_found_by_a_loader_worker_is_its_one_line(small_vis_dataset, tmp_path):
    data = _copy_dataset(small_vis_dataset, tmp_path / "data")
    for id_map in (data / "instances").rglob("*.png"):  # a good header, then garbage: only decoding finds it
        id_map.write_bytes(id_map.read_bytes()[:33] + b"\0" * 50)
    run_dir = tmp_path / "run"
    result = CliRunner().invoke(main, _train_args(data, run_dir, "--workers", "1"))
    assert result.exit_code == 2, result.output
    line = _one_line(result)
    expected = rf"Error: {data}/instances/\S+\.png: cannot read the instance id map \(missing or not an image\)"
    assert re.fullmatch(expected, line), line
    assert list_checkpoints(run_dir) == []
