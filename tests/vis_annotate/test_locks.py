"""Lock files, and two runs sharing one output folder: one writes a sequence at a time, a second run
leaves it alone, and a lock whose holder is gone is taken over (on its host) or named."""

from __future__ import annotations

import json
import logging
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import pytest
from click.testing import CliRunner
from synth_runs import synth_config as config
from synth_runs import synth_run_args

import vis_annotate.run.runner as runner
from vis_annotate.cli import main
from vis_annotate.run.lock import LockedError, LockHolder, _process_start, acquire, wait_for
from vis_annotate.run.plan import SEQUENCE_LOCK, STATE, build_plan
from vis_annotate.run.runner import run


@pytest.fixture
def sleeper():
    """A live process of this host that is not this one (a run that holds a lock)."""
    process = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    yield process
    process.kill()
    process.wait()


def holder_of(pid: int, host: str | None = None) -> LockHolder:
    return LockHolder(host or platform.node(), pid, _process_start(pid), "2024-01-01T00:00:00", f"token{pid}")


def write_lock(path: Path, holder: LockHolder) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(asdict(holder)))


def dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


# -- the lock file --------------------------------------------------------------------------------


def test_a_lock_names_its_holder_and_is_released(tmp_path):
    path = tmp_path / "seq" / "lock.json"
    with acquire(path) as lock:
        held = json.loads(path.read_text())
        assert held["pid"] == lock.holder.pid and held["host"] == platform.node()
        with pytest.raises(LockedError, match=rf"{path}: held by pid {held['pid']} on .* \(wait for it to finish\)"):
            acquire(path)
    assert not path.exists()
    acquire(path).release()
    assert not list(tmp_path.rglob("*.tmp"))


def test_a_lock_of_a_live_process_stays(tmp_path, sleeper):
    path = tmp_path / "lock.json"
    write_lock(path, holder_of(sleeper.pid))
    with pytest.raises(LockedError, match=rf"held by pid {sleeper.pid} on {platform.node()}"):
        acquire(path)


def test_a_lock_of_a_dead_process_on_this_host_is_taken_over(tmp_path, caplog):
    path = tmp_path / "lock.json"
    write_lock(path, holder_of(dead_pid()))
    with caplog.at_level(logging.WARNING, logger="vis_annotate"):
        lock = acquire(path)
    assert "taking the lock over, its holder" in caplog.text and "is gone" in caplog.text
    assert json.loads(path.read_text())["token"] == lock.holder.token


def test_two_processes_taking_over_one_stale_lock_leave_one_holder(tmp_path, monkeypatch):
    # B finds the stale lock and checks it twice (is its holder gone; is it still that lock while
    # B removes it); between the two, A takes it over. B must not remove A's fresh lock and take it
    # too (both would write the sequence).
    import vis_annotate.run.lock as lock_module

    path = tmp_path / "lock.json"
    stale = replace(LockHolder.this_process(), pid=dead_pid(), started=None)
    path.write_text(json.dumps(asdict(stale)))
    real_read, held, seen = lock_module._read, {}, []

    def read(p):
        found = real_read(p)
        seen.append(found)
        if seen.count(stale) == 2:  # B's second look: A comes in now
            monkeypatch.setattr(lock_module, "_read", real_read)
            held["A"] = acquire(path)
        return found

    monkeypatch.setattr(lock_module, "_read", read)
    with pytest.raises(LockedError, match="wait for it to finish"):
        acquire(path)  # B
    assert real_read(path) == held["A"].holder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lock.json"]  # nothing left beside it


def test_a_reused_pid_or_a_zombie_is_not_the_holder(tmp_path, sleeper):
    path = tmp_path / "lock.json"
    write_lock(path, replace(holder_of(sleeper.pid), started="1"))  # the pid, started at another time
    acquire(path).release()
    zombie = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        write_lock(path, holder_of(zombie.pid))
        while _process_start(zombie.pid) is not None:  # until it exited, not reaped yet
            time.sleep(0.01)
        acquire(path).release()
    finally:
        zombie.wait()


