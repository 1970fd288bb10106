"""The Intelligent Driver Model's acceleration (numpy, and torch for training).

One formula for every use: the server's IDM baselines, GBIRL's intent and calibration import
these functions, and a controller evaluates them at drive time, so a controller is trained,
scored and served with the same numbers. torch is imported only when a tensor is passed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["idm_accel", "idm_accel_torch", "idm_intent"]


def idm_accel(
    gap: Any,
    speed: Any,
    leader_speed: Any,
    p: Mapping[str, Any],
    max_decel: float = 9.0,
) -> np.ndarray:
    """IDM acceleration exactly as the reference protocol computes it (numpy), clipped to
    [-max_decel, a]. Parameters may be scalars or arrays (one candidate per lane)."""
    v0, T, smin, a, b = p["v0"], p["T"], p["s0"], p["a"], p["b"]
    # a closed loop over many lanes passes 2 sqrt(ab) computed once (the same value)
    two_sqrt_ab = p["two_sqrt_ab"] if "two_sqrt_ab" in p else 2 * np.sqrt(a * b)
    dv = speed - leader_speed
    sstar = smin + np.maximum(0.0, speed * T + speed * dv / two_sqrt_ab)
    # (v/v0)^4 as two squares: numpy's power is a libm pow per element, 15 times slower on a
    # calibration's thousand lanes than two squares (which differ from it by an ulp at most)
    acc = a * (1 - np.square(np.square(speed / v0)) - (sstar / np.maximum(gap, 0.1)) ** 2)
    # min(max()) is np.clip's arithmetic without its per-call overhead (a closed loop's cost)
    return np.minimum(np.maximum(acc, -max_decel), a)


def idm_accel_torch(s: Any, v: Any, vl: Any, p: Mapping[str, float]) -> Any:
    """:func:`idm_accel` on torch tensors (differentiable in the state), clipped to
    [-p["max_decel"], a]; the parameters are plain floats."""
    import torch

    v0, T, s0, a, b = p["v0"], p["T"], p["s0"], p["a"], p["b"]
    sstar = s0 + torch.clamp(v * T + v * (v - vl) / (2 * math.sqrt(a * b)), min=0.0)
    acc = a * (1 - (v / v0) ** 4 - (sstar / torch.clamp(s, min=0.1)) ** 2)
    return torch.clamp(acc, min=-p["max_decel"], max=a)


def idm_intent(s: Any, v: Any, vl: Any, p: Mapping[str, float]) -> Any:
    """IDM's acceleration for numpy arrays or torch tensors, with the limit p["max_decel"]
    (the form GBIRL's intent stores its parameters in)."""
    if type(s).__module__.startswith("torch"):
        return idm_accel_torch(s, v, vl, p)
    return idm_accel(s, v, vl, p, p["max_decel"])
