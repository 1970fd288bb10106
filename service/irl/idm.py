"""The Intelligent Driver Model, once: its acceleration (numpy and torch), the closed-loop
spacing errors of a population of parameter sets, and the calibration search.

GBIRL's intent, the IDM baselines, the controller artifact and the benchmarks all call these
functions, so the formula a controller is trained with is the one it is scored and served with.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# The acceleration itself lives in the client's controller runtime, which serves controllers
# with it; re-exported here for the library's callers.
from persona_client.runtime.idm import idm_accel, idm_accel_torch, idm_intent  # noqa: F401

from .episode import (
    Episode,
    LeaderMotion,
    PolicyFn,
    delay_steps,
    leader_step_speeds,
    restart_points,
)

NAMES = ("v0", "T", "s0", "a", "b")
UNITS = ("m/s", "s", "m", "m/s^2", "m/s^2")
# The reference protocol's search box.
LO = np.array([5, 0.3, 0.5, 0.2, 0.3])
HI = np.array([40, 3.5, 6, 4, 5])
IDM_DEFAULT = {"v0": 33.3, "T": 1.5, "s0": 2.0, "a": 1.0, "b": 1.5}
_LOG_DEFAULT = np.log([IDM_DEFAULT[k] for k in NAMES])
_LOG_RANGE = np.log(HI / LO)


def equilibrium_gap(speed: Any, p: Mapping[str, Any]) -> Any:
    """The gap at which IDM keeps ``speed`` behind a leader at the same speed (the
    denominator floored where the speed nears v0, where the equilibrium gap diverges)."""
    return (p["s0"] + speed * p["T"]) / np.sqrt(max(1 - (speed / p["v0"]) ** 4, 1e-3))


def prior_penalty(p: np.ndarray) -> np.ndarray:
    """Squared distance of each candidate row of ``p`` from the textbook parameters, in log
    space and in units of the search box's log-width (so each parameter counts alike; 0 at
    IDM_DEFAULT, at most about 1 per parameter at the box's corners)."""
    return TEXTBOOK_PRIOR.penalty(p)


@dataclass(frozen=True)
class IDMPrior:
    """A Gaussian prior over the five IDM parameters in log space: the calibration adds
    ``strength * sum(((ln p - centre) / scale)^2)`` to the spacing RMSPE (a MAP estimate).

    The textbook prior is centred on IDM_DEFAULT with the search box's log-widths; a
    population model's prior (:mod:`service.irl.population`) is centred where the other
    drivers' data predict this driver, as wide as that prediction's error.
    """

    centre: np.ndarray  # ln of (v0, T, s0, a, b)
    scale: np.ndarray  # standard deviation of each, in log units
    strength: float = 1.0

    def penalty(self, p: np.ndarray) -> np.ndarray:
        """The squared standard scores of each candidate row of ``p``, summed (no strength)."""
        return np.asarray((((np.log(p) - self.centre) / self.scale) ** 2).sum(-1))

    def combined(self, other: IDMPrior) -> IDMPrior:
        """This prior and ``other`` at once: their precisions (strength / scale^2) add, so the
        penalty is the sum of the two up to a constant. A zero-strength side changes nothing:
        the other prior is returned as it is, so the calibration is bit-identical to it alone."""
        if not other.strength:
            return self
        if not self.strength:
            return other
        mine = self.strength / self.scale**2
        theirs = other.strength / other.scale**2
        precision = mine + theirs
        return IDMPrior(
            centre=(mine * self.centre + theirs * other.centre) / precision,
            scale=1.0 / np.sqrt(precision),
            strength=1.0,
        )

    def centre_parameters(self) -> dict[str, float]:
        """The prior's centre as IDM parameters."""
        return dict(zip(NAMES, map(float, np.exp(self.centre)), strict=True))


TEXTBOOK_PRIOR = IDMPrior(centre=_LOG_DEFAULT, scale=_LOG_RANGE)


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
    (err,) = idm_spacing_errors_by_delay(
        [p], [delay_s], episodes, max_accel, max_decel, restarts, restart_min_s, leader_motion
    )
    return err


def idm_spacing_errors_by_delay(
    populations: Sequence[np.ndarray],
    delays_s: Sequence[float],
    episodes: Sequence[Episode],
    max_accel: float,
    max_decel: float,
    restarts: int = 0,
    restart_min_s: float = 60.0,
    leader_motion: LeaderMotion = "ballistic",
) -> list[np.ndarray]:
    """:func:`idm_spacing_errors` of several populations, population i driving with reaction
    time ``delays_s[i]``, all in one closed loop per episode (the loop's cost is per step, not
    per lane: one loop for every delay and restart is several times cheaper than one each)."""
    sizes = [len(p) for p in populations]
    rows = np.concatenate([np.asarray(p, float) for p in populations])
    err = np.zeros(len(rows))
    runs = 0
    for ep in episodes:
        steps = np.repeat([delay_steps(d, ep.dt) for d in delays_s], sizes)
        starts = restart_points(len(ep), ep.dt, restarts, restart_min_s)
        for run_err in _restarted_runs(
            rows, steps, ep, starts, max_accel, max_decel, leader_motion
        ):
            err += run_err
            runs += 1
    return np.split(err / max(runs, 1), np.cumsum(sizes)[:-1])