def test_a_lock_of_another_host_is_named_not_taken(tmp_path):
    path = tmp_path / "lock.json"
    write_lock(path, holder_of(dead_pid(), host="node-17"))
    with pytest.raises(LockedError, match=r"held by pid \d+ on node-17 .* \(delete the file if that run is gone\)"):
        acquire(path)
    path.write_text("{garbled")
    with pytest.raises(LockedError, match=r"a lock file that names no holder \(delete it if no vis-annotate run"):
        acquire(path)


def test_a_lock_of_another_pid_namespace_is_named_and_one_of_before_a_reboot_taken(tmp_path, sleeper):
    from vis_annotate.run.lock import _boot_and_namespace

    boot, namespace = _boot_and_namespace()
    if boot is None or namespace is None:
        pytest.skip("no boot id or pid namespace in /proc here")
    path = tmp_path / "lock.json"
    here = replace(holder_of(sleeper.pid), boot=boot, pid_namespace=namespace)
    # A container sharing the host name has pids of its own: its holder's pid says nothing here.
    write_lock(path, replace(here, pid_namespace=namespace + 1))
    with pytest.raises(LockedError, match="delete the file if that run is gone"):
        acquire(path)
    write_lock(path, here)
    with pytest.raises(LockedError, match="wait for it to finish"):
        acquire(path)
    write_lock(path, replace(here, boot="a boot of before"))  # a live pid now, not the holder's process
    assert acquire(path).holder.boot == boot


def test_a_kubernetes_pods_replacement_takes_over_its_predecessors_lock(tmp_path, sleeper, monkeypatch):
    """An Indexed Job's pod restarted on its node keeps the host name and boot id, in a new pid namespace."""
    from vis_annotate.run.lock import _boot_and_namespace

    boot, namespace = _boot_and_namespace()
    if boot is None or namespace is None:
        pytest.skip("no boot id or pid namespace in /proc here")
    path = tmp_path / "lock.json"
    before = replace(holder_of(sleeper.pid), boot=boot, pid_namespace=namespace + 1, job_index="3")
    for index in (None, "4"):  # not a pod of the job, or another index's pod: cannot tell
        if index is None:
            monkeypatch.delenv("JOB_COMPLETION_INDEX", raising=False)
        else:
            monkeypatch.setenv("JOB_COMPLETION_INDEX", index)
        write_lock(path, before)
        with pytest.raises(LockedError, match="delete the file if that run is gone"):
            acquire(path)
    monkeypatch.setenv("JOB_COMPLETION_INDEX", "3")
    assert acquire(path).holder.job_index == "3"


def test_releasing_never_removes_another_holders_lock(tmp_path, sleeper):
    path = tmp_path / "lock.json"
    lock = acquire(path)
    write_lock(path, holder_of(sleeper.pid))  # say an operator removed ours and another run took it
    lock.release()
    assert json.loads(path.read_text())["pid"] == sleeper.pid


def test_wait_for_gives_up_naming_the_holder(tmp_path, sleeper):
    path = tmp_path / "lock.json"
    write_lock(path, holder_of(sleeper.pid))
    with pytest.raises(LockedError, match=f"held by pid {sleeper.pid}"):
        wait_for(path, timeout=0.3, poll=0.1)


def test_without_hard_links_the_lock_is_created_exclusively(tmp_path, monkeypatch):
    import errno
    import os

    def no_links(src, dst):
        raise OSError(errno.EPERM, "Operation not permitted")  # FAT, some network shares

    monkeypatch.setattr(os, "link", no_links)
    path = tmp_path / "lock.json"
    lock = acquire(path)
    with pytest.raises(LockedError):
        acquire(path)
    lock.release()
    assert not path.exists() and not list(tmp_path.iterdir())


# -- runs sharing an output folder ----------------------------------------------------------------


