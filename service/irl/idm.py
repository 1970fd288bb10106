"""The Intelligent Driver Model, once: its acceleration (numpy and torch), the closed-loop
spacing errors of a population of parameter sets, and the calibration search.

GBIRL's intent, the IDM baselines, the controller artifact and the benchmarks all call these
functions, so the formula a controller is trained with is the one it is scored and served with.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .episode import Episode, LeaderMotion, PolicyFn, delay_steps, restart_points, simulate

NAMES = ("v0", "T", "s0", "a", "b")
UNITS = ("m/s", "s", "m", "m/s^2", "m/s^2")
# The reference protocol's search box.
LO = np.array([5, 0.3, 0.5, 0.2, 0.3])
HI = np.array([40, 3.5, 6, 4, 5])
IDM_DEFAULT = {"v0": 33.3, "T": 1.5, "s0": 2.0, "a": 1.0, "b": 1.5}
_LOG_DEFAULT = np.log([IDM_DEFAULT[k] for k in NAMES])
_LOG_RANGE = np.log(HI / LO)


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
    dv = speed - leader_speed
    sstar = smin + np.maximum(0.0, speed * T + speed * dv / (2 * np.sqrt(a * b)))
    acc = a * (1 - (speed / v0) ** 4 - (sstar / np.maximum(gap, 0.1)) ** 2)
    return np.clip(acc, -max_decel, a)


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


def equilibrium_gap(speed: Any, p: Mapping[str, Any]) -> Any:
    """The gap at which IDM keeps ``speed`` behind a leader at the same speed (the
    denominator floored where the speed nears v0, where the equilibrium gap diverges)."""
    return (p["s0"] + speed * p["T"]) / np.sqrt(max(1 - (speed / p["v0"]) ** 4, 1e-3))


def prior_penalty(p: np.ndarray) -> np.ndarray:
    """Squared distance of each candidate row of ``p`` from the textbook parameters, in log
    space and in units of the search box's log-width (so each parameter counts alike; 0 at
    IDM_DEFAULT, at most about 1 per parameter at the box's corners)."""
    return np.asarray((((np.log(p) - _LOG_DEFAULT) / _LOG_RANGE) ** 2).sum(-1))


def population_policy(p: np.ndarray, max_decel: float) -> PolicyFn:
    """A batched policy whose lane i drives IDM with the parameters of row i of ``p``."""
    par = {k: p[:, i] for i, k in enumerate(NAMES)}

    def pol(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        return idm_accel(s, v, vl, par, max_decel)

    return pol


def idm_spacing_errors(
    p: np.ndarray,
    episodes: Sequence[Episode],
    max_accel: float,
    max_decel: float,
    restarts: int = 0,
    restart_min_s: float = 60.0,
    delay_s: float = 0.0,
    leader_motion: LeaderMotion = "ballistic",
) -> np.ndarray:
    """Mean closed-loop spacing RMSPE per candidate row of ``p`` (``leader_motion``: see
    :func:`~service.irl.episode.simulate`).

    Each episode is simulated from its start and, with ``restarts`` > 0, again from the observed
    state at 1/(restarts+1), 2/(restarts+1), ... of it when at least ``restart_min_s`` remain: the
    evaluation protocol restarts from an observed state too, and a fit that only matches one
    long run from the start can drift and catch up instead of following.
    """
    err = np.zeros(len(p))
    runs = 0
    for ep in episodes:
        for q in restart_points(len(ep), ep.dt, restarts, restart_min_s):
            obs = ep.gap[q:]
            sim = simulate(
                population_policy(p, max_decel),
                ep.leader_speed[q:],
                v0=np.full(len(p), ep.speed[q]),
                s0=ep.gap[q],
                dt=ep.dt,
                max_accel=max_accel,
                max_decel=max_decel,
                delay=delay_steps(delay_s, ep.dt),
                leader_motion=leader_motion,
            )["gap"]
            err += np.sqrt(((sim - obs) ** 2).sum(1) / (obs**2).sum())
            runs += 1
    return err / max(runs, 1)


def cross_entropy_search(
    errors: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
    *,
    iterations: int,
    population: int,
    elite: int,
    on_iteration: Callable[[int, float], None] | None = None,
) -> tuple[np.ndarray, float]:
    """The reference protocol's cross-entropy search over the IDM box (LO..HI).

    ``errors(p)`` scores a (population, 5) array of candidates. Returns the best of the *final*
    population and its error, as the reference picks it -- not the best point ever drawn.
    Measured over seeds on both real data sets, the best-ever point (and a longer search) fits
    the calibration part better but validates worse: it lands in sharp minima the shrinking
    population has already moved away from.
    """
    mu, sd = (LO + HI) / 2, (HI - LO) / 3
    p = mu[None, :]
    err = np.full(1, np.inf)
    for it in range(iterations):
        p = np.clip(mu + sd * rng.standard_normal((population, 5)), LO, HI)
        err = errors(p)
        err = np.where(np.isfinite(err), err, np.inf)
        best = p[np.argsort(err)[:elite]]
        mu, sd = best.mean(0), best.std(0) + 1e-3
        if on_iteration is not None:
            on_iteration(it, float(err.min()))
    k = int(np.argmin(err))
    return p[k].copy(), float(err[k])


def parameter_rows(params: Sequence[Mapping[str, float]]) -> np.ndarray:
    """Parameter sets as the (n, 5) rows :func:`idm_spacing_errors` scores."""
    return np.array([[float(p[k]) for k in NAMES] for p in params])
