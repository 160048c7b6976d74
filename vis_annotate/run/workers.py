"""Worker processes of a run with ``--jobs N``: they stop when the main process dies.

joblib's workers are children of the main process. A main process killed outright (SIGKILL, the
OOM killer) cannot tell them to stop, and a worker busy with a sequence would finish it, and the
sequences queued behind it, writing into an output that nobody is running any more. So each
worker watches its parent (:func:`watch_parent`): once it is gone, the worker's sequence is
interrupted as by Ctrl-C (its writes finish or are removed, its lock is released) and the worker
exits.
"""

from __future__ import annotations

import _thread
import logging
import os
import signal
import threading
import time

__all__ = ["parent_is_gone", "watch_parent"]

log = logging.getLogger(__name__)

_watched: int | None = None


def parent_is_gone(parent: int) -> bool:
    """Whether this process's parent is no longer ``parent`` (it died: the process was adopted)."""
    return os.getppid() != parent


def watch_parent(parent: int, *, poll: float = 0.5, grace: float = 30.0) -> None:
    """Watch, on a thread started once per process, that ``parent`` is still this process's parent.

    Once it is not, ``KeyboardInterrupt`` is raised in the main thread, and the process exits
    ``grace`` seconds later if it has not by then (a stage stuck in C code).

    Args:
        parent: the main process's pid (``os.getpid()`` there).
        poll: seconds between two checks.
        grace: seconds the interrupted work has to clean up.
    """
    global _watched
    if _watched == parent:
        return
    _watched = parent
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # A run started in the background (`nohup ... &`, a batch script) passes SIGINT on ignored,
        # and interrupt_main() does nothing for an ignored signal: the worker would not stop.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    threading.Thread(target=_watch, args=(parent, poll, grace), name="vis-annotate-parent", daemon=True).start()


def _watch(parent: int, poll: float, grace: float) -> None:
    while not parent_is_gone(parent):
        time.sleep(poll)
    log.warning("worker %d: the main process %d is gone, stopping", os.getpid(), parent)
    _thread.interrupt_main()
    time.sleep(grace)
    os._exit(1)
