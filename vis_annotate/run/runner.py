"""The staged batch job: source -> segment -> flow -> occlusion -> track -> write, per sequence.

Sequences are the unit of work. A run records its configuration (``OUT/.state/run.json``), builds
its plan once (:mod:`vis_annotate.run.plan`: the sequences, their input digests, which are done),
checks the stages load (:func:`vis_annotate.run.stages.check_setup`), annotates each pending sequence
(:func:`vis_annotate.run.sequence.annotate_sequence`) and merges. A sequence done with the same
configuration from the same inputs is skipped (resume); flows are cached by the digest of the flow
settings, so changing ``--tau`` re-runs only linking and writing. A failing sequence writes
``failed.json`` (with the traceback) and the job goes on to the next one; an output that cannot be
written (no space left, read-only) stops the run with one :class:`OutputError`, the sequence
being written left pending.

A sequence is written under its lock (``OUT/.state/<seq>/lock.json``, :mod:`vis_annotate.run.lock`):
a second run that finds a sequence locked leaves it to the run that holds it (``busy`` in the
summary), and one that finds it done by then skips it. So shards and even overlapping runs
write each sequence one at a time, and a sequence's ``done.json`` always describes its files.
SIGTERM stops a run as Ctrl-C does, releasing its locks; worker processes stop when the main
process dies (:mod:`vis_annotate.run.workers`).

``--shard K/N`` takes shard K's share of the input (0-based, as SLURM array and Kubernetes
Indexed Jobs number their tasks; :func:`parse_shard` reads either from the environment): the
sequences go to shards by frame count, the same on every machine (:mod:`vis_annotate.run.shards`);
``--jobs J`` runs sequences in parallel
processes. The dataset-wide files (``youtube_vis.json``, ``train.txt``/``val.txt``,
``manifest.json``) are removed before a sequence they list is rewritten and written by
:func:`~vis_annotate.run.merge.merge`, which a run calls itself once every sequence of the input is
done, whichever shard finishes last.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
import traceback
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from vis_annotate.config import RunConfig
from vis_annotate.fix.apply import recover as recover_fixes
from vis_annotate.fix.record import refuse_to_undo
from vis_annotate.run.lock import Lock, LockedError, acquire, clear_stale
from vis_annotate.run.merge import empty_sequences, merge, retract
from vis_annotate.run.plan import (
    RUN_RECORD,
    SEQUENCE_LOCK,
    STATE,
    PlannedSequence,
    build_plan,
    run_record,
    sequence_done,
    sequence_folders,
    state_dir,
)
from vis_annotate.run.sequence import annotate_sequence, annotate_sequences
from vis_annotate.run.stages import check_setup, describe, opencv_single_threaded, single_threaded
from vis_annotate.run.workers import parent_is_gone, watch_parent
from vis_annotate.writers.atomic import OutputError, write_json

__all__ = ["STATE", "RunSummary", "parse_shard", "run", "merge"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunSummary:
    """What a run did: sequence names by outcome, and whether the dataset files were merged.

    ``skipped``: done already; ``busy``: left to another run that is writing them; ``empty``:
    done, but without any track.
    """

    done: list[str]
    skipped: list[str]
    failed: list[str]
    merged: bool
    busy: list[str] = field(default_factory=list)
    #: Sequences annotated by this run without a single track (``manifest.json``'s ``warnings``).
    empty: list[str] = field(default_factory=list)


def parse_shard(text: str | None, count: int | str | None = None) -> tuple[int, int]:
    """This machine's shard ``(K, N)``, 0 <= K < N, from the first of:

    - ``text``, ``"K/N"`` (``--shard``);
    - a SLURM job array (``--array=A-B``, step 1): K = SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN,
      N = SLURM_ARRAY_TASK_COUNT;
    - a Kubernetes Indexed Job: K = JOB_COMPLETION_INDEX, N = ``count`` (``--shard-count``), else
      the environment's VIS_ANNOTATE_SHARD_COUNT (Kubernetes does not tell a pod the job's
      ``completions``: the job file sets both to the same number);
    - else (0, 1).

    Raises:
        ValueError: a malformed value (names the option or variable it came from), or ``count``
            given where it is not used.
    """
    env = os.environ
    if count is not None and (text is not None or "JOB_COMPLETION_INDEX" not in env):
        raise ValueError(
            "--shard-count is the number of shards of a Kubernetes Indexed Job: it needs JOB_COMPLETION_INDEX "
            "set and no --shard (pass --shard K/N alone elsewhere)"
        )
    source = "--shard"
    if text is None and "SLURM_ARRAY_TASK_ID" in env and "SLURM_ARRAY_TASK_COUNT" in env:
        if env.get("SLURM_ARRAY_TASK_STEP", "1") != "1":
            raise ValueError("a SLURM job array with a step other than 1: pass --shard K/N explicitly")
        try:
            k = int(env["SLURM_ARRAY_TASK_ID"]) - int(env.get("SLURM_ARRAY_TASK_MIN", "0"))
        except ValueError:
            raise ValueError(
                f"SLURM_ARRAY_TASK_ID={env['SLURM_ARRAY_TASK_ID']!r} and SLURM_ARRAY_TASK_MIN="
                f"{env.get('SLURM_ARRAY_TASK_MIN', '0')!r} must be integers (or pass --shard K/N)"
            ) from None
        text, source = f"{k}/{env['SLURM_ARRAY_TASK_COUNT']}", "the SLURM job array"
    elif text is None and "JOB_COMPLETION_INDEX" in env:
        count = count if count is not None else env.get("VIS_ANNOTATE_SHARD_COUNT")
        if count is None:
            raise ValueError(
                f"JOB_COMPLETION_INDEX={env['JOB_COMPLETION_INDEX']} (a Kubernetes Indexed Job) but no number "
                "of shards: pass --shard-count N or set VIS_ANNOTATE_SHARD_COUNT to the job's completions"
            )
        text = f"{env['JOB_COMPLETION_INDEX']}/{count}"
        source = "JOB_COMPLETION_INDEX / --shard-count (or VIS_ANNOTATE_SHARD_COUNT)"
    elif text is None:
        return 0, 1
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"{source}: K/N must be integers, got {text!r}") from None
    if not (n >= 1 and 0 <= k < n):
        raise ValueError(f"{source}: K/N needs 0 <= K < N, got {text!r}")
    return k, n


def run(
    cfg: RunConfig,
    *,
    shard: tuple[int, int] = (0, 1),
    jobs: int = 1,
    force: bool = False,
    fail_fast: bool = False,
    progress: bool = True,
    discard_edits: bool = False,
) -> RunSummary:
    """Annotate every sequence of this shard that is not done yet, then merge if all are done.

    A sequence corrected by ``vis-annotate fix`` and done with this configuration is kept; one the
    run would annotate again (``force``, other options, changed frames) is refused unless
    ``discard_edits`` (:mod:`vis_annotate.fix.record`). A fix a kill interrupted after its commit
    point is completed first.

    Raises:
        EditsWouldBeLost: the run would drop the corrections of fixed sequences (names them).
        ValueError, FileNotFoundError: the input cannot be listed or a stage cannot be set up
            (nothing is annotated then); with ``fail_fast``, the first sequence's error.
        OutputError: the output cannot be written (no space left, read-only): the run stops.
    """
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    recover_fixes(cfg.output)
    plan = build_plan(cfg, shard, force=force)
    refuse_to_undo(cfg.output, [p.name for p in plan.todo], discard_edits)
    stages = None
    if plan.todo:  # before the run is recorded: a run refused here leaves the output as it was
        check_setup(cfg, plan.todo)
        stages = describe(cfg)  # here, once: the workers record it without hashing the weights again
    record = run_record(cfg, shard, jobs)
    write_json(Path(cfg.output) / STATE / RUN_RECORD, record, indent=2)
    write_json(Path(cfg.output) / STATE / f"run-{shard[0]}-of-{shard[1]}.json", record, indent=2)
    if plan.skipped:
        log.info("%d sequence(s) already done with this configuration: skipped", len(plan.skipped))
    if plan.todo:
        retract(cfg.output, [p.name for p in plan.todo])

    outcomes: dict[str, list[str]] = {"done": [], "failed": [], "skipped": [], "busy": []}
    with _terminate_as_interrupt():
        if jobs > 1 and len(plan.todo) > 1:
            _annotate_in_workers(cfg, plan.todo, jobs, fail_fast, force, progress, outcomes, stages)
        else:
            _annotate_here(cfg, plan.todo, fail_fast, force, progress, outcomes, stages)

    merged = merge(plan)
    skipped = [p.name for p in plan.skipped] + outcomes["skipped"]
    empty = empty_sequences(cfg.output, outcomes["done"])
    for name in empty:
        log.warning("%s: no tracks (the segmenter found nothing to keep in any frame)", name)
    return RunSummary(outcomes["done"], skipped, outcomes["failed"], merged, outcomes["busy"], empty)


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (a scheduler cancelling the job) raises KeyboardInterrupt while the block runs, so a
    run stops as after Ctrl-C: the writes under way finish or are removed, the locks released."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    before = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def _progress(items: Iterable, total: int, enabled: bool) -> Iterable:
    from vis_annotate.progress import progress

    return progress(items, "sequences", "sequence", total=total, enabled=enabled, start_line=True)


def _claim(cfg: RunConfig, planned: PlannedSequence, force: bool) -> Lock | None:
    """The sequence's lock, its temporary files of a killed writer removed; None when another run
    finished it since the plan was made.

    Raises:
        LockedError: another run is writing the sequence (names it).
    """
    lock = acquire(state_dir(cfg.output, planned.name) / SEQUENCE_LOCK)
    try:
        if force or not sequence_done(cfg, planned):
            _remove_leftovers(cfg.output, planned.name)
            return lock
    except BaseException:
        lock.release()
        raise
    lock.release()
    return None


def _remove_leftovers(output: str, name: str) -> None:
    """Remove the temporary files a killed writer of the sequence left: its lock is held, nobody
    else writes them now (but processes trying to take the lock write theirs beside it)."""
    leftovers = [path for folder in sequence_folders(output, name) for path in folder.glob(".*.tmp")]
    leftovers += [path for path in (Path(output) / "mots").glob(".*.tmp") if path.name.startswith(f".{name}.txt.")]
    for path in leftovers:
        if not path.name.startswith(f".{SEQUENCE_LOCK}."):
            path.unlink(missing_ok=True)


def _busy(name: str, error: LockedError) -> None:
    log.warning("%s: left to the run that is writing it: %s", name, error)


def _annotate_here(
    cfg: RunConfig,
    todo: list[PlannedSequence],
    fail_fast: bool,
    force: bool,
    progress: bool,
    outcomes: dict[str, list[str]],
    stages: dict | None,
) -> None:
    """Annotate ``todo`` in this process, each under its lock; names go to ``outcomes``."""
    held: dict[str, Lock] = {}

    def release(planned: PlannedSequence) -> None:
        # A finished sequence's lock goes with its done.json, not once the next one is linked: a
        # kill in between left it to block any later run from another host.
        if (lock := held.pop(planned.name, None)) is not None:
            lock.release()

    def claimed() -> Iterator[PlannedSequence]:
        for planned in todo:
            try:
                lock = _claim(cfg, planned, force)
            except LockedError as e:
                _busy(planned.name, e)
                outcomes["busy"].append(planned.name)
                continue
            if lock is None:
                outcomes["skipped"].append(planned.name)
                continue
            held[planned.name] = lock
            yield planned

    try:
        with (
            opencv_single_threaded(),
            contextlib.closing(
                annotate_sequences(
                    cfg, claimed(), force=force, stages=stages, progress="auto" if progress else "off",
                    finished=release,
                )  # fmt: skip
            ) as results,
        ):
            for planned, outcome in _progress(results, len(todo), progress):
                try:
                    ok = _record(cfg, planned, outcome, fail_fast)
                finally:
                    if (lock := held.pop(planned.name, None)) is not None:
                        lock.release()
                outcomes["done" if ok else "failed"].append(planned.name)
    finally:
        for lock in list(held.values()):  # interrupted: the sequences under way stay pending
            lock.release()


def _annotate_in_workers(
    cfg: RunConfig,
    todo: list[PlannedSequence],
    jobs: int,
    fail_fast: bool,
    force: bool,
    progress: bool,
    outcomes: dict[str, list[str]],
    stages: dict | None,
) -> None:
    """Annotate ``todo`` in ``jobs`` worker processes; names go to ``outcomes``."""
    from joblib import Parallel, delayed

    results = Parallel(n_jobs=min(jobs, len(todo)), return_as="generator")(
        delayed(_in_worker)(cfg, planned, fail_fast, force, stages, os.getpid(), progress) for planned in todo
    )
    try:
        for planned, (outcome, busy) in _progress(zip(todo, results), len(todo), progress):
            if busy is not None:
                _busy(planned.name, busy)
            outcomes[outcome].append(planned.name)
    except BaseException as e:
        # joblib kills the workers of an aborted run outright: their locks go once they are gone.
        locks = {p.name: state_dir(cfg.output, p.name) / SEQUENCE_LOCK for p in todo}
        locked = {name for name, path in locks.items() if path.is_file()}
        deadline = time.monotonic() + 5.0  # the workers' exit, on a loaded machine
        while not all([clear_stale(path) for path in locks.values()]) and time.monotonic() < deadline:
            time.sleep(0.05)
        freed = sorted(n for n in locked if not locks[n].is_file())
        for name in freed:  # what the killed writers left half written goes too
            with contextlib.suppress(LockedError, OSError), acquire(locks[name]):
                _remove_leftovers(cfg.output, name)
        if _worker_died(e):
            _record_crash(cfg, freed, e)
        raise


def _worker_died(error: BaseException) -> bool:
    """Whether ``error`` is joblib's word that a worker process ended abruptly (a segfault, the
    kernel's OOM killer, a SIGKILL)."""
    from joblib.externals.loky.process_executor import TerminatedWorkerError

    return isinstance(error, TerminatedWorkerError)


