"""Lock files: one process at a time writes a sequence (or the dataset-wide files), wherever it runs.

A lock is a small JSON file (``OUT/.state/<seq>/lock.json``, ``OUT/.state/merge-lock.json``) that
names its holder: host, pid, the process's start time, the host's boot id, the process's pid
namespace and when it took the lock. It is created atomically, as a hard link to a file already
written (a complete file or none, on NFS too; where the file system has no hard links, with
``O_EXCL``), and removed by its holder.

A process that finds a lock taken:

- takes it over when the holder ran on this host and its process is gone (a run killed with
  SIGKILL, a crashed machine rebooted): :func:`acquire` logs it;
- otherwise raises :class:`LockedError`, which names the holder. A holder on another host, or in
  another pid namespace of this one (a container that shares the host name), cannot be checked
  from here: if that run is gone, deleting the file releases the lock.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import platform
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

from vis_annotate.writers.atomic import output_errors

__all__ = ["Lock", "LockHolder", "LockedError", "acquire", "clear_stale", "wait_for"]

log = logging.getLogger(__name__)


class LockedError(BlockingIOError):
    """The lock is held by a process that may be alive: ``"<lock file>: <holder> (<what to do>)"``."""


def _process_start(pid: int) -> str | None:
    """When process ``pid`` started (clock ticks since boot, from ``/proc``), None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2 :].split()  # after "pid (command) ": state is field 3
    return None if fields[0] == "Z" else fields[19]  # a zombie has exited: no start to match


