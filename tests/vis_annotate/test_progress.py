"""Progress shown by long commands: bars on a terminal, plain periodic lines in a log
(vis_annotate.progress), per frame within a sequence, and the warnings of empty results."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from synth_runs import synth_config

from vis_annotate import progress as progress_module
from vis_annotate.cli import main
from vis_annotate.progress import Progress, format_seconds, progress, progress_mode
from vis_annotate.run.runner import run
from vis_annotate.synth import generate


class FakeClock:
    """time.monotonic that stands still until :meth:`advance`."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def clock(monkeypatch):
    fake = FakeClock()
    monkeypatch.setattr(progress_module.time, "monotonic", fake)
    return fake


def test_lines_report_done_total_rate_and_eta(clock):
    stream = io.StringIO()
    with Progress(4, "seq0000", "frame", stream=stream, interval=0.0, start_line=True) as shown:
        for _ in range(4):
            clock.advance(2.0)
            shown.update()
    lines = stream.getvalue().splitlines()
    assert lines[0] == "seq0000: 0/4 frames (0%)"
    # 1 frame in 2 s, 3 left at 2 s each
    assert lines[1] == "seq0000: 1/4 frames (25%), 2.0 s/frame, ETA 0:06"
    assert lines[-1].startswith("seq0000: 4/4 frames (100%)") and "took" in lines[-1]
    assert len(lines) == 5  # no second final line at close


def test_lines_come_at_the_interval_only(clock):
    stream = io.StringIO()
    with Progress(100, "train", "step", stream=stream, interval=30.0) as shown:
        for _ in range(50):
            clock.advance(2.0)
            shown.update()
    lines = stream.getvalue().splitlines()
    # 2 s a step: the first step, then a line each 30 s (15 steps), then the last count
    assert lines[0].startswith("train: 1/100 steps (1%)")
    assert lines[-1].startswith("train: 50/100 steps (50%)") and "took" in lines[-1]
    assert len(lines) == 2 + 49 // 15
    assert "\r" not in stream.getvalue()


def test_postfix_is_part_of_the_line(clock):
    stream = io.StringIO()
    shown = Progress(None, "epoch 1/2", "step", stream=stream, interval=0.0)
    shown.set_postfix(loss=0.123456)
    shown.update()
    assert stream.getvalue().splitlines()[-1].endswith("loss=0.1235")


def test_mode_follows_the_stream_and_the_environment(monkeypatch):
    monkeypatch.delenv("VIS_PROGRESS", raising=False)
    assert progress_mode(True, Terminal()) == "bar"
    assert progress_mode(True, io.StringIO()) == "lines"
    assert progress_mode(False, Terminal()) == "off"
    monkeypatch.setenv("VIS_PROGRESS", "lines")
    assert progress_mode(True, Terminal()) == "lines"
    monkeypatch.setenv("VIS_PROGRESS", "off")
    assert list(progress(range(3), "x", stream=io.StringIO())) == [0, 1, 2]


def test_a_terminal_gets_a_bar(monkeypatch):
    monkeypatch.delenv("VIS_PROGRESS", raising=False)
    stream = Terminal()
    assert list(progress(range(3), "seq", "frame", stream=stream)) == [0, 1, 2]
    assert "\r" in stream.getvalue() and "3/3" in stream.getvalue()


def test_format_seconds():
    assert format_seconds(65) == "1:05"
    assert format_seconds(3725) == "1:02:05"


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("progress-synth")
    generate(root, preset="clean", sequences=2, frames=5, height=48, width=96, seed=3)
    return root


def test_run_in_a_log_shows_frames_and_stage_of_each_sequence(synth, tmp_path, monkeypatch):
    monkeypatch.setenv("VIS_PROGRESS_SECONDS", "0")
    args = ["run", "--input", str(synth / "input"), "--output", str(tmp_path / "out")]
    result = CliRunner().invoke(main, args + ["--detections", str(synth / "detections.json")])
    assert result.exit_code == 0, result.output
    err = result.stderr
    assert "seq0000 [segment, flow, track]: 3/5 frames (60%)" in err
    assert "seq0001 [write masks]: 5/5 frames (100%)" in err
    assert "sequences: 2/2 sequences (100%)" in err
    assert "\r" not in err


def test_synth_in_a_log_counts_frames(tmp_path, monkeypatch):
    monkeypatch.setenv("VIS_PROGRESS_SECONDS", "0")
    args = ["synth", str(tmp_path / "s"), "--preset", "driving-clean", "--sequences", "2", "--frames", "2"]
    result = CliRunner().invoke(main, args + ["--height", "32", "--width", "64"])
    assert result.exit_code == 0, result.output
    assert "synth driving-clean: 3/4 frames (75%)" in result.stderr


def test_synth_into_an_existing_set_names_the_flag(synth):
    result = CliRunner().invoke(main, ["synth", str(synth), "--preset", "clean"])
    assert result.exit_code == 2 and "pass --overwrite" in result.output


def test_sequences_without_tracks_are_warned_in_summary_and_manifest(synth, tmp_path):
    out = tmp_path / "out"
    summary = run(synth_config(synth, out, min_score=0.9999), progress=False)
    assert summary.merged and sorted(summary.done) == ["seq0000", "seq0001"]
    assert summary.empty == ["seq0000", "seq0001"]
    warnings = json.loads((out / "manifest.json").read_text())["warnings"]
    assert any(w.startswith("seq0000: no tracks") for w in warnings)
    assert any(w.startswith("seq0001: no tracks") for w in warnings)
    args = ["run", "--input", str(synth / "input"), "--output", str(tmp_path / "cli")]
    args += ["--detections", str(synth / "detections.json"), "--min-score", "0.9999"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0 and "2 annotated (2 without any track" in result.stdout


def test_a_normal_run_has_no_warnings(synth, tmp_path):
    out = tmp_path / "out"
    summary = run(synth_config(synth, out, val_fraction=0.5), progress=False)
    assert summary.empty == []
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["split"]["val"] and manifest["warnings"] == []
