"""Progress on stderr for the stages people wait for: one helper for every stage.

A stage opens a :func:`task` (``with progress.task("filter", total=n, unit="frames") as p:``) and
calls ``p.update(done)`` or ``p.advance(n)`` as it goes, with an optional status text (``cost
1.2e3, step 3e-4``). What is shown is click's progress bar (bar, count, ETA, status) on one line of
stderr, updated at most every 0.1 s so a hot loop can call it freely; a task without a total shows
the count and the status. Nothing is shown (and nothing costs more than a function call) unless
progress is on:

* ``--progress`` / ``--no-progress`` (every command; :func:`configure`) decide when given;
* otherwise progress is on when stderr is a terminal and the command is not quiet (``-q`` sets
  the ``pixart_cli`` logger to errors only): cron, CI and pipes get nothing extra.

This module is core: it imports no stage, and click only when a bar is actually shown.
"""

from __future__ import annotations

import itertools
import logging
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from types import TracebackType
from typing import Any, TypeVar

T = TypeVar("T")

MIN_INTERVAL_S = 0.1      # redraw at most this often

_mode: list[bool | None] = [None]     # --progress / --no-progress; None: decide from the terminal
_open: list[Task] = []                # tasks shown now, outermost first: only the innermost draws


def configure(mode: bool | None) -> None:
    """Force progress on (True) or off (False), or back to automatic (None)."""
    _mode[0] = mode


def enabled() -> bool:
    """Whether progress is shown: the forced mode, else stderr is a terminal and not quiet."""
    if _mode[0] is not None:
        return _mode[0]
    if logging.getLogger("pixart_cli").getEffectiveLevel() >= logging.ERROR:
        return False            # -q: errors only (cron)
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):   # closed or replaced stream
        return False


class Task:
    """One stage's progress line (a no-op unless :func:`enabled` when it was made)."""

    def __init__(self, label: str, total: int | None = None, unit: str = "", show: bool | None = None,
                 show_pos: bool = True) -> None:
        self.label = label
        self.total = total
        self.unit = unit
        self.done = 0
        self.status = ""
        self._bar: Any = None
        self._last = 0.0
        self._pending = 0
        if enabled() if show is None else show:
            import click

            self._status_fn = lambda _item: self._info()
            iterable = None if total is not None else itertools.count()
            outer = _open[-1] if _open else None   # nested (a nightly phase): "nightly 2/7 filter > ..."
            shown_label = label if outer is None else f"{outer.prefix()} > {label}"
            self._bar = click.progressbar(iterable, length=total, label=shown_label, file=sys.stderr,
                                          show_pos=show_pos, show_eta=total is not None,
                                          show_percent=total is not None,
                                          item_show_func=self._status_fn, width=24,
                                          bar_template=("%(label)s  [%(bar)s]  %(info)s"
                                                        if total is not None else "%(label)s  %(info)s"))
            self._bar.entered = True   # driven by update(), not iterated
            if outer is not None:      # the first line drawn clears the outer one
                self._bar.max_width = outer._bar.max_width
            _open.append(self)

    def prefix(self) -> str:
        """How an inner task names this one: label, count (of total), status."""
        count = f"{self.done}/{self.total}" if self.total is not None else str(self.done)
        return " ".join(x for x in (self.label, count, self.status) if x)

    @property
    def shown(self) -> bool:
        return self._bar is not None

    def _info(self) -> str:
        parts = [self.unit] if self.unit else []
        if self.status:
            parts.append(self.status)
        return " ".join(parts)

    def update(self, done: int, total: int | None = None, status: str | None = None) -> None:
        """Set the count done (and the total, the status text)."""
        if self._bar is None:
            return
        if total is not None and total != self.total:
            self.total = total
            self._bar.length = total
        if status is not None:
            self.status = status
        step = int(done) - self.done
        self.done = int(done)
        now = time.monotonic()
        if step < 0:
            self._bar.pos = self.done
            step = 0
        self._pending += step
        if now - self._last >= MIN_INTERVAL_S:
            self._last = now
            self._draw()

    def _draw(self) -> None:
        self._bar.make_step(self._pending)
        self._pending = 0
        if _open and _open[-1] is self:
            self._bar.render_progress()

    def advance(self, n: int = 1, status: str | None = None) -> None:
        """Count ``n`` more done."""
        self.update(self.done + n, status=status)

    def callback(self) -> Callable[[int, int], None]:
        """A ``(done, total)`` callback for stages that report that way."""
        return lambda done, total: self.update(done, total)

    def close(self) -> None:
        """Draw the final state and end the line."""
        if self._bar is None:
            return
        self._draw()
        if self in _open:
            _open.remove(self)
        if _open:   # back to the outer task's line, cleared as wide as this one was
            outer = _open[-1]._bar
            outer.max_width = max(outer.max_width or 0, self._bar.max_width or 0)
            outer.render_progress()
        else:
            self._bar.render_finish()   # shows the cursor again, ends the line
        self._bar = None

    def __enter__(self) -> Task:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def task(label: str, total: int | None = None, unit: str = "", show_pos: bool = True) -> Task:
    """A progress line for ``label`` (shown only when :func:`enabled`; ``show_pos`` False: the
    bar and its percentage without the count, for a total in bytes)."""
    return Task(label, total, unit, show_pos=show_pos)


def iterate(label: str, items: Iterable[T], size: Callable[[T], int] | None = None,
            total: int | None = None, unit: str = "",
            status: Callable[[T], str] | None = None) -> Iterator[T]:
    """``items`` passed through, counted on a progress line (``size(item)`` each, else 1; the
    line ends when the items do or raise)."""
    with Task(label, total, unit) as bar:
        if not bar.shown:
            yield from items
            return
        for item in items:
            yield item
            bar.advance(size(item) if size is not None else 1,
                        status=status(item) if status is not None else None)


def current() -> Task:
    """The innermost task shown now (a hidden one when none is): for a phase marker inside a
    stage whose caller opened the task (``progress.current().update(2, status="merge")``)."""
    return _open[-1] if _open else Task("", show=False)


def capture_chunks(label: str, chunks: Iterable[dict[str, list[Any]]], status: Any = None
                   ) -> Iterator[dict[str, list[Any]]]:
    """The chunks of a capture file (formats.capture.iter_capture) passed through, their frames
    counted on a progress line with the capture time reached (seconds since the first frame).
    With ``status``, the CaptureStatus that iter_capture fills, and a regular file (its size
    known; gzip counted in its compressed bytes): a bar over the file's bytes, with the percentage
    and the time left, the frames and the capture time as its status."""
    t0: list[float] = []

    def when(chunk: dict[str, list[Any]]) -> str:
        t = chunk.get("t_s") or []
        if not t:
            return ""
        if not t0:
            t0.append(float(t[0]))
        return f"{float(t[-1]) - t0[0]:.0f} s of capture"

    def frames(chunk: dict[str, list[Any]]) -> int:
        return len(chunk.get("t_s") or [])

    it: Iterator[dict[str, list[Any]]] = iter(chunks)
    if status is not None and enabled():
        first = next(it, None)      # opens the file: its size is known from here on
        if first is None:
            return
        it = itertools.chain([first], it)
        size = status.size_bytes
        if size:
            n = 0
            with Task(label, total=int(size), show_pos=False) as bar:
                for chunk in it:
                    yield chunk
                    n += frames(chunk)
                    bar.update(min(int(status.bytes_read), int(size)), status=f"{n} frames, {when(chunk)}")
            return
    yield from iterate(label, it, size=frames, unit="frames", status=when)
