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
    UNITS,
    cross_entropy_search,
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
        metrics={"calibration_spacing_rmspe": float(best_e), "seconds": time.perf_counter() - t0},
        history={"loss": hist, "theta": [par]},
    )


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
