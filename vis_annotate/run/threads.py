"""The thread plumbing of one sequence's annotation: stages that overlap on threads.

OpenCV, numpy's large operations, file I/O and torch release the GIL, so the stages overlap:
frames are read, segmented and their flows computed ahead of the tracker, ``batch_size`` frames
at a time where a model runs (:class:`Lookahead`), files are written behind it
(:class:`BackgroundWriter`), and each stage's seconds are counted on whichever thread it runs
(:class:`StageTimer`).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from vis_annotate.instances import Detections

__all__ = ["StageTimer", "BackgroundWriter", "PairFlows", "Lookahead"]


class StageTimer:
    """Seconds spent per stage; thread-safe, since writes are timed on the writer's thread."""

    def __init__(self) -> None:
        self.seconds: Counter[str] = Counter()
        self._lock = threading.Lock()

    def __call__(self, stage: str, fn: Callable, *args):
        """``fn(*args)``, its time added to ``stage``."""
        t0 = time.perf_counter()
        result = fn(*args)
        with self._lock:
            self.seconds[stage] += time.perf_counter() - t0
        return result


class BackgroundWriter:
    """File writes on a thread, overlapping the next frame's computation (encoding and file I/O
    release the GIL).

    At most ``max_pending`` writes wait, which bounds the memory they hold. The first failure is
    raised by the :meth:`submit` that finds it done or by :meth:`close`, which waits for every
    write and stops the thread either way.
    """

    def __init__(self, timer: StageTimer, max_pending: int = 16) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vis-annotate-write")
        self._pending: deque[Future] = deque()
        self._timer = timer
        self._max_pending = max_pending

    def submit(self, fn: Callable, *args) -> None:
        """Queue ``fn(*args)``; waits while ``max_pending`` writes are queued."""
        self._pending.append(self._pool.submit(self._timer, "write", fn, *args))
        while len(self._pending) > self._max_pending:
            self._pending.popleft().result()

    def close(self) -> None:
        """Wait for every queued write; raise the first failure."""
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)


@dataclass(frozen=True)
class PairFlows:
    """The flows between frames t-1 and t."""

    forward: np.ndarray  # [H, W, 2] t-1 -> t
    backward: np.ndarray  # [H, W, 2] t -> t-1
    computed: bool  # False: read back from the cache


class Lookahead:
    """Frames, their detections and the flows into them, made ahead of the tracker on threads of
    their own, a batch of frames at a time: while the tracker links batch k, batches k+1 and k+2
    are read, segmented and their flows computed (a model on a GPU takes a batch in one pass;
    OpenCV and torch release the GIL, so CPU stages overlap too).

    One thread reads the frames, in order; one segments batches, one computes the flows of
    batches of consecutive pairs (the pair into a batch's first frame included).

    Iterate for ``(rgb, detections, flows)`` per frame, ``flows`` None for frame 0; close to stop
    the threads.

    Args:
        frames: number of frames.
        batch: frames per batch.
        read: frame ``t`` -> ``[H, W, 3]`` uint8 (checks its size).
        segment: ``(frame indices, their frames)`` -> their detections.
        pairs: ``(t of each pair, frames t - 1, frames t)`` -> the flows between them.
    """

    _AHEAD = 2  # batches made ahead of the one the tracker links

    def __init__(
        self,
        frames: int,
        batch: int,
        read: Callable[[int], np.ndarray],
        segment: Callable[[list[int], list[np.ndarray]], list[Detections]],
        pairs: Callable[[list[int], list[np.ndarray], list[np.ndarray]], list[PairFlows]],
    ) -> None:
        self._frames, self._batch = frames, batch
        self._read, self._segment, self._pairs = read, segment, pairs
        self._reader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vis-annotate-read")
        self._segmenter = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vis-annotate-segment")
        self._flows = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vis-annotate-flow")
        self._last: Future | None = None  # the read of the last frame submitted

    def __iter__(self) -> Iterator[tuple[np.ndarray, Detections, PairFlows | None]]:
        starts = range(0, self._frames, self._batch)
        batches = [list(range(s, min(s + self._batch, self._frames))) for s in starts]
        ahead = deque(self._submit(b) for b in batches[: self._AHEAD])
        for k, ts in enumerate(batches):
            if k + self._AHEAD < len(batches):
                ahead.append(self._submit(batches[k + self._AHEAD]))
            reads, detections, flows = ahead.popleft()
            rgbs = [r.result() for r in reads]  # a read error first: it is the cause of the others
            yield from zip(rgbs, detections.result(), [None] * (ts[0] == 0) + flows.result())

    def _submit(self, ts: list[int]) -> tuple[list[Future], Future, Future]:
        reads = [self._reader.submit(self._read, t) for t in ts]
        detections = self._segmenter.submit(lambda: self._segment(ts, [r.result() for r in reads]))
        frames = [self._last, *reads] if self._last is not None else reads
        firsts, seconds = frames[:-1], frames[1:]
        paired = ts[-len(seconds) :] if seconds else []
        flows = self._flows.submit(
            lambda: self._pairs(paired, [r.result() for r in firsts], [r.result() for r in seconds])
        )
        self._last = reads[-1]
        return reads, detections, flows

    def close(self) -> None:
        for pool in (self._reader, self._segmenter, self._flows):
            pool.shutdown(wait=True, cancel_futures=True)