def _restarted_runs(
    p: np.ndarray,
    delay: np.ndarray,
    ep: Episode,
    starts: Sequence[int],
    max_accel: float,
    max_decel: float,
    leader_motion: LeaderMotion,
) -> list[np.ndarray]:
    """Spacing RMSPE of every row of ``p`` (acting ``delay[i]`` steps late) on each run from
    ``starts`` to the end of ``ep``: the step of :func:`~service.irl.episode.simulate`, with
    every (run, row) a lane. A run's lanes are reset to the observed state at its start and,
    like :class:`~service.irl.episode.ObservationDelay`, perceive that state until their delay
    has passed."""
    P, n = len(p), len(ep)
    lanes = P * len(starts)
    par = {k: np.tile(p[:, i], len(starts)) for i, k in enumerate(NAMES)}
    first = np.repeat(np.asarray(starts, int), P)
    late = np.tile(delay, len(starts))
    vl = np.asarray(ep.leader_speed, float)
    leader_step = leader_step_speeds(vl, leader_motion)
    # Only the lanes of the runs begun so far are stepped (a prefix: the runs are lane-major
    # in the order of their starts), each exactly as in a loop of its own.
    s, v = np.empty(0), np.empty(0)
    out_s = np.empty((lanes, n))
    out_v = np.empty((lanes, n)) if late.any() else None
    flat_s, flat_v = out_s.reshape(-1), (out_s if out_v is None else out_v).reshape(-1)
    row = np.arange(lanes) * n
    begins = dict(zip(starts, range(1, len(starts) + 1), strict=True))
    active: dict[str, np.ndarray] = {}
    with np.errstate(all="ignore"):
        for k in range(starts[0], n):
            if k in begins:
                s = np.concatenate([s, np.full(P, ep.gap[k])])
                v = np.concatenate([v, np.full(P, ep.speed[k])])
                m = begins[k] * P
                active = {key: x[:m] for key, x in par.items()}
                late_m, first_m, row_m = late[:m], first[:m], row[:m]
            out_s[:m, k] = s
            if out_v is None:
                acc = idm_accel(s, v, vl[k], active, max_decel)
            else:
                out_v[:m, k] = v
                seen = np.maximum(k - late_m, first_m)
                at = row_m + seen
                acc = idm_accel(flat_s.take(at), flat_v.take(at), vl.take(seen), active, max_decel)
            acc = np.minimum(np.maximum(acc, -max_decel), max_accel)
            acc = np.where(np.isfinite(acc), acc, -max_decel)
            vn = np.maximum(0.0, v + acc * ep.dt)
            s = s + (leader_step[k] - 0.5 * (v + vn)) * ep.dt
            v = vn
    out = []
    for j, q in enumerate(starts):
        sim, obs = out_s[j * P : (j + 1) * P, q:], ep.gap[q:]
        out.append(np.sqrt(((sim - obs) ** 2).sum(1) / (obs**2).sum()))
    return out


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
    (best,) = cross_entropy_searches(
        lambda ps: [errors(ps[0])],
        [rng],
        iterations=iterations,
        population=population,
        elite=elite,
        on_iteration=None if on_iteration is None else lambda it, e: on_iteration(it, e[0]),
    )
    return best


def cross_entropy_searches(
    errors: Callable[[list[np.ndarray]], Sequence[np.ndarray]],
    rngs: Sequence[np.random.Generator],
    *,
    iterations: int,
    population: int,
    elite: int,
    on_iteration: Callable[[int, list[float]], None] | None = None,
) -> list[tuple[np.ndarray, float]]:
    """Independent :func:`cross_entropy_search` es in lockstep, search i drawing from
    ``rngs[i]``: ``errors`` scores all their populations at once (one closed loop for all)."""
    mus = [(LO + HI) / 2 for _ in rngs]
    sds = [(HI - LO) / 3 for _ in rngs]
    ps = [mu[None, :] for mu in mus]
    errs = [np.full(1, np.inf) for _ in rngs]
    for it in range(iterations):
        ps = [
            np.clip(mu + sd * rng.standard_normal((population, 5)), LO, HI)
            for mu, sd, rng in zip(mus, sds, rngs, strict=True)
        ]
        errs = [np.where(np.isfinite(e), e, np.inf) for e in errors(ps)]
        for i, (p, err) in enumerate(zip(ps, errs, strict=True)):
            best = p[np.argsort(err)[:elite]]
            mus[i], sds[i] = best.mean(0), best.std(0) + 1e-3
        if on_iteration is not None:
            on_iteration(it, [float(e.min()) for e in errs])
    out = []
    for p, err in zip(ps, errs, strict=True):
        k = int(np.argmin(err))
        out.append((p[k].copy(), float(err[k])))
    return out


def parameter_rows(params: Sequence[Mapping[str, float]]) -> np.ndarray:
    """Parameter sets as the (n, 5) rows :func:`idm_spacing_errors` scores."""
    return np.array([[float(p[k]) for k in NAMES] for p in params])