def _record_crash(cfg: RunConfig, under_way: list[str], error: BaseException) -> None:
    """Record in each of the sequences a dead worker may have been annotating (those whose locks it
    left: joblib then stops the other workers too) that it failed, and say which: a crash that
    repeats on one input otherwise stops every run without naming it."""
    for name in under_way:
        others = [n for n in under_way if n != name]
        also = f" (or {', '.join(others)}, being annotated at the same time)" if others else ""
        _write_failure(cfg, name, f"WorkerCrash: the worker process annotating it{also} ended abruptly: {error}")
    log.error(
        "a worker process ended abruptly (a crash, or killed: out of memory?) while annotating %s; "
        "recorded in their failed.json, run again to retry them",
        ", ".join(under_way) or "no sequence",
    )


def _in_worker(
    cfg: RunConfig,
    planned: PlannedSequence,
    fail_fast: bool,
    force: bool,
    stages: dict | None,
    parent: int,
    progress: bool = False,
) -> tuple[str, LockedError | None]:
    """One sequence in a worker process (one thread each: the processes share the cores) under
    its lock: its outcome (a key of ``outcomes``) and, when another run holds it, the lock's error.
    The worker stops when ``parent``, the main process, is gone. Its frames' progress is shown in
    plain lines (bars of several processes would overwrite each other)."""
    watch_parent(parent)
    single_threaded(cfg)
    try:
        try:
            lock = _claim(cfg, planned, force)
        except LockedError as e:
            return "busy", e
        if lock is None:
            return "skipped", None
        with lock:
            shown = "lines" if progress else "off"
            return ("done" if _guarded(cfg, planned, fail_fast, force, stages, shown) else "failed"), None
    except KeyboardInterrupt:
        if parent_is_gone(parent):
            os._exit(1)  # cleaned up, and nobody to report to
        raise


