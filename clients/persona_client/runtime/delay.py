"""A driver's reaction time as a delay line, the same in SUMO and in numpy closed loops."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

__all__ = ["ObservationDelay", "delay_steps"]


class ObservationDelay:
    """What a driver perceived ``steps`` steps ago: a reaction time as a delay line.

    ``delayed(obs)`` takes this step's observation (a tuple of arrays or floats) and returns
    the one from ``steps`` calls before; until that many have been seen it returns the first
    (a driver who has just taken the wheel perceives the state they found). ``steps`` = 0
    passes the observation through. One delay line per driven vehicle (or per fixed batch).
    """

    def __init__(self, steps: int) -> None:
        if steps < 0:
            raise ValueError(f"a reaction delay cannot be negative, got {steps} steps")
        self.steps = int(steps)
        self._seen: deque[tuple[Any, ...]] = deque()

    def reset(self) -> None:
        self._seen.clear()

    def delayed(self, obs: tuple[Any, ...]) -> tuple[Any, ...]:
        if self.steps == 0:
            return obs
        obs = tuple(np.array(x, dtype=float, copy=True) for x in obs)
        if not self._seen:
            self._seen.extend([obs] * self.steps)
        self._seen.append(obs)
        return self._seen.popleft()


def delay_steps(delay_s: float, dt: float) -> int:
    """A reaction delay in seconds as a whole number of closed-loop steps of ``dt``."""
    return max(int(round(float(delay_s) / float(dt))), 0)
