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
    plan = RunPlan([episodes] * len(populations), delays_s, restarts, restart_min_s)
    return plan.errors(populations, max_accel, max_decel, leader_motion)


@dataclass(frozen=True)
class _Run:
    """One closed-loop run of a dataset: on ``source`` from sample ``start`` to ``end``."""

    dataset: int
    source: int
    start: int
    end: int
    delay: int


class RunPlan:
    """Which closed-loop runs score population i on ``datasets[i]`` (acting ``delays_s[i]``
    late), laid out so that runs on the same data share one loop.

    Runs share a loop when their episodes are prefixes of one another (by content: the same
    step and the same leading samples): a prefix's run is the first steps of the longer one's,
    because the loop is causal. A population's samples (one calibration per prefix of a
    demonstration, and one on all of it) and a population's check (several lengths of the same
    first part) pay for one loop over the longest instead of one per prefix; every error is bit
    for bit the one a loop of its own gives.
    """

    def __init__(
        self,
        datasets: Sequence[Sequence[Episode]],
        delays_s: Sequence[float],
        restarts: int = 0,
        restart_min_s: float = 60.0,
    ) -> None:
        if len(datasets) != len(delays_s):
            raise ValueError("one delay per dataset")
        self.sources: list[Episode] = []
        source_of: dict[int, int] = {}
        for ep in sorted({id(e): e for d in datasets for e in d}.values(), key=len, reverse=True):
            source_of[id(ep)] = next(
                (j for j, src in enumerate(self.sources) if _is_prefix(ep, src)), len(self.sources)
            )
            if source_of[id(ep)] == len(self.sources):
                self.sources.append(ep)
        self.runs: list[list[_Run]] = [
            [
                _Run(i, source_of[id(ep)], q, len(ep), delay_steps(delay, ep.dt))
                for ep in episodes
                for q in restart_points(len(ep), ep.dt, restarts, restart_min_s)
            ]
            for i, (episodes, delay) in enumerate(zip(datasets, delays_s, strict=True))
        ]
        # per source, its runs in the order of their starts (so the runs begun are a prefix)
        self.by_source = [
            sorted(
                (run for runs in self.runs for run in runs if run.source == j),
                key=lambda run: (run.start, run.end),
            )
            for j in range(len(self.sources))
        ]

    def errors(
        self,
        populations: Sequence[np.ndarray],
        max_accel: float,
        max_decel: float,
        leader_motion: LeaderMotion = "ballistic",
    ) -> list[np.ndarray]:
        """Per population, the mean spacing RMSPE of its rows over its dataset's runs."""
        pops = [np.asarray(p, float) for p in populations]
        if len(pops) != len(self.runs):
            raise ValueError("one population per dataset")
        run_errors: dict[int, np.ndarray] = {}
        for source, mine in zip(self.sources, self.by_source, strict=True):
            lanes = _closed_loop_lanes(
                np.concatenate([pops[run.dataset] for run in mine]),
                np.concatenate([np.full(len(pops[run.dataset]), run.delay) for run in mine]),
                [(run.start, run.end, len(pops[run.dataset])) for run in mine],
                source,
                max_accel,
                max_decel,
                leader_motion,
            )
            for run, err in zip(mine, lanes, strict=True):
                run_errors[id(run)] = err
        out = []
        for p, runs in zip(pops, self.runs, strict=True):
            err = np.zeros(len(p))
            for run in runs:  # summed in the runs' own order, as a loop of their own sums them
                err += run_errors[id(run)]
            out.append(err / max(len(runs), 1))
        return out


def _is_prefix(short: Episode, long: Episode) -> bool:
    """Whether a closed loop on ``short`` is the first steps of one on ``long``."""
    n = len(short)
    return short is long or (
        short.dt == long.dt
        and n <= len(long)
        and all(
            np.array_equal(getattr(short, key), getattr(long, key)[:n])
            for key in ("gap", "speed", "leader_speed")
        )
    )


def _closed_loop_lanes(
    p: np.ndarray,
    delay: np.ndarray,
    runs: Sequence[tuple[int, int, int]],
    ep: Episode,
    max_accel: float,
    max_decel: float,
    leader_motion: LeaderMotion,
) -> list[np.ndarray]:
    """Spacing RMSPE of every lane (row i of ``p``, acting ``delay[i]`` steps late), block by
    block: ``runs`` gives each consecutive block's (start, end, lanes), in order of (start,
    end). A run covers samples start..end-1 of ``ep``: the step of
    :func:`~service.irl.episode.simulate`, its lanes reset to the observed state at its start
    and, like :class:`~service.irl.episode.ObservationDelay`, perceiving that state until their
    delay has passed."""
    lanes, n = len(p), max(end for _, end, _ in runs)
    sizes = [size for _, _, size in runs]
    edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    first = np.repeat([start for start, _, _ in runs], sizes)
    par = {k: p[:, i] for i, k in enumerate(NAMES)}
    vl = np.asarray(ep.leader_speed[:n], float)
    leader_step = leader_step_speeds(np.asarray(ep.leader_speed, float), leader_motion)
    # Only lanes lo..m-1 are stepped, each exactly as in a loop of its own: m grows as runs
    # begin (in order of their starts), lo as the leading runs end (a lane behind a run that
    # is still going keeps being stepped, unscored: the loop's cost is mostly per step).
    events = {start for start, _, _ in runs} | {end for _, end, _ in runs}
    begun = ended = lo = m = 0
    s, v = np.empty(0), np.empty(0)
    out_s = np.empty((lanes, n))
    out_v = np.empty((lanes, n)) if delay.any() else None
    flat_s, flat_v = out_s.reshape(-1), (out_s if out_v is None else out_v).reshape(-1)
    row = np.arange(lanes) * n
    active: dict[str, np.ndarray] = {}
    with np.errstate(all="ignore"):
        for k in range(runs[0][0], n):
            if k in events:
                while begun < len(runs) and runs[begun][0] == k:
                    begun += 1
                while ended < begun and runs[ended][1] <= k:
                    ended += 1
                new_lo, m = int(edges[ended]), int(edges[begun])
                s = np.concatenate([s[new_lo - lo :], np.full(m - lo - len(s), ep.gap[k])])
                v = np.concatenate([v[new_lo - lo :], np.full(m - lo - len(v), ep.speed[k])])
                lo = new_lo
                active = {key: x[lo:m] for key, x in par.items()}
                late_m, first_m, row_m = delay[lo:m], first[lo:m], row[lo:m]
            out_s[lo:m, k] = s
            if out_v is None:
                acc = idm_accel(s, v, vl[k], active, max_decel)
            else:
                out_v[lo:m, k] = v
                seen = np.maximum(k - late_m, first_m)
                at = row_m + seen
                acc = idm_accel(flat_s.take(at), flat_v.take(at), vl.take(seen), active, max_decel)
            # fmax maps a NaN (a candidate that broke down) to full braking, as the scoring
            # loop does, without a pass of its own
            acc = np.minimum(np.fmax(acc, -max_decel), max_accel)
            vn = np.maximum(0.0, v + acc * ep.dt)
            s = s + (leader_step[k] - 0.5 * (v + vn)) * ep.dt
            v = vn
    out = []
    for (start, end, _), a, b in zip(runs, edges[:-1], edges[1:], strict=True):
        sim, obs = out_s[a:b, start:end], ep.gap[start:end]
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
