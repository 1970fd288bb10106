"""SUMO's Krauss car-following model (sigma 0) as an acceleration (numpy).

SUMO steps Krauss under the ballistic update as ``maximumSafeStopSpeedBallistic``: the speed
``v1`` from which, reacting ``T`` (Krauss's tau) late and braking at ``b``, the follower stops
within the gap beyond ``s0`` (its minGap) plus the leader's braking distance (the leader
braking at ``bl``, at least ``b``, as SUMO takes the larger of the two decelerations) is
approached over ``T``; the speed is at most ``v + a dt`` and ``v0``. Where the room left is
shorter than half the reaction distance, it brakes to stop within the room.

As an acceleration over a step ``dt`` that is ``min((v0 - v) / dt, a, (v1 - v) / T)``; only
the free-road term needs the step (reaching ``v0`` within one step), which a controller stores
as the step it was fitted at. GBIRL serves it where a driver's data say overwhelmingly that
they drive as Krauss does rather than as IDM does (docs/irl.md, "The intent's family").
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["KRAUSS_NAMES", "krauss_accel"]

# v0, T, s0, a, b as IDM names them (the search shares IDM's box), and the leader's braking
KRAUSS_NAMES = ("v0", "T", "s0", "a", "b", "bl")


def krauss_accel(
    gap: Any,
    speed: Any,
    leader_speed: Any,
    p: Mapping[str, Any],
    step_s: float,
) -> np.ndarray:
    """Krauss's acceleration over a step of ``step_s`` (not yet clipped to a vehicle's
    limits). Parameters may be scalars or arrays (one candidate per lane); without ``bl`` the
    leader is assumed to brake as hard as the follower."""
    b, tau = p["b"], p["T"]
    lead_b = np.maximum(b, p["bl"]) if "bl" in p else b
    v = np.maximum(speed, 0.0)
    room = np.maximum(gap - p["s0"], 0.0) + leader_speed * leader_speed / (2.0 * lead_b)
    half_bt = 0.5 * b * tau
    v1 = -half_bt + np.sqrt(np.maximum(half_bt * half_bt + b * (2.0 * room - tau * v), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(
            room > 0.5 * v * tau,
            (v1 - v) / tau,
            -v * v / (2.0 * np.maximum(room, 1e-9)),  # too close: brake to stop in the room
        )
    return np.minimum(np.minimum((p["v0"] - v) / step_s, p["a"]), safe)
