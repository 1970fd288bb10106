"""The Intelligent Driver Model, once: its acceleration (numpy and torch), the closed-loop
spacing errors of a population of parameter sets, and the calibration search.

GBIRL's intent, the IDM baselines, the controller artifact and the benchmarks all call these
functions, so the formula a controller is trained with is the one it is scored and served with.
"""

from __future__ import annotations

import logging
import sys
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
    par["two_sqrt_ab"] = 2 * np.sqrt(par["a"] * par["b"])  # per lane, not per step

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
    time ``delays_s[i]``, all in one closed loop (:class:`RunPlan`: the loop's cost is mostly
    per step, so one loop for every delay, restart and episode is several times cheaper than
    one each)."""
    plan = RunPlan([episodes] * len(populations), delays_s, restarts, restart_min_s)
    return plan.errors(populations, max_accel, max_decel, leader_motion)


@dataclass(frozen=True)
class _Run:
    """One closed-loop run of a dataset: on ``episode`` from sample ``start`` to ``end``."""

    episode: Episode
    start: int
    end: int
    delay: int


# The most (lane, step) cells one loop keeps a trajectory for (per state: 64 MB of float64);
# more runs than that are scored in several loops.
MAX_LOOP_CELLS = 1 << 23


class RunPlan:
    """Which closed-loop runs score population i on ``datasets[i]`` (acting ``delays_s[i]``
    late): every episode from its start and from its restarts. All runs are stepped in one
    loop (several past :data:`MAX_LOOP_CELLS`), aligned at their starts (the loop's cost is
    mostly per step, not per lane), so a
    search over many demonstrations, or many searches on prefixes of one demonstration (a
    population's samples and check), pay for one loop over the longest run instead of one per
    run; every error is bit for bit the one a loop of its own gives.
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
        self.runs: list[list[_Run]] = [
            [
                _Run(ep, q, len(ep), delay_steps(delay, ep.dt))
                for ep in episodes
                for q in restart_points(len(ep), ep.dt, restarts, restart_min_s)
            ]
            for episodes, delay in zip(datasets, delays_s, strict=True)
        ]
        # (dataset, run) pairs, shortest run first, so the lanes of ended runs lead and drop out
        self.order = sorted(
            ((i, r) for i, runs in enumerate(self.runs) for r in range(len(runs))),
            key=lambda ir: self.runs[ir[0]][ir[1]].end - self.runs[ir[0]][ir[1]].start,
        )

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
        run_errors: dict[tuple[int, int], np.ndarray] = {}
        for chunk in _loops(self.order, [len(p) for p in pops], self.runs):
            found = _aligned_runs(
                np.concatenate([pops[i] for i, _ in chunk]),
                [(self.runs[i][r], len(pops[i])) for i, r in chunk],
                max_accel,
                max_decel,
                leader_motion,
            )
            run_errors.update(zip(chunk, found, strict=True))
        out = []
        for i, (p, runs) in enumerate(zip(pops, self.runs, strict=True)):
            err = np.zeros(len(p))
            for r in range(len(runs)):  # in the runs' own order, as a loop of their own sums
                err += run_errors[(i, r)]
            out.append(err / max(len(runs), 1))
        return out


def _loops(
    blocks: list[tuple[int, int]], sizes: Sequence[int], runs: Sequence[Sequence[_Run]]
) -> list[list[tuple[int, int]]]:
    """``blocks`` (shortest run first) cut into consecutive loops of at most
    :data:`MAX_LOOP_CELLS` cells (a single run larger than that has a loop of its own)."""
    loops: list[list[tuple[int, int]]] = []
    lanes = 0
    for i, r in blocks:
        run = runs[i][r]
        if loops and (lanes + sizes[i]) * (run.end - run.start) <= MAX_LOOP_CELLS:
            loops[-1].append((i, r))
            lanes += sizes[i]
        else:
            loops.append([(i, r)])
            lanes = sizes[i]
    return loops


# From how many lane-steps a loop is run compiled (service.irl.loop_kernel) rather than in
# numpy. Per lane-step the kernel costs about 8 ns (10 with a delay), numpy's loop 120 ns on
# 200 lanes, 20 ns on 3,000 and 13-25 ns on 20,000 (docs/benchmarks.md); numba's import and its
# cached code cost a process about a second once, which the searches on a minute of data would
# not earn back (a 5-minute demonstration's are 0.6-2 M lane-steps a loop, a minute's 0.1-0.3 M).
COMPILED_LOOP_CELLS = 500_000
log = logging.getLogger(__name__)


def closed_loop_lanes_of(cells: int) -> Callable[..., None]:
    """The closed loop for a loop of ``cells`` lane-steps: compiled for large loops, numpy's
    for small ones; both the same arithmetic, bit for bit (tests/unit/irl/test_loop_kernel.py).
    Where the compiled loop cannot run (numba missing or refusing this numpy, a damaged cache)
    numpy's serves, with a warning once: a fit must not fail for its speed."""
    if cells < COMPILED_LOOP_CELLS or _compiled_failed:
        return numpy_lanes
    return _compiled_or_numpy


_compiled_failed: list[str] = []  # the first failure's message, once it has happened


def compiled_loops_failed() -> bool:
    """Whether a compiled loop (any of service.irl.loop_kernel's) has failed in this process:
    numba, its cache or this numpy would fail every kernel alike, so numpy's loops serve from
    then on."""
    return bool(_compiled_failed)


def compiled_loops_loaded() -> bool:
    """Whether this process has loaded the compiled loops (numba's import, about a second,
    is paid): from then on even a loop too short to pay for that by itself runs compiled."""
    return "service.irl.loop_kernel" in sys.modules


def compiled_loop_failed(name: str, exc: Exception) -> None:
    """Note that the compiled ``name`` loop failed (a warning the first time only)."""
    if not _compiled_failed:
        log.warning("the compiled %s loop failed (%s); numpy's loop serves instead", name, exc)
    _compiled_failed.append(str(exc))


def _compiled_or_numpy(*args: Any) -> None:
    """The compiled loop, or :func:`numpy_lanes` on the same arguments if it fails (it writes
    every output it reads, so a failed attempt leaves nothing behind)."""
    try:
        from .loop_kernel import closed_loop_lanes  # numba, imported on a large loop's first use

        closed_loop_lanes(*args)
    except Exception as exc:  # noqa: BLE001 - any failure of the compiler or its cache
        compiled_loop_failed("IDM", exc)
        numpy_lanes(*args)


def numpy_lanes(
    out_s: np.ndarray,
    out_v: np.ndarray,
    s_start: np.ndarray,
    v_start: np.ndarray,
    v0: np.ndarray,
    T: np.ndarray,
    s0: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    two_sqrt_ab: np.ndarray,
    vl: np.ndarray,
    vl_step: np.ndarray,
    block: np.ndarray,
    late: np.ndarray,
    dt: np.ndarray,
    first_lane: np.ndarray,
    max_accel: float,
    max_decel: float,
) -> None:
    """:func:`service.irl.loop_kernel.closed_loop_lanes` in numpy: each step over every lane
    of the runs that have not ended, one array operation at a time."""
    steps, lanes = out_s.shape
    delayed = out_v.shape[0] > 0
    par = {"v0": v0, "T": T, "s0": s0, "a": a, "b": b, "two_sqrt_ab": two_sqrt_ab}
    flat_s, flat_v = out_s.reshape(-1), out_v.reshape(-1)
    lane = np.arange(lanes)
    s, v, lo = s_start, v_start, 0
    active, lane_dt, late_a, lane_a, block_a = par, dt, late, lane, block
    with np.errstate(all="ignore"):
        for k in range(steps):
            if first_lane[k] != lo:  # the lanes of runs that ended drop out
                new_lo = int(first_lane[k])
                s, v = s[new_lo - lo :], v[new_lo - lo :]
                lo = new_lo
                active = {key: x[lo:] for key, x in par.items()}
                lane_dt, late_a, lane_a, block_a = dt[lo:], late[lo:], lane[lo:], block[lo:]
            lead = vl_step[k].take(block_a)
            out_s[k, lo:] = s
            if not delayed:
                acc = idm_accel(s, v, vl[k].take(block_a), active, max_decel)
            else:
                out_v[k, lo:] = v
                seen = np.maximum(k - late_a, 0)
                at = seen * lanes + lane_a
                seen_vl = vl.reshape(-1).take(seen * vl.shape[1] + block_a)
                acc = idm_accel(flat_s.take(at), flat_v.take(at), seen_vl, active, max_decel)
            # fmax maps a NaN (a candidate that broke down) to full braking without a pass of
            # its own, as the scoring loop does
            acc = np.minimum(np.fmax(acc, -max_decel), max_accel)
            vn = np.maximum(0.0, v + acc * lane_dt)
            s = s + (lead - 0.5 * (v + vn)) * lane_dt
            v = vn


def _aligned_runs(
    p: np.ndarray,
    blocks: Sequence[tuple[_Run, int]],
    max_accel: float,
    max_decel: float,
    leader_motion: LeaderMotion,
) -> list[np.ndarray]:
    """Spacing RMSPE of every lane (row i of ``p``), block by block: ``blocks`` gives each
    consecutive block's run and its number of lanes, shortest run first. Every run is stepped
    from its own start at step 0 of the loop: the step of
    :func:`~service.irl.episode.simulate`, its lanes reset to the observed state at its start
    and, like :class:`~service.irl.episode.ObservationDelay`, perceiving that state until their
    delay has passed."""
    runs = [run for run, _ in blocks]
    sizes = [size for _, size in blocks]
    lengths = [run.end - run.start for run in runs]
    edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    lanes, steps = int(edges[-1]), max(lengths)
    # per run, the leader over its steps (held after its end, where no output is scored)
    vl = np.empty((steps, len(runs)))
    vl_step = np.empty((steps, len(runs)))
    for j, (run, n) in enumerate(zip(runs, lengths, strict=True)):
        full = np.asarray(run.episode.leader_speed, float)
        vl[:n, j], vl[n:, j] = full[run.start : run.end], full[run.end - 1]
        ahead = leader_step_speeds(full, leader_motion)[run.start : run.end]
        vl_step[:n, j], vl_step[n:, j] = ahead, ahead[-1]
    block = np.repeat(np.arange(len(runs)), sizes)
    late = np.repeat([run.delay for run in runs], sizes).astype(np.int64)
    lane_dt = np.repeat([float(run.episode.dt) for run in runs], sizes)
    # where each step's lanes start: lanes of runs that ended are not stepped any more
    ended_at = np.searchsorted(np.asarray(lengths), np.arange(steps), side="right")
    first_lane = edges[ended_at].astype(np.int64)
    s_start = np.repeat([run.episode.gap[run.start] for run in runs], sizes).astype(float)
    v_start = np.repeat([run.episode.speed[run.start] for run in runs], sizes).astype(float)
    # step-major, so that a step's states are one contiguous row
    out_s = np.empty((steps, lanes))
    out_v = np.empty((steps, lanes)) if late.any() else np.empty((0, lanes))
    v0, T, s0, a, b = (np.ascontiguousarray(p[:, i], dtype=float) for i in range(len(NAMES)))
    closed_loop_lanes_of(lanes * steps)(
        out_s, out_v, s_start, v_start, v0, T, s0, a, b, 2 * np.sqrt(a * b), vl, vl_step, block,
        late, lane_dt, first_lane, float(max_accel), float(max_decel),
    )  # fmt: skip
    out = []
    for run, n, a, b in zip(runs, lengths, edges[:-1], edges[1:], strict=True):
        # each lane's run contiguous again, so that its sum is a loop of its own's
        sim = np.ascontiguousarray(out_s[:n, a:b].T)
        obs = run.episode.gap[run.start : run.end]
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
    box: tuple[np.ndarray, np.ndarray] = (LO, HI),
) -> list[tuple[np.ndarray, float]]:
    """Independent :func:`cross_entropy_search` es in lockstep, search i drawing from
    ``rngs[i]``: ``errors`` scores all their populations at once (one closed loop for all).
    ``box`` (lower and upper bounds, one per parameter) is the IDM box unless another model's
    parameters are searched."""
    lo, hi = box
    mus = [(lo + hi) / 2 for _ in rngs]
    sds = [(hi - lo) / 3 for _ in rngs]
    ps = [mu[None, :] for mu in mus]
    errs = [np.full(1, np.inf) for _ in rngs]
    for it in range(iterations):
        ps = [
            np.clip(mu + sd * rng.standard_normal((population, len(lo))), lo, hi)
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