SYNTH = dict(preset="clean", sequences=3, frames=5, height=48, width=128, seed=2)  # conftest.synth


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_sequence_another_run_is_writing_is_left_to_it(synth, tmp_path, sleeper, jobs, caplog):
    out = tmp_path / "out"
    lock = out / STATE / "seq0001" / SEQUENCE_LOCK
    write_lock(lock, holder_of(sleeper.pid))
    with caplog.at_level(logging.WARNING, logger="vis_annotate"):
        summary = run(config(synth, out, tau=0.6), jobs=jobs, progress=False)
    assert summary.busy == ["seq0001"] and summary.done == ["seq0000", "seq0002"] and not summary.merged
    assert f"seq0001: left to the run that is writing it: {lock}: held by pid {sleeper.pid}" in caplog.text
    assert not (out / "image" / "seq0001").exists() and not (out / "youtube_vis.json").exists()
    assert lock.is_file() and not (out / STATE / "seq0000" / SEQUENCE_LOCK).exists()
    # The holder's run ends (here: it is killed and its lock is stale): the next run finishes.
    sleeper.kill()
    sleeper.wait()
    again = run(config(synth, out, tau=0.6), progress=False)
    assert again.done == ["seq0001"] and again.merged and not lock.exists()


def test_the_cli_names_the_busy_sequences_and_fails(synth, tmp_path, sleeper):
    out = tmp_path / "out"
    write_lock(out / STATE / "seq0000" / SEQUENCE_LOCK, holder_of(sleeper.pid))
    result = CliRunner().invoke(main, synth_run_args(synth, out))
    assert result.exit_code == 1
    assert "2 annotated, 0 already done, 0 failed, 1 left to another run writing them" in result.output
    assert f"busy: seq0000 (see {out / STATE / 'seq0000' / SEQUENCE_LOCK})" in result.output


def test_a_sequence_done_by_another_run_meanwhile_is_not_redone(synth, tmp_path, monkeypatch):
    out = tmp_path / "out"
    cfg = config(synth, out)
    planned_before = build_plan(cfg)
    assert run(cfg, progress=False).merged  # the other run, which finished first
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.parent.name != STATE}
    monkeypatch.setattr(runner, "build_plan", lambda *a, **kw: planned_before)
    summary = run(cfg, progress=False)
    assert summary.done == [] and summary.skipped == ["seq0000", "seq0001", "seq0002"] and summary.merged
    for path, stamp in stamps.items():
        if path.name not in ("manifest.json", "youtube_vis.json", "coco_instances.json", "train.txt", "val.txt"):
            assert path.stat().st_mtime_ns == stamp, path


def test_two_runs_with_other_options_leave_each_sequence_consistent(synth, tmp_path, sleeper):
    """The second run (--tau 0.6) meets seq0000 locked: whatever it did is done with its options."""
    out = tmp_path / "out"
    assert run(config(synth, out), progress=False).merged
    write_lock(out / STATE / "seq0000" / SEQUENCE_LOCK, holder_of(sleeper.pid))
    second = run(config(synth, out, tau=0.6), progress=False)
    assert second.busy == ["seq0000"] and sorted(second.done) == ["seq0001", "seq0002"]
    plan = build_plan(config(synth, out, tau=0.6))
    assert plan.states()["done"] == ["seq0001", "seq0002"]
    # seq0000 is still done as the first run left it, and the dataset files, which listed the
    # sequences the second run rewrote, are gone until every sequence is done with one configuration.
    assert build_plan(config(synth, out)).states()["done"] == ["seq0000"]
    assert not (out / "manifest.json").exists() and not (out / "train.txt").exists()


def test_a_copied_output_keeps_no_lock(synth, tmp_path):
    out = tmp_path / "out"
    run(config(synth, out), progress=False)
    assert not list(out.rglob(SEQUENCE_LOCK)) and not list(out.rglob("merge-lock.json"))
    shutil.rmtree(out / STATE / "seq0000")
    assert run(config(synth, out), progress=False).done == ["seq0000"]
