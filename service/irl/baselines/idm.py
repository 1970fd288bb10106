"""IDM baselines: calibrated per driver on closed-loop spacing, and textbook defaults.

The calibration is the reference protocol's cross-entropy search: same bounds, same spacing
RMSPE from the start of the calibration data, same closed loop (but with the leader moving
ballistically, as in SUMO and the recorded gaps), same budget (25
iterations of 192 candidates, 20 elite) and the same estimate (the best of the final
population). A larger budget with elitism was tried and validated worse (docs/irl.md).
Independent restarts (``search_restarts``) keep the best calibration fit. Several episodes of
one driver are fitted jointly (mean RMSPE). The model itself and the search are in
:mod:`service.irl.idm`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np

from ..artifact import Controller
from ..config import IDMConfig, IDMDefaultConfig
from ..episode import Episode
from ..idm import (
    HI,
    IDM_DEFAULT,
    LO,
    NAMES,
    TEXTBOOK_PRIOR,
    UNITS,
    IDMPrior,
    RunPlan,
    cross_entropy_search,
    cross_entropy_searches,
    idm_spacing_errors,
    parameter_rows,
    prior_penalty,
)
from ..types import FitResult, ProgressEvent, ProgressFn

# Re-exported: callers outside the library name the model's constants through the baseline.
__all__ = [
    "HI",
    "IDM_DEFAULT",
    "LO",
    "NAMES",
    "UNITS",
    "calibrate_by_delay",
    "calibrate_by_prior",
    "calibrate_each",
    "textbook_prior",
    "cross_entropy_search",
    "fit_idm",
    "fit_idm_default",
    "idm_spacing_errors",
    "prior_penalty",
]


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


def fit_idm(
    episodes: Sequence[Episode],
    cfg: IDMConfig | None = None,
    *,
    progress: ProgressFn | None = None,
) -> FitResult:
    """IDM calibrated on ``episodes`` jointly (closed-loop spacing, cross-entropy search)."""
    cfg = cfg or IDMConfig()
    t0 = time.perf_counter()
    ((par, best_e, hist),) = calibrate_by_delay(episodes, cfg, [cfg.reaction_delay_s], progress)
    ctrl = _controller("idm", par, cfg)
    return FitResult(
        controller=ctrl,
        metrics={"calibration_spacing_rmspe": float(best_e), "seconds": time.perf_counter() - t0},
        history={"loss": hist, "theta": [par]},
    )


def textbook_prior(strength: float, per_s: float | None, episodes: Sequence[Episode]) -> IDMPrior:
    """The textbook prior at ``strength``; with ``per_s``, that strength is for ``per_s``
    seconds of data and falls in proportion to the episodes' length (the data's evidence grows
    with their length, a prior's does not)."""
    if per_s is not None:
        strength *= per_s / sum(len(ep) * float(ep.dt) for ep in episodes)
    return dataclasses.replace(TEXTBOOK_PRIOR, strength=strength)


def config_prior(cfg: IDMConfig, episodes: Sequence[Episode]) -> IDMPrior | None:
    """The prior ``cfg`` asks for on ``episodes`` (None: no prior)."""
    if not cfg.prior_strength:
        return None
    return textbook_prior(cfg.prior_strength, cfg.prior_per_s, episodes)


def calibrate_by_delay(
    episodes: Sequence[Episode],
    cfg: IDMConfig,
    delays_s: Sequence[float],
    progress: ProgressFn | None = None,
    prior: IDMPrior | None = None,
) -> list[tuple[dict[str, float], float, list[float]]]:
    """:func:`fit_idm`'s search once per reaction time in ``delays_s`` (``cfg``'s own delay
    aside), each exactly as alone (its own random stream from ``cfg.seed``), all in lockstep
    so that one closed loop scores every search's candidates. Per delay: the parameters, their
    calibration error and the best error of each iteration.

    ``prior`` (with its own strength) replaces the config's textbook prior: GBIRL's intent
    passes the textbook prior combined with a population model's prediction for this driver
    (:meth:`~service.irl.idm.IDMPrior.combined`)."""
    if prior is None:
        prior = config_prior(cfg, episodes)
    return _lockstep_searches(
        [episodes] * len(delays_s), cfg, delays_s, [prior] * len(delays_s), progress
    )


def calibrate_by_prior(
    episodes: Sequence[Episode], cfg: IDMConfig, priors: Sequence[IDMPrior | None]
) -> list[tuple[dict[str, float], float, list[float]]]:
    """:func:`calibrate_by_delay` without a delay, once under each of ``priors`` (None: no
    prior), in lockstep: each search exactly as alone, one closed loop for all (a population's
    check compares several priors on the same short demonstration, where a search's fixed
    cost outweighs its loop's)."""
    return _lockstep_searches([episodes] * len(priors), cfg, [0.0] * len(priors), priors, None)


