"""Progress of a long benchmark on stderr: item i of n, time elapsed, time left.

A benchmark's result is the JSON on stdout; this never writes there. On a terminal the line
is a live rich bar; elsewhere (a log file, a pipe, CI) one plain line per finished item, so a
half-hour run is not silent and its log stays readable.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO, Any


def clock_text(seconds: float) -> str:
    """A duration as 42s, 3m05s or 1h02m."""
    s = max(int(round(seconds)), 0)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def progress_line(label: str, done: int, total: int, elapsed: float, detail: str = "") -> str:
    """``label i/n, elapsed, about T left: detail``; the estimate is the mean time per
    finished item times the items left (none before the first has finished)."""
    left = f", about {clock_text(elapsed / done * (total - done))} left" if done else ""
    tail = f": {detail}" if detail else ""
    return f"{label} {done}/{total}, {clock_text(elapsed)} elapsed{left}{tail}"


class BenchProgress:
    """Reports ``total`` items of work as each finishes (:meth:`step`)."""

    def __init__(
        self,
        label: str,
        total: int,
        *,
        stream: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        live: bool | None = None,
    ) -> None:
        self.label, self.total, self.done = label, int(total), 0
        self.stream = sys.stderr if stream is None else stream
        self.clock = clock
        self.started = clock()
        is_tty = getattr(self.stream, "isatty", lambda: False)()
        self._bar: Any = None
        if is_tty if live is None else live:
            self._bar = self._start_bar()

    def _start_bar(self) -> Any:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("left"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[detail]}"),
            console=Console(file=self.stream),
            transient=False,
        )
        bar.start()
        self._task = bar.add_task(self.label, total=self.total, detail="")
        return bar

    def step(self, detail: str = "") -> None:
        """One more item done; ``detail`` says what it gave."""
        self.done += 1
        if self._bar is not None:
            self._bar.update(self._task, advance=1, detail=detail)
            if self.done >= self.total:
                self.close()
            return
        line = progress_line(self.label, self.done, self.total, self.clock() - self.started, detail)
        self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    def __enter__(self) -> BenchProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