def _boot_and_namespace() -> tuple[str | None, int | None]:
    """This host's boot id and this process's pid namespace (``/proc``), None where unknown."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        boot = None
    try:
        namespace = os.stat("/proc/self/ns/pid").st_ino
    except OSError:
        namespace = None
    return boot, namespace


@dataclass(frozen=True)
class LockHolder:
    """Who holds a lock.

    Attributes:
        host: the holder's host name.
        pid: its process id.
        started: the process's start time (:func:`_process_start`), None where unknown.
        since: when it took the lock (local time, ISO 8601).
        token: random, tells two takings of one lock apart.
        boot: the host's boot id, None where unknown (and in locks of older versions).
        pid_namespace: the process's pid namespace (containers sharing a host name have their
            own), None where unknown.
        job_index: the ``JOB_COMPLETION_INDEX`` of a Kubernetes Indexed Job's pod, None elsewhere.
            A pod's replacement keeps its host name, and its boot id on the same node, in a new
            pid namespace: a lock of the same host and index, in another namespace, is its
            predecessor's, which Kubernetes replaces only once it has ended (the job's
            ``podReplacementPolicy: Failed``, docs/jobs/annotate-indexed-job.yaml).
    """

    host: str
    pid: int
    started: str | None
    since: str
    token: str
    boot: str | None = None
    pid_namespace: int | None = None
    job_index: str | None = None

    @classmethod
    def this_process(cls) -> LockHolder:
        pid = os.getpid()
        since = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        boot, namespace = _boot_and_namespace()
        index = os.environ.get("JOB_COMPLETION_INDEX")
        return cls(platform.node(), pid, _process_start(pid), since, uuid.uuid4().hex, boot, namespace, index)

    def alive(self) -> bool | None:
        """Whether the holder's process still runs; None when that cannot be told from here (it ran
        on another host, or in another pid namespace of this one: a container)."""
        if self.host != platform.node():
            return None
        boot, namespace = _boot_and_namespace()
        if None not in (self.boot, boot) and self.boot != boot:
            return False  # the host was restarted since: no process of before runs
        if None not in (self.pid_namespace, namespace) and self.pid_namespace != namespace:
            index = os.environ.get("JOB_COMPLETION_INDEX")
            if index is not None and self.job_index == index:
                return False  # this pod's predecessor (the class docstring)
            return None  # its pid means another process here
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass  # another user's process: it exists
        # A zombie has no start to match; another start means the pid was reused.
        return self.started is None or _process_start(self.pid) == self.started

    def describe(self) -> str:
        return f"held by pid {self.pid} on {self.host} since {self.since}"


def _read(path: Path) -> LockHolder | None:
    """The holder of the lock at ``path``, None when there is no lock file.

    Raises:
        LockedError: the file does not name a holder (delete it if no run holds it).
    """
    try:
        holder = LockHolder(**json.loads(path.read_text()))
        if not (isinstance(holder.host, str) and isinstance(holder.pid, int) and isinstance(holder.token, str)):
            raise TypeError
        return holder
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError):
        raise LockedError(
            f"{path}: a lock file that names no holder (delete it if no vis-annotate run is writing there)"
        ) from None


def _create(path: Path, holder: LockHolder) -> bool:
    """Create the lock file naming ``holder``; False when it exists."""
    data = json.dumps(asdict(holder)) + "\n"
    tmp = path.with_name(f".{path.name}.{holder.token}.tmp")
    try:  # the temporary file goes whatever happens once it may exist (an interrupt in write_text too)
        tmp.write_text(data)
        os.link(tmp, path)
        return True
    except FileExistsError:
        return False
    except OSError as e:
        if tmp.stat().st_nlink == 2:  # NFS may report a link that it made as failed
            return True
        if e.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP):
            raise
    finally:
        tmp.unlink(missing_ok=True)
    try:  # no hard links on this file system (FAT, some network shares)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        f.write(data)
    return True


class Lock:
    """A lock this process holds (:func:`acquire`); a context manager that releases it."""

    def __init__(self, path: Path, holder: LockHolder) -> None:
        self.path, self.holder = path, holder

    def release(self) -> None:
        """Remove the lock file, if it is still this lock's (never another holder's). A lock that
        cannot be removed (the file system went read-only) is left: it is stale once this process ends."""
        with contextlib.suppress(LockedError, OSError):
            current = _read(self.path)
            if current is not None and current.token == self.holder.token:
                self.path.unlink(missing_ok=True)

    def __enter__(self) -> Lock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def acquire(path: str | Path) -> Lock:
    """Take the lock at ``path`` (its folder is created), taking over a stale one (module docstring).

    Raises:
        LockedError: another process holds it, or may.
        OutputError: the folder cannot be written.
    """
    path = Path(path)
    mine = LockHolder.this_process()
    with output_errors(path.parent):
        path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):  # another process may take or release it between two steps
            if _create(path, mine):
                return Lock(path, mine)
            holder = _read(path)
            if holder is None:
                continue
            alive = holder.alive()
            if alive is not False:
                what = "wait for it to finish" if alive else "delete the file if that run is gone"
                raise LockedError(f"{path}: {holder.describe()} ({what})")
            if _remove_stale(path, holder):
                log.warning("%s: taking the lock over, its holder (pid %d on this host) is gone", path, holder.pid)
    raise LockedError(f"{path}: taken and released by other processes while this one tried (run again)")


def _remove_stale(path: Path, holder: LockHolder) -> bool:
    """Remove the lock of a holder that is gone, unless another process took it over meanwhile.

    Two processes may find the same stale lock: a check and then an unlink would let the second
    remove the lock the first had just taken. Only one process can move a file away, so the lock is
    renamed to a name of this process's own first and checked there; a live lock moved by mistake
    (taken over between the caller's check and the rename) is put back.
    """
    moved = path.with_name(f".{path.name}.{uuid.uuid4().hex}.stale")
    try:
        os.rename(path, moved)
    except FileNotFoundError:
        return False  # another process moved it first
    try:
        if _read(moved) == holder:
            return True
        try:
            os.link(moved, path)
        except FileExistsError:
            pass  # a lock is there again: the moved one's holder has lost it, which cannot be undone
        except OSError:  # no hard links on this file system: put it back by name
            os.replace(moved, path)
        return False
    finally:
        moved.unlink(missing_ok=True)


def clear_stale(path: str | Path) -> bool:
    """Remove the lock at ``path`` if its holder ran on this host and is gone; returns whether no
    lock is left there."""
    path = Path(path)
    try:
        holder = _read(path)
    except LockedError:
        return False
    return holder is None or (holder.alive() is False and _remove_stale(path, holder))


def wait_for(path: str | Path, timeout: float, poll: float = 0.2) -> Lock:
    """:func:`acquire`, trying again for up to ``timeout`` seconds while the lock is held.

    Raises:
        LockedError: still held after ``timeout`` seconds.
        OutputError: the folder cannot be written.
    """
    deadline = time.monotonic() + timeout
    while True:
        try:
            return acquire(path)
        except LockedError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(poll)
