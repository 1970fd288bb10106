"""Closed-loop comparison metrics of a controller against its driver (pure numpy)."""

from __future__ import annotations

from typing import Any

import numpy as np


def spacing_rmspe(sim_gap: np.ndarray, obs_gap: np.ndarray) -> float:
    """sqrt(Σ(s_sim − s_obs)² / Σ s_obs²): the usual car-following calibration measure."""
    sim, obs = np.asarray(sim_gap, float), np.asarray(obs_gap, float)
    return float(np.sqrt(((sim - obs) ** 2).sum() / (obs**2).sum()))


def speed_rmse(sim_speed: np.ndarray, obs_speed: np.ndarray) -> float:
    sim, obs = np.asarray(sim_speed, float), np.asarray(obs_speed, float)
    return float(np.sqrt(((sim - obs) ** 2).mean()))


def ks_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov–Smirnov distance: the largest gap between the two empirical CDFs."""
    a, b = np.sort(np.asarray(a, float)), np.sort(np.asarray(b, float))
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    grid = np.concatenate([a, b])
    cdf_a = np.searchsorted(a, grid, side="right") / len(a)
    cdf_b = np.searchsorted(b, grid, side="right") / len(b)
    return float(np.max(np.abs(cdf_a - cdf_b)))


def jerk(accel: np.ndarray, dt: float) -> np.ndarray:
    return np.diff(np.asarray(accel, float)) / dt


def min_ttc(gap: np.ndarray, speed: np.ndarray, leader_speed: np.ndarray) -> float:
    """Smallest time to collision while closing in on the leader (inf if never closing)."""
    closing = np.asarray(speed, float) - np.asarray(leader_speed, float)
    mask = closing > 1e-6
    if not mask.any():
        return float("inf")
    return float(np.min(np.asarray(gap, float)[mask] / closing[mask]))


def compare(
    *,
    dt: float,
    obs: dict[str, np.ndarray],
    sim: dict[str, np.ndarray],
) -> dict[str, Any]:
    """All metrics of one closed-loop run (``sim``) against the recording (``obs``)."""
    return {
        "spacing_rmspe": spacing_rmspe(sim["gap"], obs["gap"]),
        "speed_rmse": speed_rmse(sim["speed"], obs["speed"]),
        "accel_ks": ks_distance(sim["accel"], obs["accel"]),
        "jerk_ks": ks_distance(jerk(sim["accel"], dt), jerk(obs["accel"], dt)),
        "min_ttc_s": min_ttc(sim["gap"], sim["speed"], obs["leader_speed"]),
        "driver_min_ttc_s": min_ttc(obs["gap"], obs["speed"], obs["leader_speed"]),
        "min_gap_m": float(np.min(sim["gap"])),
        "collision": bool(np.min(sim["gap"]) <= 0.0),
    }
