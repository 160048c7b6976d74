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


@pytest.mark.parametrize("text", ["not a checkpoint\n", '{"step": 1, "loss": 0.5}\n', "hi there\n"])
def test_bytes_that_are_no_pickle(tmp_path, text):
    path = tmp_path / "notes.pt"
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        load_checkpoint(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)
    assert str(e.value).endswith("(not a file torch.save wrote; expected RUN/checkpoints/step_*.pt of insta-dm train)")


def test_a_checkpoint_cut_short_is_named_damaged(tmp_path):
    path = tmp_path / "step_00000001.pt"
    torch.save({"format": 1, "model": {"w": torch.zeros(1000)}}, path)
    path.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(ValueError, match=r"step_00000001\.pt: not an insta-dm checkpoint \(a damaged torch file"):
        load_checkpoint(path)


def test_the_checkpoints_folder_names_its_run(tmp_path):
    from insta_dm.checkpoint import resolve_checkpoint

    folder = tmp_path / "run" / "checkpoints"
    folder.mkdir(parents=True)
    for step in (10, 20):
        (folder / f"step_{step:08d}.pt").write_bytes(b"")
    assert resolve_checkpoint(folder) == resolve_checkpoint(tmp_path / "run") == folder / "step_00000020.pt"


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
