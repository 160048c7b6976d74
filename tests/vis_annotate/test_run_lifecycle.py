"""A run stopped from outside: killed outright, terminated by a scheduler, interrupted with Ctrl-C.

Each test starts ``vis-annotate run`` as a process whose file writes are slowed down (a
``sitecustomize`` on its PYTHONPATH, which its worker processes inherit), stops it while it
writes, and checks that no process of it keeps writing, no lock or temporary file is left, and
the next run finishes.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vis_annotate.config import resolve_config
from vis_annotate.run.plan import STATE, build_plan
from vis_annotate.run.runner import run

SLOW_WRITES = """
import os, time
_replace = os.replace
def _slow_replace(src, dst):
    time.sleep(0.05)
    _replace(src, dst)
os.replace = _slow_replace
"""


#: A worker that dies on one sequence, as one would in a decoder's segfault or at the OOM killer.
CRASH_ON = """
import os
if os.environ.get("CRASH_ON"):
    import vis_annotate.run.runner as runner
    _annotate = runner.annotate_sequence
    def _crash(cfg, planned, **kw):
        if planned.name == os.environ["CRASH_ON"]:
            os._exit(3)
        return _annotate(cfg, planned, **kw)
    runner.annotate_sequence = _crash
"""

SYNTH = dict(preset="clean", sequences=4, frames=8, height=48, width=128, seed=8)  # conftest.synth


@pytest.fixture(scope="module")
def synth(synth: Path) -> Path:
    root = synth
    (root / "slow").mkdir()
    (root / "slow" / "sitecustomize.py").write_text(SLOW_WRITES)
    (root / "crash").mkdir()
    (root / "crash" / "sitecustomize.py").write_text(CRASH_ON)
    return root


def start(synth: Path, out: Path, *options: str, sigint=signal.SIG_DFL, hook: str = "slow", **env) -> subprocess.Popen:
    env = os.environ | env | {"PYTHONPATH": os.pathsep.join([str(synth / hook), *sys.path])}
    args = [sys.executable, "-m", "vis_annotate.cli", "run", "--input", str(synth / "input"), "--output", str(out)]
    args += ["--detections", str(synth / "detections.json"), *options]
    # SIGINT as at a terminal (SIG_DFL) even when the tests run in the background, which ignores
    # it, or ignored (SIG_IGN) as in a run started with `nohup ... &`.
    set_sigint = functools.partial(signal.signal, signal.SIGINT, sigint)
    return subprocess.Popen(
        args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=set_sigint
    )


def wait_until(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid``."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def snapshot(out: Path) -> dict[str, int]:
    return {p.relative_to(out).as_posix(): p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}


def assert_left_clean_and_resumable(synth: Path, out: Path) -> None:
    """No lock is left; the next run finishes, and removes the temporary files of killed writers."""
    assert not list(out.rglob("lock.json"))
    cfg = resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"))
    assert build_plan(cfg).states()["pending"], "the run was stopped before it finished"
    summary = run(cfg, progress=False)
    assert summary.failed == [] and summary.merged
    assert not list(out.rglob("*.tmp"))


def first_frame_written(out: Path):
    return lambda: any((out / "image").glob("*/*.jpg"))


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc (Linux)")
@pytest.mark.parametrize("sigint", [signal.SIG_DFL, signal.SIG_IGN], ids=["terminal", "background"])
def test_workers_stop_when_the_main_process_is_killed(synth, tmp_path, sigint):
    out = tmp_path / "out"
    main = start(synth, out, "--jobs", "2", sigint=sigint)
    try:
        wait_until(first_frame_written(out), 120, "the workers to write")
        workers = children(main.pid)
        assert workers, "no worker process"
        main.kill()  # SIGKILL: the main process cannot tell anyone
        main.wait()
        # Interrupted at once, or gone by the watcher's hard exit 30 s on (a worker caught idle
        # between two tasks, whose pool swallows the interrupt).
        wait_until(lambda: not any(running(pid) for pid in workers), 40, f"workers {workers} to stop")
    finally:
        main.kill()
        main.wait()
    before = snapshot(out)
    time.sleep(0.5)
    assert snapshot(out) == before, "a process of the killed run still writes"
    assert_left_clean_and_resumable(synth, out)


@pytest.mark.parametrize(
    "stop, jobs",
    [(signal.SIGTERM, "1"), (signal.SIGINT, "1"), (signal.SIGTERM, "2")],
    ids=["sigterm", "ctrl-c", "sigterm-jobs-2"],
)
def test_a_terminated_or_interrupted_run_releases_its_locks(synth, tmp_path, stop, jobs):
    out = tmp_path / "out"
    process = start(synth, out, "--jobs", jobs)
    try:
        wait_until(first_frame_written(out), 120, "the run to write")
        process.send_signal(stop)
        output, _ = process.communicate(timeout=60)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 1 and "Aborted!" in output, output
    wait_until(lambda: not children(process.pid), 20, "its workers to stop")
    assert_left_clean_and_resumable(synth, out)
    assert not (out / STATE / "seq0000" / "failed.json").exists()


def test_a_worker_that_dies_is_named_and_recorded_in_its_sequences_failed_json(synth, tmp_path):
    out = tmp_path / "out"
    process = start(synth, out, "--jobs", "2", hook="crash", CRASH_ON="seq0001")
    try:
        output, _ = process.communicate(timeout=120)
    finally:
        process.kill()
        process.wait()
    assert process.returncode != 0
    assert "a worker process ended abruptly" in output and "seq0001" in output, output
    failed = json.loads((out / STATE / "seq0001" / "failed.json").read_text())
    assert failed["error"].startswith("WorkerCrash: the worker process annotating it")
    wait_until(lambda: not children(process.pid), 20, "its workers to stop")
    assert not list(out.rglob("lock.json"))
    cfg = resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"))
    summary = run(cfg, progress=False)  # the next run, without the crash, retries it
    assert summary.failed == [] and summary.merged and "seq0001" in summary.done
    assert not (out / STATE / "seq0001" / "failed.json").exists()
