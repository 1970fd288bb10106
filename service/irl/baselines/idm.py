"""IDM baselines: calibrated per driver on closed-loop spacing, and textbook defaults.

The calibration is the reference protocol's cross-entropy search (same bounds, same spacing
RMSPE from the start of the calibration data, same Euler closed loop) with a larger budget and
independent restarts, keeping the best calibration fit -- so it is never weaker than the
reference script on the same episodes. Several episodes of one driver are fitted jointly
(mean RMSPE).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from ..artifact import Controller, idm_accel
from ..config import IDMConfig, IDMDefaultConfig
from ..episode import Episode, simulate

NAMES = ("v0", "T", "s0", "a", "b")
UNITS = ("m/s", "s", "m", "m/s^2", "m/s^2")
LO = np.array([5, 0.3, 0.5, 0.2, 0.3])
HI = np.array([40, 3.5, 6, 4, 5])
IDM_DEFAULT = {"v0": 33.3, "T": 1.5, "s0": 2.0, "a": 1.0, "b": 1.5}


def _population_policy(p: np.ndarray, max_decel: float):  # type: ignore[no-untyped-def]
    par = {k: p[:, i] for i, k in enumerate(NAMES)}

    def pol(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        return idm_accel(s, v, vl, par, max_decel)

    return pol


def idm_spacing_errors(
    p: np.ndarray, episodes: Sequence[Episode], max_accel: float, max_decel: float
) -> np.ndarray:
    err = np.zeros(len(p))
    for ep in episodes:
        sim = simulate(
            _population_policy(p, max_decel),
            ep.leader_speed,
            v0=np.full(len(p), ep.speed[0]),
            s0=ep.gap[0],
            dt=ep.dt,
            max_accel=max_accel,
            max_decel=max_decel,
        )["gap"]
        err += np.sqrt(((sim - ep.gap) ** 2).sum(1) / (ep.gap**2).sum())
    return err / len(episodes)


def _controller(
    algorithm: str, p: dict[str, float], cfg: IDMConfig | IDMDefaultConfig
) -> Controller:
    return Controller(
        algorithm=algorithm,
        kind="idm",
        parameters={
            k: {"value": float(p[k]), "unit": u} for k, u in zip(NAMES, UNITS, strict=True)
        },
        meta={
            "free_road": {"s0": p["s0"], "T": p["T"], "v_free": p["v0"]},
            "config": cfg.model_dump(),
        },
        limits={"max_accel": cfg.max_accel, "max_decel": cfg.max_decel},
    )


def fit_idm(episodes: Sequence[Episode], cfg: IDMConfig | None = None, progress=None):  # type: ignore[no-untyped-def]
    from ..gbirl import FitResult, ProgressEvent

    cfg = cfg or IDMConfig()
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    best_p, best_e = None, np.inf
    hist: list[float] = []
    total = cfg.search_restarts * cfg.iterations
    for r in range(cfg.search_restarts):
        mu, sd = (LO + HI) / 2, (HI - LO) / 3
        for it in range(cfg.iterations):
            p = np.clip(mu + sd * rng.standard_normal((cfg.population, 5)), LO, HI)
            if best_p is not None:
                p[0] = best_p  # elitism across iterations and restarts: never lose the best
            err = idm_spacing_errors(p, episodes, cfg.max_accel, cfg.max_decel)
            err = np.where(np.isfinite(err), err, np.inf)
            elite = p[np.argsort(err)[: cfg.elite]]
            mu, sd = elite.mean(0), elite.std(0) + 1e-3
            k = int(np.argmin(err))
            if err[k] < best_e:
                best_e, best_p = float(err[k]), p[k].copy()
            hist.append(best_e)
            if progress is not None and it % 5 == 0:
                progress(
                    ProgressEvent("calibrate", (r * cfg.iterations + it + 1) / total, it, best_e)
                )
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
