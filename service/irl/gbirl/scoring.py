"""How candidates are scored on calibration data (closed loop behind the recorded leader,
restarted from observed states), and the blend of a controller with its IDM intent."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..artifact import Controller
from ..basis import CURVATURE_FLOOR, BasisTables, Standardizer, argmin_u
from ..config import GBIRLConfig
from ..episode import Episode, PolicyFn, RunStart, restart_points, safety_cap, simulate_runs
from ..idm import idm_accel
from .policy_loop import LanePolicy, blend_numbers, policy_numbers


def qpolicy_batch(
    tables: BasisTables,
    std: Standardizer,
    Ws: np.ndarray,
    max_accel: float,
    max_decel: float,
    safety: dict[str, float] | None = None,
) -> LanePolicy:
    """Batched policy for a population of weight vectors Ws (P, p), one per closed-loop lane;
    it also carries its numbers for the compiled loop (:mod:`.policy_loop`).

    Every lane's numbers are its own, whatever lanes are beside it: Q's coefficients are
    summed term by term (``selected_sums``), not by a BLAS product whose row sums depend on
    the rows around them, so candidates, copies of them and paths scored together each score
    as alone.
    """
    v_lo = np.array([-max_decel]) / std.u_scale
    v_hi = np.array([max_accel]) / std.u_scale

    def pol(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        z = std.z(np.stack([s, v, vl, ap], axis=-1))
        u = std.u(argmin_u(tables, Ws, z, v_lo, v_hi))[:, 0]
        return u if not safety else safety_cap(s, v, vl, u, **safety)

    numbers = policy_numbers(
        tables,
        std,
        Ws,
        np.arange(len(Ws)),
        float(v_lo[0]),
        float(v_hi[0]),
        CURVATURE_FLOOR,
        safety,
    )
    return LanePolicy(pol, numbers)


# A batched policy for ``copies`` stacked copies of a population (one per closed-loop run).
RepeatedPolicy = Callable[[int], PolicyFn]


def calibration_score(
    tables: BasisTables,
    std: Standardizer,
    Ws: np.ndarray,
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    safety: dict[str, float] | None = None,
    delay: int = 0,
) -> np.ndarray:
    """Mean closed-loop spacing RMSPE per candidate W over runs from observed states.

    Each episode is run from its start and restarted from the observed state at
    1 - tail_fraction of it (rehearsing the evaluation protocol inside the calibration data:
    it prefers candidates that recover from a fresh start over ones that only fit the single
    long run), and at the ``selection_restarts`` points the IDM baseline's objective uses.
    Each candidate scores as it would alone (:func:`qpolicy_batch`).
    """
    Ws = np.atleast_2d(Ws)

    def policy(copies: int) -> PolicyFn:
        lanes = np.tile(Ws, (copies, 1))
        return qpolicy_batch(tables, std, lanes, cfg.max_accel, cfg.max_decel, safety)

    return policy_score(policy, len(Ws), episodes, cfg, delay=delay)


def policy_score(
    policy: RepeatedPolicy,
    population: int,
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    *,
    tail_fraction: float | None = None,
    selection_restarts: int | None = None,
    delay: int = 0,
) -> np.ndarray:
    """:func:`calibration_score` for any batched policy of ``population`` candidates
    (``policy(copies)``: the policy of the population repeated ``copies`` times; ``delay``: its
    reaction time in steps).

    Every run of every episode (of one step length) is a group of lanes of one closed loop;
    each lane's numbers are those of its own loop (:func:`qpolicy_batch`).
    """
    sel = cfg.selection
    tail = sel.tail_fraction if tail_fraction is None else tail_fraction
    extra = sel.selection_restarts if selection_restarts is None else selection_restarts
    runs: list[tuple[float, RunStart, np.ndarray]] = []
    for ep in episodes:
        starts = set(restart_points(len(ep), ep.dt, extra, 60.0))
        m = int((1 - tail) * len(ep))
        if tail > 0 and len(ep) - m > 10:
            starts.add(m)
        pa = ep.prev_accel()
        for q in sorted(starts):
            start = RunStart(ep.leader_speed[q:], ep.gap[q], ep.speed[q], pa[q])
            runs.append((ep.dt, start, ep.gap[q:]))
    # runs of one step length share a loop
    dts = dict.fromkeys(r[0] for r in runs)
    groups = [[i for i, r in enumerate(runs) if r[0] == dt] for dt in dts]
    errors: dict[int, np.ndarray] = {}
    with np.errstate(all="ignore"):
        for group in groups:
            sims = simulate_runs(
                policy(len(group)),
                [runs[i][1] for i in group],
                population,
                dt=runs[group[0]][0],
                max_accel=cfg.max_accel,
                max_decel=cfg.max_decel,
                delay=delay,
            )
            for i, sim in zip(group, sims, strict=True):
                obs = runs[i][2]
                errors[i] = np.sqrt(((sim - obs) ** 2).sum(1) / (obs**2).sum())
    tot = np.zeros(population)
    for i in range(len(runs)):  # summed in the order of the runs, as one loop each would
        tot += np.where(np.isfinite(errors[i]), errors[i], 1e3)
    return tot / max(len(runs), 1)


def blended(controller: Controller, policy_weight: float) -> Controller:
    """The same GBIRL controller with its output blended with its reward's IDM intent."""
    intent = controller.meta["reward"]["intent"]
    meta = {
        **controller.meta,
        "blend": {
            "policy_weight": float(policy_weight),
            "intent": {k: float(intent[k]) for k in ("v0", "T", "s0", "a", "b")},
        },
    }
    return Controller(
        algorithm=controller.algorithm,
        kind=controller.kind,
        parameters=controller.parameters,
        arrays=controller.arrays,
        meta=meta,
        limits=controller.limits,
    )


def blend_policy(controller: Controller, weights: np.ndarray) -> RepeatedPolicy:
    """Batched policy: candidate i blends the (unblended) ``controller``'s output with its
    intent at weight ``weights[i]``. The artifact (:func:`blended`) blends before its collision
    filter, this after it: the two differ only where the filter acts."""
    intent = controller.meta["reward"]["intent"]
    max_decel = controller.limits["max_decel"]

    def policy(copies: int) -> PolicyFn:
        lanes = np.tile(weights, copies)

        def pol(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
            u = controller.act_batch(s, v, vl, ap)  # each lane's action its own, as alone
            return lanes * u + (1.0 - lanes) * idm_accel(s, v, vl, intent, max_decel)

        return LanePolicy(pol, blend_numbers(controller, lanes, intent))

    return policy
