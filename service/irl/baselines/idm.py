"""IDM baselines: calibrated per driver on closed-loop spacing, and textbook defaults.

The calibration is the reference protocol's cross-entropy search: same bounds, same spacing
RMSPE from the start of the calibration data, same closed loop (but with the leader moving
ballistically, as in SUMO and the recorded gaps), same budget (25
iterations of 192 candidates, 20 elite) and the same estimate (the best of the final
population). A larger budget with elitism was tried and validated worse (docs/irl.md).
Independent restarts (``search_restarts``) keep the best calibration fit. Several episodes of
one driver are fitted jointly (mean RMSPE).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from ..artifact import Controller, idm_accel
from ..config import IDMConfig, IDMDefaultConfig
from ..episode import Episode, LeaderMotion, delay_steps, restart_points, simulate

NAMES = ("v0", "T", "s0", "a", "b")
UNITS = ("m/s", "s", "m", "m/s^2", "m/s^2")
LO = np.array([5, 0.3, 0.5, 0.2, 0.3])
HI = np.array([40, 3.5, 6, 4, 5])
IDM_DEFAULT = {"v0": 33.3, "T": 1.5, "s0": 2.0, "a": 1.0, "b": 1.5}
_LOG_DEFAULT = np.log([IDM_DEFAULT[k] for k in NAMES])
_LOG_RANGE = np.log(HI / LO)


def prior_penalty(p: np.ndarray) -> np.ndarray:
    """Squared distance of each candidate row of ``p`` from the textbook parameters, in log
    space and in units of the search box's log-width (so each parameter counts alike; 0 at
    IDM_DEFAULT, at most about 1 per parameter at the box's corners)."""
    return (((np.log(p) - _LOG_DEFAULT) / _LOG_RANGE) ** 2).sum(-1)


def _population_policy(p: np.ndarray, max_decel: float):  # type: ignore[no-untyped-def]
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
                _population_policy(p, max_decel),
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


def _controller(
    algorithm: str, p: dict[str, float], cfg: IDMConfig | IDMDefaultConfig
) -> Controller:
    delay = float(getattr(cfg, "reaction_delay_s", 0.0))
    return Controller(
        algorithm=algorithm,
        kind="idm",
        parameters={
            k: {"value": float(p[k]), "unit": u} for k, u in zip(NAMES, UNITS, strict=True)
        },
        meta={
            "free_road": {"s0": p["s0"], "T": p["T"], "v_free": p["v0"]},
            "config": cfg.model_dump(),
            **({"reaction_delay_s": delay} if delay else {}),
        },
        limits={"max_accel": cfg.max_accel, "max_decel": cfg.max_decel},
    )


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


def fit_idm(episodes: Sequence[Episode], cfg: IDMConfig | None = None, progress=None):  # type: ignore[no-untyped-def]
    from ..gbirl import FitResult, ProgressEvent

    cfg = cfg or IDMConfig()
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    best_p, best_e = None, np.inf
    hist: list[float] = []
    total = cfg.search_restarts * cfg.iterations

    def errors(p: np.ndarray) -> np.ndarray:
        err = idm_spacing_errors(
            p,
            episodes,
            cfg.max_accel,
            cfg.max_decel,
            cfg.restarts,
            cfg.restart_min_s,
            cfg.reaction_delay_s,
        )
        return err + cfg.prior_strength * prior_penalty(p) if cfg.prior_strength else err

    for r in range(cfg.search_restarts):

        def on_iteration(it: int, err: float, r: int = r) -> None:
            hist.append(err)
            if progress is not None and it % 5 == 0:
                done = (r * cfg.iterations + it + 1) / total
                progress(ProgressEvent("calibrate", done, it, err))

        p, e = cross_entropy_search(
            errors,
            rng,
            iterations=cfg.iterations,
            population=cfg.population,
            elite=cfg.elite,
            on_iteration=on_iteration,
        )
        if e < best_e:
            best_e, best_p = e, p
    assert best_p is not None
    par = dict(zip(NAMES, map(float, best_p), strict=True))
    ctrl = _controller("idm", par, cfg)
    return FitResult(
        controller=ctrl,
        metrics={"calibration_spacing_rmspe": best_e, "seconds": time.perf_counter() - t0},
        history={"loss": hist, "theta": [par]},
    )


def fit_idm_default(
    episodes: Sequence[Episode], cfg: IDMDefaultConfig | None = None, progress=None
):  # type: ignore[no-untyped-def]
    from ..gbirl import FitResult

    cfg = cfg or IDMDefaultConfig()
    par = {k: float(getattr(cfg, k)) for k in NAMES}
    ctrl = _controller("idm_default", par, cfg)
    err = (
        float(
            idm_spacing_errors(
                np.array([[par[k] for k in NAMES]]), episodes, cfg.max_accel, cfg.max_decel
            )[0]
        )
        if episodes
        else float("nan")
    )
    return FitResult(
        controller=ctrl,
        metrics={"calibration_spacing_rmspe": err, "seconds": 0.0},
        history={"loss": [], "theta": [par]},
    )
