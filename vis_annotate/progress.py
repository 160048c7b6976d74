"""Progress of long loops, one rule for ``vis-annotate`` and ``insta-dm``.

On a terminal a loop draws a tqdm bar; anywhere else (a SLURM log, ``> run.log``, a pipe) it writes
a plain line now and then, ``desc: done/total unit (pct%), rate, ETA [postfix]``, which a log file
keeps readable (a bar there is a line of carriage returns). The first step is always reported (it
tells how long a step takes), then a line every ``interval`` seconds, and a last one when the loop
ends.

The environment may force the choice: ``VIS_PROGRESS=bar|lines|off``, and
``VIS_PROGRESS_SECONDS`` sets the interval of the lines (30 s by default).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from typing import IO, TypeVar

__all__ = ["Progress", "progress", "progress_mode", "format_seconds"]

T = TypeVar("T")

DEFAULT_INTERVAL = 30.0
_MODES = ("bar", "lines", "off")


def progress_mode(enabled: bool = True, stream: IO | None = None) -> str:
    """``"bar"`` when ``stream`` (stderr by default) is a terminal, else ``"lines"``; ``"off"`` when
    not ``enabled``. ``VIS_PROGRESS`` overrides the choice of an enabled display."""
    if not enabled:
        return "off"
    forced = os.environ.get("VIS_PROGRESS", "").strip().lower()
    if forced in _MODES:
        return forced
    stream = stream if stream is not None else sys.stderr
    try:
        return "bar" if stream.isatty() else "lines"
    except (AttributeError, ValueError):  # a closed or fake stream
        return "lines"


def _interval() -> float:
    try:
        return max(0.0, float(os.environ.get("VIS_PROGRESS_SECONDS", DEFAULT_INTERVAL)))
    except ValueError:
        return DEFAULT_INTERVAL


def format_seconds(seconds: float) -> str:
    """``3725`` -> ``"1:02:05"``, ``65`` -> ``"1:05"``."""
    seconds = int(round(max(0.0, seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _rate(done: float, elapsed: float, unit: str) -> str:
    if done <= 0 or elapsed <= 0:
        return ""
    per_second = done / elapsed
    if per_second >= 1:
        return f"{per_second:.2f} {unit}/s"
    return f"{elapsed / done:.1f} s/{unit}"


class Progress:
    """A counter shown as a bar or as periodic lines (see the module's docstring).

    Args:
        total: steps expected (None: unknown, no percentage or ETA).
        desc: what is counted, e.g. the sequence's name.
        unit: the step's name (``frame``, ``seq``, ``step``).
        enabled: False shows nothing.
        leave: keep the bar on screen once closed (lines always end with a last one).
        initial: steps done before (a resumed run).
        stream: where to write (stderr).
        mode: ``bar``, ``lines`` or ``off``; None or ``auto`` decides by :func:`progress_mode`.
        interval: seconds between lines (None: ``VIS_PROGRESS_SECONDS`` or 30).
        start_line: in ``lines`` mode, a line at the start too (a slow first step is not silence).
    """

    def __init__(
        self,
        total: int | None = None,
        desc: str = "",
        unit: str = "it",
        *,
        enabled: bool = True,
        leave: bool = True,
        initial: int = 0,
        stream: IO | None = None,
        mode: str | None = None,
        interval: float | None = None,
        start_line: bool = False,
    ) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.n = initial
        self._initial = initial
        self._stream = stream
        self.mode = mode if mode not in (None, "auto") else progress_mode(enabled, stream)
        if not enabled:
            self.mode = "off"
        self._interval = _interval() if interval is None else interval
        self._postfix = ""
        self._start = time.monotonic()
        self._last_line: float | None = None
        self._lines_at = -1  # the count of the last line written
        self._lock = threading.Lock()
        self._closed = False
        self._bar = None
        if self.mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(
                total=total, desc=desc, unit=unit, leave=leave, initial=initial, file=stream, dynamic_ncols=True
            )
        elif self.mode == "lines" and start_line:
            self._emit(self.line())

    # --- updates -------------------------------------------------------------------------------
    def update(self, n: int = 1) -> None:
        """``n`` more steps done."""
        with self._lock:
            self.n += n
            if self._bar is not None:
                self._bar.update(n)
            elif self.mode == "lines":
                now = time.monotonic()
                if self.total is not None and self.n >= self.total:
                    self._line(now, final=True)
                elif self._last_line is None or now - self._last_line >= self._interval:
                    self._line(now)

    def set_postfix(self, **values: object) -> None:
        """Values shown after the counts (``loss=0.21``): floats with 4 significant digits."""
        text = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items())
        self.set_postfix_str(text)

    def set_postfix_str(self, text: str) -> None:
        with self._lock:
            self._postfix = text
            if self._bar is not None:
                self._bar.set_postfix_str(text, refresh=False)

    def set_description(self, desc: str) -> None:
        with self._lock:
            self.desc = desc
            if self._bar is not None:
                self._bar.set_description(desc, refresh=False)

    def write(self, message: str) -> None:
        """A line of its own (above the bar on a terminal)."""
        if self._bar is not None:
            from tqdm import tqdm

            tqdm.write(message, file=self._stream)
        elif self.mode != "off":
            self._emit(message)

    def close(self) -> None:
        """Remove (or leave) the bar; the lines end with the final count."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._bar is not None:
                self._bar.close()
            elif self.mode == "lines" and self._lines_at != self.n:
                self._line(time.monotonic(), final=True)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- lines ---------------------------------------------------------------------------------
    def line(self, final: bool = False) -> str:
        """The line the ``lines`` mode writes now: ``desc: done/total unit (pct%), rate, ETA, postfix``."""
        elapsed = time.monotonic() - self._start
        done = self.n - self._initial
        parts = []
        units = self.unit if self.unit.endswith("s") else self.unit + ("es" if self.unit.endswith(("ch", "x")) else "s")
        if self.total:
            parts.append(f"{self.n}/{self.total} {units} ({100.0 * self.n / self.total:.0f}%)")
        else:
            parts.append(f"{self.n} {units}")
        rate = _rate(done, elapsed, self.unit)
        if rate:
            parts.append(rate)
        if final:
            parts.append(f"took {format_seconds(elapsed)}")
        elif self.total and done > 0:
            parts.append(f"ETA {format_seconds((self.total - self.n) * elapsed / done)}")
        if self._postfix:
            parts.append(self._postfix)
        return f"{self.desc}: " * bool(self.desc) + ", ".join(parts)

    def _line(self, now: float, final: bool = False) -> None:
        self._last_line, self._lines_at = now, self.n
        self._emit(self.line(final))

    def _emit(self, text: str) -> None:
        stream = self._stream if self._stream is not None else sys.stderr
        try:
            stream.write(text + "\n")
            stream.flush()
        except (OSError, ValueError):  # a closed log stream must not stop the work
            pass


def progress(
    items: Iterable[T],
    desc: str = "",
    unit: str = "it",
    *,
    total: int | None = None,
    enabled: bool = True,
    leave: bool = True,
    **kw,
) -> Iterator[T]:
    """``items`` counted by a :class:`Progress` (``total`` from ``len(items)`` when it has one)."""
    if total is None:
        try:
            total = len(items)  # type: ignore[arg-type]
        except TypeError:
            total = None
    if progress_mode(enabled, kw.get("stream")) == "off" and kw.get("mode") is None:
        yield from items
        return
    with Progress(total, desc, unit, enabled=enabled, leave=leave, **kw) as shown:
        for item in items:
            yield item
            shown.update()
