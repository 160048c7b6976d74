"""`vis-annotate demo` never replaces what another command (or a demo with other options) made
in its folder without --overwrite."""

from __future__ import annotations

import json

from click.testing import CliRunner

from vis_annotate.cli import main


def _demo(out, *extra: str):
    args = ["demo", "--out", str(out), "--sequences", "1", "--frames", "6", *extra]
    return CliRunner().invoke(main, args)


def test_demo_with_other_options_is_refused_without_overwrite(tmp_path):
    out = tmp_path / "demo"
    assert _demo(out, "--preset", "clean").exit_code == 0
    assert json.loads((out / "demo.json").read_text()) == {"preset": "clean", "sequences": 1, "frames": 6}
    before = (out / "synth" / "synth.json").read_text()
    assert _demo(out, "--preset", "clean").exit_code == 0  # the same demo again: the same files
    result = _demo(out, "--preset", "noisy")
    assert result.exit_code == 2
    assert "synth and dataset made by a demo with preset clean" in result.output and "--overwrite" in result.output
    assert (out / "synth" / "synth.json").read_text() == before
    result = _demo(out, "--preset", "noisy", "--overwrite")
    assert result.exit_code == 0, result.output
    assert json.loads((out / "synth" / "synth.json").read_text())["preset"] == "noisy"


def test_demo_leaves_a_folder_another_command_made(tmp_path):
    out = tmp_path / "data"
    result = CliRunner().invoke(main, ["synth", str(out / "synth"), "--preset", "clean", "--frames", "4"])
    assert result.exit_code == 0, result.output
    result = _demo(out)
    assert result.exit_code == 2 and "made by another command" in result.output


def test_demo_is_not_written_into_a_dataset_of_run(tmp_path):
    out = tmp_path / "data"
    (out / ".state").mkdir(parents=True)  # what `vis-annotate run` leaves in its output
    result = _demo(out)
    assert result.exit_code == 2 and "is a dataset `vis-annotate run` wrote" in result.output
    assert sorted(p.name for p in out.iterdir()) == [".state"]