def calibrate_each(
    datasets: Sequence[Sequence[Episode]],
    cfg: IDMConfig,
    priors: Sequence[IDMPrior | None] | None = None,
) -> list[tuple[dict[str, float], float, list[float]]]:
    """:func:`calibrate_by_delay` without a delay, once on each of ``datasets`` (under
    ``priors[i]``; by default the config's own prior), in lockstep: each search exactly as
    alone, one closed loop for all (a population's samples calibrate every prefix of many
    demonstrations and all of each; its check, every first part and its first seconds)."""
    if priors is None:
        priors = [config_prior(cfg, d) for d in datasets]
    if len(priors) != len(datasets):
        raise ValueError("one prior per dataset")
    return _lockstep_searches(datasets, cfg, [0.0] * len(datasets), priors, None)


def calibrate_searches(
    datasets: Sequence[Sequence[Episode]],
    cfg: IDMConfig,
    delays_s: Sequence[float],
    priors: Sequence[IDMPrior | None],
    progress: ProgressFn | None = None,
) -> list[tuple[dict[str, float], float, list[float]]]:
    """The general case of the calibrations above: one search per (dataset, reaction time,
    prior), each exactly as alone, all in lockstep (GBIRL's intents per delay and per prior
    strength)."""
    if not len(datasets) == len(delays_s) == len(priors):
        raise ValueError("one reaction time and one prior per dataset")
    return _lockstep_searches(datasets, cfg, delays_s, priors, progress)


def _lockstep_searches(
    datasets: Sequence[Sequence[Episode]],
    cfg: IDMConfig,
    delays_s: Sequence[float],
    priors: Sequence[IDMPrior | None],
    progress: ProgressFn | None,
) -> list[tuple[dict[str, float], float, list[float]]]:
    """One cross-entropy search per (dataset, delay, prior), each from ``cfg.seed``, in
    lockstep (one :class:`~service.irl.idm.RunPlan` for all)."""
    plan = RunPlan(datasets, delays_s, cfg.restarts, cfg.restart_min_s)
    rngs = [np.random.default_rng(cfg.seed) for _ in delays_s]
    best: list[tuple[dict[str, float], float]] = [({}, np.inf) for _ in delays_s]
    hist: list[list[float]] = [[] for _ in delays_s]
    total = cfg.search_restarts * cfg.iterations

    def penalised(e: np.ndarray, p: np.ndarray, prior: IDMPrior | None) -> np.ndarray:
        if prior is None or not prior.strength:
            return e
        if cfg.prior_form == "relative":
            return e * np.exp(prior.strength * prior.penalty(p))
        return e + prior.strength * prior.penalty(p)

    def errors(ps: list[np.ndarray]) -> list[np.ndarray]:
        errs = plan.errors(ps, cfg.max_accel, cfg.max_decel, cfg.leader_motion)
        return [penalised(e, p, pr) for e, p, pr in zip(errs, ps, priors, strict=True)]

    for r in range(cfg.search_restarts):

        def on_iteration(it: int, errs: list[float], r: int = r) -> None:
            for h, e in zip(hist, errs, strict=True):
                h.append(e)
            if progress is not None and it % 5 == 0:
                done = (r * cfg.iterations + it + 1) / total
                progress(ProgressEvent("calibrate", done, it, min(errs)))

        found = cross_entropy_searches(
            errors,
            rngs,
            iterations=cfg.iterations,
            population=cfg.population,
            elite=cfg.elite,
            on_iteration=on_iteration,
        )
        for i, (p, e) in enumerate(found):
            if e < best[i][1]:
                best[i] = (dict(zip(NAMES, map(float, p), strict=True)), e)
    return [(par, e, h) for (par, e), h in zip(best, hist, strict=True)]


def fit_idm_default(
    episodes: Sequence[Episode],
    cfg: IDMDefaultConfig | None = None,
    *,
    progress: ProgressFn | None = None,
) -> FitResult:
    """IDM with the config's (textbook) parameters, scored on ``episodes`` if any."""
    cfg = cfg or IDMDefaultConfig()
    par = {k: float(getattr(cfg, k)) for k in NAMES}
    ctrl = _controller("idm_default", par, cfg)
    err = (
        float(idm_spacing_errors(parameter_rows([par]), episodes, cfg.max_accel, cfg.max_decel)[0])
        if episodes
        else float("nan")
    )
    return FitResult(
        controller=ctrl,
        metrics={"calibration_spacing_rmspe": err, "seconds": 0.0},
        history={"loss": [], "theta": [par]},
    )
