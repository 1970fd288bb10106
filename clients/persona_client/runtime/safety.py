"""The collision filter a controller applies after its learned policy (numpy, or torch while
the server trains one)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["safety_cap"]


def safety_cap(
    gap: Any, speed: Any, leader_speed: Any, u: Any, *, min_gap: float, urgent_decel: float
) -> Any:
    """Collision filter applied after a learned policy (numpy or torch).

    If matching the leader's speed before the gap shrinks to ``min_gap`` needs more than
    ``urgent_decel`` of braking (constant-deceleration kinematics), brake at least that hard;
    inside ``min_gap`` never accelerate towards the leader. A polynomial or network policy has
    no built-in collision barrier (IDM's (s*/s)^2 is one), and at stops a small residual push
    makes it creep into the leader.
    """
    if type(u).__module__.startswith("torch"):
        import torch

        closing = torch.clamp(speed - leader_speed, min=0.0)
        room = torch.clamp(gap - min_gap, min=0.05)
        need = closing**2 / (2 * room)
        capped = torch.where(need > urgent_decel, torch.minimum(u, -need), u)
        inside = gap < min_gap
        return torch.where(inside, torch.minimum(capped, -closing / 0.5), capped)
    closing = np.maximum(speed - leader_speed, 0.0)
    room = np.maximum(gap - min_gap, 0.05)
    need = closing**2 / (2 * room)
    capped = np.where(need > urgent_decel, np.minimum(u, -need), u)
    return np.where(gap < min_gap, np.minimum(capped, -closing / 0.5), capped)
