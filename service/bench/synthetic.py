"""Synthetic demonstrations: an IDM follower behind a given leader, integrated step by step.

The one generator the test suites' demonstration helpers delegate to; the acceleration is
:func:`service.irl.idm.idm_accel`, so synthetic drivers follow the formula controllers are
trained, scored and served with.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from service.irl.idm import idm_accel


def idm_follower_trace(
    leader_speed: np.ndarray,
    dt: float,
    params: Mapping[str, float],
    *,
    speed0: float,
    gap0: float,
    max_decel: float = 9.0,
) -> dict[str, np.ndarray]:
    """Speed, gap and acceleration of an IDM follower (``params``: v0, T, s0, a, b) that
    starts at ``speed0`` and ``gap0`` behind ``leader_speed`` (one sample per ``dt``).

    Explicit Euler on speed, trapezoidal on the gap; the last acceleration repeats the one
    before, since no step follows it.
    """
    n = len(leader_speed)
    speed, gap, accel = np.empty(n), np.empty(n), np.zeros(n)
    speed[0], gap[0] = speed0, gap0
    for k in range(n - 1):
        accel[k] = idm_accel(gap[k], speed[k], leader_speed[k], params, max_decel)
        speed[k + 1] = max(0.0, speed[k] + accel[k] * dt)
        gap[k + 1] = gap[k] + (leader_speed[k] - 0.5 * (speed[k] + speed[k + 1])) * dt
    if n > 1:
        accel[-1] = accel[-2]
    return {"speed": speed, "gap": gap, "accel": accel}
