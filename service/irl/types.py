"""What every learning algorithm shares: its result, its progress events, its signature.

No algorithm hosts these, so GBIRL, the baselines and the callers (jobs, benchmarks) depend on
this module and never on each other.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from .artifact import Controller
from .episode import Episode


@dataclass
class ProgressEvent:
    """One step of a fit: its phase, how much of the whole fit is done (0..1), the loss."""

    phase: str
    fraction: float
    iteration: int
    loss: float | None
    message: str = ""


@dataclass
class FitResult:
    """A fitted controller, its scalar metrics and per-step traces (losses, thetas)."""

    controller: Controller
    metrics: dict[str, float]
    history: dict[str, list[Any]] = field(default_factory=dict)


ProgressFn = Callable[[ProgressEvent], None]


class Fitter(Protocol):
    """An algorithm's fit: one driver's episodes and its validated config in, a result out."""

    def __call__(
        self, episodes: Sequence[Episode], cfg: Any, *, progress: ProgressFn | None = None
    ) -> FitResult: ...


class Throttle:
    """Calls progress at most ``rate`` times per second (plus events sent with ``force``):
    a job's progress is written to the database, and a fit would send thousands."""

    def __init__(self, fn: ProgressFn | None, rate: float = 4.0) -> None:
        self.fn, self.min_gap, self.last = fn, 1.0 / rate, 0.0

    def __call__(self, ev: ProgressEvent, force: bool = False) -> None:
        if self.fn is None:
            return
        now = time.monotonic()
        if force or now - self.last >= self.min_gap:
            self.last = now
            self.fn(ev)


def scaled(
    progress: ProgressFn | None, lo: float, hi: float, *, last: bool = False
) -> ProgressFn | None:
    """Progress of one part of a fit mapped onto [lo, hi] of the whole; its "done" is dropped
    unless it is the ``last`` part (only the last part ends the job's progress)."""
    if progress is None:
        return None

    def report(ev: ProgressEvent) -> None:
        if ev.phase == "done" and not last:
            return
        progress(
            ProgressEvent(ev.phase, lo + (hi - lo) * ev.fraction, ev.iteration, ev.loss, ev.message)
        )

    return report
