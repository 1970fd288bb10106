"""Persona's learning library: GBIRL around ADHDP Q-learning, plus baselines.

Pure numpy/torch/scipy: no web stack, no SUMO. Arrays in, controllers out.

Public API::

    ep = Episode.from_columns({"t": ..., "speed": ..., "gap": ..., "leader_speed": ...})
    cfg = make_config("gbirl", {"restarts": 8})       # ValueError / ValidationError if bad
    result = fit("gbirl", [ep], cfg, progress=print)  # FitResult(controller, metrics, history)
    u = result.controller.act(gap=20.0, speed=10.0, leader_speed=11.0)
    blob = result.controller.to_bytes(); Controller.from_bytes(blob)

Errors: bad episodes and configs raise ValueError (pydantic.ValidationError is one);
an unknown algorithm raises ValueError; a foreign or newer artifact raises ValueError.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel

from .artifact import Controller
from .baselines.bc import fit_bc
from .baselines.idm import fit_idm, fit_idm_default
from .config import BCConfig, GBIRLConfig, IDMConfig, IDMDefaultConfig
from .episode import Episode, closed_loop, simulate, spacing_rmspe, speed_rmse
from .gbirl import fit_gbirl
from .types import FitResult, Fitter, ProgressEvent, ProgressFn


@dataclass(frozen=True)
class Algorithm:
    name: str
    config: type[BaseModel]
    fit: Fitter
    description: str


ALGORITHMS: dict[str, Algorithm] = {
    "gbirl": Algorithm(
        "gbirl", GBIRLConfig, fit_gbirl, "Gradient-based IRL around ADHDP Q-learning"
    ),
    "idm": Algorithm("idm", IDMConfig, fit_idm, "IDM calibrated per driver (closed-loop CE)"),
    "idm_default": Algorithm(
        "idm_default", IDMDefaultConfig, fit_idm_default, "IDM with default parameters"
    ),
    "bc": Algorithm("bc", BCConfig, fit_bc, "Behavioural cloning (MLP on acceleration)"),
}


def make_config(algorithm: str, raw: Mapping[str, Any] | BaseModel | None = None) -> BaseModel:
    """Validated config for ``algorithm``; unknown keys or bad ranges raise ValidationError."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose one of {sorted(ALGORITHMS)}")
    cls = ALGORITHMS[algorithm].config
    if isinstance(raw, cls):
        return raw
    if isinstance(raw, BaseModel):
        raw = raw.model_dump()
    return cls.model_validate(dict(raw or {}))


def fit(
    algorithm: str,
    episodes: Sequence[Episode],
    config: Mapping[str, Any] | BaseModel | None = None,
    *,
    progress: ProgressFn | None = None,
) -> FitResult:
    """Fit one driver's controller on ``episodes`` (all of them are training data)."""
    cfg = make_config(algorithm, config)
    eps = list(episodes)
    if not eps and algorithm != "idm_default":
        raise ValueError("fit needs at least one episode")
    for e in eps:
        if not isinstance(e, Episode):
            raise ValueError("episodes must be service.irl.Episode instances")
    return ALGORITHMS[algorithm].fit(eps, cfg, progress=progress)


__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "BCConfig",
    "Controller",
    "Episode",
    "FitResult",
    "Fitter",
    "GBIRLConfig",
    "IDMConfig",
    "IDMDefaultConfig",
    "ProgressEvent",
    "ProgressFn",
    "closed_loop",
    "fit",
    "make_config",
    "simulate",
    "spacing_rmspe",
    "speed_rmse",
]
