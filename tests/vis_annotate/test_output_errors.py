"""An output that cannot be written (a full disk, a read-only or forbidden folder) stops the run with
one line naming the folder and the cause; nothing half written is taken for done, and the next run
after the cause is fixed finishes with the files a fresh run writes."""

from __future__ import annotations

import ctypes
import errno
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from synth_runs import dataset_files, synth_run_args
from synth_runs import synth_config as config

import vis_annotate.writers.atomic as atomic
from vis_annotate.cli import main
from vis_annotate.run.plan import STATE, build_plan
from vis_annotate.run.runner import run
from vis_annotate.writers.atomic import OutputError, write_bytes

SYNTH = dict(preset="clean", sequences=2, frames=6, height=64, width=160, seed=6)  # conftest.synth


@pytest.fixture(scope="module")
def fresh(synth, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fresh")
    assert run(config(synth, out), progress=False).merged
    return out


def cli_run(synth: Path, out: Path, *options: str):
    return CliRunner().invoke(main, [*synth_run_args(synth, out), *options])




def assert_nothing_claimed(out: Path) -> None:
    """No lock, no temporary file, no failure recorded for what the disk refused."""
    assert not list(out.rglob("lock.json")) and not list(out.rglob("*lock.json"))
    assert not list(out.rglob("*.tmp")) and not list(out.rglob("failed.json"))


@pytest.mark.parametrize(
    "code, cause",
    [
        (errno.ENOSPC, "no space left on the device (free some space and run again: what is done is kept)"),
        (errno.EDQUOT, "disk quota exceeded (free some space and run again: what is done is kept)"),
        (errno.EROFS, "read-only file system (choose another --output)"),
        (errno.EACCES, "permission denied (choose another --output, or make it writable)"),
    ],
)
def test_output_errors_name_the_folder_and_the_cause(tmp_path, monkeypatch, code, cause):
    def refused(*args):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(atomic.os, "replace", refused)
    with pytest.raises(OutputError) as e:
        write_bytes(tmp_path / "image" / "seq" / "000000.jpg", b"jpeg")
    assert str(e.value) == f"{tmp_path / 'image' / 'seq'}: {cause}" and e.value.errno == code
    assert list((tmp_path / "image" / "seq").iterdir()) == []  # the temporary file is gone


def test_other_errors_pass_unchanged(tmp_path):
    (tmp_path / "seq.txt").mkdir()  # a folder where a file goes: the sequence's own problem
    with pytest.raises(IsADirectoryError):
        write_bytes(tmp_path / "seq.txt", b"")


def test_a_disk_that_fills_mid_sequence_stops_the_run_and_the_next_run_finishes(synth, fresh, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real, calls = atomic.os.replace, []

    def fills_up(src, dst):
        calls.append(dst)
        if len(calls) > 15:  # in the first sequence, after its first frames
            raise OSError(errno.ENOSPC, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", fills_up)
    result = cli_run(synth, out)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert result.output.strip().endswith(
        "no space left on the device (free some space and run again: what is done is kept)"
    )
    assert str(out) in result.output
    monkeypatch.undo()
    assert_nothing_claimed(out)
    assert build_plan(config(synth, out)).states()["pending"] == ["seq0000", "seq0001"]
    assert cli_run(synth, out).exit_code == 0
    assert dataset_files(out) == dataset_files(fresh)


def test_every_marker_waits_for_its_files_on_the_disk(synth, tmp_path, monkeypatch):
    out, synced = tmp_path / "out", []
    real = atomic._syncfs()

    def syncfs(fd: int) -> int:
        folder = Path(os.readlink(f"/proc/self/fd/{fd}"))
        synced.append((folder.name, sorted(p.name for p in folder.iterdir() if p.suffix == ".json")))
        return real(fd)

    if real is None:
        pytest.skip("no syncfs(2) here (os.sync is used)")
    monkeypatch.setattr(atomic, "_syncfs", lambda: syncfs)
    assert run(config(synth, out), progress=False).merged
    # each sequence's files synced before its done.json, the dataset's before its manifest.json
    assert [folder for folder, _ in synced] == ["seq0000", "seq0001", "out"]
    assert all("ytvis.json" in names and "done.json" not in names for _, names in synced[:2])
    assert "youtube_vis.json" in synced[2][1] and "manifest.json" not in synced[2][1]
    assert (out / STATE / "seq0001" / "done.json").is_file() and (out / "manifest.json").is_file()


def test_a_write_the_disk_fails_late_is_caught_before_the_sequence_is_marked_done(synth, fresh, tmp_path, monkeypatch):
    """A network file system or a quota can accept a write and fail it at writeback: syncfs says so."""

    def fails(fd: int) -> int:
        ctypes.set_errno(errno.EDQUOT)
        return -1

    out = tmp_path / "out"
    monkeypatch.setattr(atomic, "_syncfs", lambda: fails)
    result = cli_run(synth, out)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert result.output.strip().endswith("disk quota exceeded (free some space and run again: what is done is kept)")
    assert not list(out.rglob("done.json")) and not (out / "manifest.json").exists()
    monkeypatch.undo()
    assert cli_run(synth, out).exit_code == 0
    assert dataset_files(out) == dataset_files(fresh)


@pytest.mark.parametrize("code, cause", [(errno.EROFS, "read-only file system"), (errno.EACCES, "permission denied")])
def test_an_output_that_cannot_be_written_is_one_line_before_any_work(synth, tmp_path, monkeypatch, code, cause):
    def refused(self, *args, **kw):
        raise OSError(code, os.strerror(code), str(self))

    monkeypatch.setattr(Path, "mkdir", refused)
    out = tmp_path / "out"
    result = cli_run(synth, out)
    assert (
        result.exit_code == 2
        and result.output.strip()
        == f"Error: {out / STATE}: {cause} (choose another --output"
        + (")" if code == errno.EROFS else ", or make it writable)")
    )


def _mount_tmpfs(folder: Path, size: str) -> bool:
    folder.mkdir(parents=True, exist_ok=True)
    if shutil.which("mount") is None:
        return False
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True
        ).returncode
        == 0
    )


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_real_full_disk_then_space_freed(synth, fresh, tmp_path, jobs):
    """On a 1 MiB tmpfs (needs root and a kernel that lets it mount one)."""
    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, "1m"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        out = disk / "out"
        result = cli_run(synth, out, "--jobs", jobs)
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
        assert "no space left on the device (free some space and run again" in result.output
        assert_nothing_claimed(out)
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        result = cli_run(synth, out, "--jobs", jobs)
        assert result.exit_code == 0, result.output
        assert dataset_files(out) == dataset_files(fresh)
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_a_finished_sequences_lock_goes_with_its_done_json(synth, tmp_path, monkeypatch):
    """Not once the next sequence is linked: a kill in between left a done sequence locked."""
    from vis_annotate.run import sequence

    out, seen = tmp_path / "out", []
    link = sequence._Annotation.link

    def second_waits(self):
        if self.planned.name == "seq0001":
            first = out / STATE / "seq0000"
            deadline = time.monotonic() + 30
            while (first / "lock.json").exists() and time.monotonic() < deadline:
                time.sleep(0.01)
            seen.append(((first / "done.json").is_file(), (first / "lock.json").exists()))
        return link(self)

    monkeypatch.setattr(sequence._Annotation, "link", second_waits)
    assert run(config(synth, out), progress=False).merged
    assert seen == [(True, False)]