def _guarded(
    cfg: RunConfig, planned: PlannedSequence, fail_fast: bool, force: bool, stages: dict | None, progress: str
) -> bool:
    """Annotate one sequence and :func:`_record` the outcome."""
    try:
        outcome: dict | Exception = annotate_sequence(cfg, planned, force=force, stages=stages, progress=progress)
    except Exception as e:
        outcome = e
    return _record(cfg, planned, outcome, fail_fast)


def _write_failure(cfg: RunConfig, name: str, error: str, trace: str = "") -> None:
    """The sequence's ``failed.json``: its error (one line) and the traceback, for status and retries."""
    write_json(state_dir(cfg.output, name) / "failed.json", {"sequence": name, "error": error, "traceback": trace})


def _record(cfg: RunConfig, planned: PlannedSequence, outcome: dict | Exception, fail_fast: bool) -> bool:
    """Whether the sequence succeeded; a failure is recorded in ``failed.json`` (with the
    traceback) and logged, or raised with ``fail_fast``. An :class:`OutputError` is raised: every
    later write would fail as well."""
    state = state_dir(cfg.output, planned.name)
    if not isinstance(outcome, Exception):
        (state / "failed.json").unlink(missing_ok=True)
        return True
    if isinstance(outcome, OutputError):
        raise outcome
    error = f"{type(outcome).__name__}: {outcome}"
    _write_failure(cfg, planned.name, error, "".join(traceback.format_exception(outcome)))
    log.error("sequence %s failed: %s", planned.name, error)
    if fail_fast:
        raise outcome
    return False
