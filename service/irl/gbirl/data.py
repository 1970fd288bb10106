"""What a GBIRL fit is trained on, prepared from the episodes: the expert's (state, control)
pairs, the inner loop's patterns, the outer loss's windows and the reward's initial draws."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ..adhdp import DTYPE
from ..episode import Episode, expert_arrays
from ..rewards import CarTrackingReward, Reward

# Weak prior (mean, std) on the references; typical human values (Treiber & Kesting).
PRIOR = {"s0": (2.0, 2.0), "T": (1.4, 0.8)}
CAR_FEATURES_INV = ("gap", "inv_gap", "speed", "rel_speed", "prev_accel")
CAR_FEATURES_INTENT = ("idm_accel", "speed", "rel_speed", "prev_accel")
# Weights of the learned terms that leave the intent alone: the screening always tries the
# intended policy itself, so the selection can only improve on the calibrated intent.
PURE_INTENT = {"w_gap": 1e-5, "w_dv": 1e-4, "w_v": 1e-6, "w_jerk": 1e-3}
# Pattern perturbations around the expert's states [stds], and the share of pattern controls
# drawn uniformly within the limits (so the Q-function also sees controls the driver avoided).
PATTERN_NOISE = 0.5
PATTERN_UNIFORM_SHARE = 0.3


def delayed_pairs(episodes: Sequence[Episode], delay: int) -> tuple[np.ndarray, np.ndarray]:
    """What the driver perceived and what they did ``delay`` steps later, stacked: the pairs
    a policy with that reaction time is judged on (``expert_arrays`` for delay 0)."""
    if delay == 0:
        return expert_arrays(episodes)
    xs, us = [], []
    for ep in episodes:
        if len(ep) > delay + 1:
            x, u = expert_arrays([ep])
            xs.append(x[:-delay])
            us.append(u[delay:])
    if not xs:
        return expert_arrays(episodes)
    return np.concatenate(xs), np.concatenate(us)


def sample_patterns(
    X: np.ndarray,
    U: np.ndarray,
    n: int,
    rng: np.random.Generator,
    *,
    noise: float = PATTERN_NOISE,
    uniform_fraction: float = PATTERN_UNIFORM_SHARE,
    max_accel: float,
    max_decel: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Patterns around the states the demonstration visits (not a uniform box).

    A uniform box over (gap, speed, leader speed, accel) would spend most patterns on states a
    follower never reaches (40 m gaps at standstill), where the polynomial Q need not be right.
    """
    idx = rng.integers(0, len(X), size=n)
    sd = X.std(0) + np.array([0.5, 0.2, 0.2, 0.1])
    x = X[idx].copy()
    x[:, 0] = np.maximum(x[:, 0] * np.exp(0.3 * noise * rng.standard_normal(n)), 0.5)
    x[:, 1] = np.maximum(x[:, 1] + noise * sd[1] * rng.standard_normal(n), 0.0)
    x[:, 2] = np.maximum(x[:, 2] + noise * sd[2] * rng.standard_normal(n), 0.0)
    x[:, 3] = np.clip(x[:, 3] + noise * sd[3] * rng.standard_normal(n), -max_decel, max_accel)
    usd = U.std() + 0.1
    u = U[idx, 0] + usd * rng.standard_normal(n)
    uni = rng.random(n) < uniform_fraction
    u[uni] = rng.uniform(-min(max_decel, 4.0), max_accel, size=int(uni.sum()))
    u = np.clip(u, -max_decel, max_accel)
    return x, u[:, None]


def make_windows(
    episodes: Sequence[Episode], length: int, stride: int, max_windows: int
) -> dict[str, np.ndarray]:
    """Multiple-shooting windows (B, L): initial state and the leader/observed gap sequences."""
    rows: dict[str, list[Any]] = {k: [] for k in ("s0", "v0", "a0", "vl", "obs")}
    for ep in episodes:
        n = len(ep)
        L = min(length, n - 1)
        pa = ep.prev_accel()
        for a in range(0, max(n - L, 0) + 1, max(stride, 1)):
            rows["s0"].append(ep.gap[a])
            rows["v0"].append(ep.speed[a])
            rows["a0"].append(pa[a])
            rows["vl"].append(ep.leader_speed[a : a + L])
            rows["obs"].append(ep.gap[a : a + L])
    L = min(len(v) for v in rows["vl"])
    out = {
        "s0": np.array(rows["s0"]),
        "v0": np.array(rows["v0"]),
        "a0": np.array(rows["a0"]),
        "vl": np.stack([v[:L] for v in rows["vl"]]),
        "obs": np.stack([v[:L] for v in rows["obs"]]),
    }
    if len(out["s0"]) > max_windows:
        keep = np.linspace(0, len(out["s0"]) - 1, max_windows).round().astype(int)
        out = {k: v[keep] for k, v in out.items()}
    return out


def draw_raw(reward: Reward, rng: np.random.Generator, vmax: float) -> torch.Tensor:
    """Random initial reward parameters (raw), in ranges a human driver plausibly has."""
    if not isinstance(reward, CarTrackingReward):
        base = reward.raw_from_values()
        return base + torch.as_tensor(rng.normal(0.0, 1.5, size=len(base)), dtype=DTYPE)
    vals = {
        "s0": rng.uniform(0.5, 5.0),
        "T": rng.uniform(0.4, 2.5),
        "v_free": vmax * rng.uniform(1.0, 1.6) + 1.0,
        "w_gap": float(np.exp(rng.uniform(np.log(1e-3), np.log(1.0)))),
        "w_dv": float(np.exp(rng.uniform(np.log(1e-2), np.log(10.0)))),
        "w_v": float(np.exp(rng.uniform(np.log(1e-4), np.log(1e-1)))),
        "w_jerk": float(np.exp(rng.uniform(np.log(1e-2), np.log(30.0)))),
    }
    names = {p.name for p in reward.params}
    vals = {k: v for k, v in vals.items() if k in names}
    return reward.raw_from_values(vals)
