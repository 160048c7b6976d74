"""insta-dm's messages: a file that is no checkpoint is one line naming it (not torch's
weights_only essay), predict says what intrinsics it guessed, and predict / evaluate show progress."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from insta_dm.checkpoint import load_checkpoint
from insta_dm.cli import main


def test_a_pickled_module_is_one_line_naming_the_file(tmp_path):
    path = tmp_path / "model.pt"
    torch.save(torch.nn.Linear(2, 2), path)
    with pytest.raises(ValueError) as e:
        load_checkpoint(path)
    message = str(e.value)
    assert "\n" not in message and str(path) in message and "weights_only" not in message
    assert "pickles objects other than tensors" in message
    args = ["predict", "--checkpoint", str(path), "--input", str(tmp_path), "--output", str(tmp_path / "x")]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1, result.output


def test_bytes_that_are_no_pickle(tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("not a checkpoint\n")
    with pytest.raises(ValueError) as e:
        load_checkpoint(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


def test_predict_on_frames_without_a_camera_says_it_guessed(small_checkpoint, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("VIS_PROGRESS_SECONDS", "0")
    frames = tmp_path / "clip"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for t in range(2):
        cv2.imwrite(str(frames / f"{t:04d}.png"), rng.integers(0, 255, (64, 192, 3), dtype=np.uint8))
    out = tmp_path / "p"
    args = ["predict", "--checkpoint", str(small_checkpoint), "--input", str(frames), "--output", str(out)]
    result = CliRunner().invoke(main, [*args, "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert "intrinsics guessed (fx = fy = 192 px" in caplog.text and "--fov" in caplog.text
    assert "clip: 2/2 frames (100%)" in result.stderr
    caplog.clear()
    result = CliRunner().invoke(main, [*args, "--device", "cpu", "--fov", "90"])
    assert result.exit_code == 0 and "guessed" not in caplog.text
