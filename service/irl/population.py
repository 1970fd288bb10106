"""The population model: what many drivers' fits say about a new driver's IDM intent.

The thesis's IRL side is a parameter network, a map from an expert demonstration to the
reward's parameters trained across demonstrations (thesis Sections 3.1-3.2, Figures 3 and 5).
Persona's version is deliberately small, because the data are: a ridge regression from a
dozen summary statistics of a demonstration (and the IDM calibrated on it alone) to the IDM
that the driver's *whole* data pin down, learned on other drivers. Its prediction is the centre
of a Gaussian prior on the new driver's intent and its residual spread the prior's width
(empirical Bayes: the population's own scatter around the prediction); the prior's weight
falls as the driver's own data grow, so a driver with a long recording is hardly pulled.

Why the target is the fit on all of a training driver's data, and the features come from its
first part only: that is exactly the gap a new driver's fit has to bridge (a short
calibration part must say what later data would show), so the regression learns how a
driver's behaviour in a little data relates to their behaviour in more.

Everything here is numpy and JSON: a population model is a small artifact that a service
stores per account, ships as a default, and applies in milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .baselines.idm import calibrate_by_delay
from .config import GBIRLConfig, IDMConfig, IntentPrior
from .episode import Episode
from .gbirl.problem import intent_idm_config
from .idm import HI, LO, NAMES, IDMPrior

VERSION = 1
STATISTICS = (
    "speed_mean",
    "speed_std",
    "log_gap_mean",
    "gap_cv",
    "log_time_gap_median",
    "abs_accel_mean",
    "accel_std",
    "relative_speed_std",
    "accel_relative_speed_corr",
    "log_gap_p10",
    "stopped_fraction",
    "accel_p05",
    "accel_p95",
)
FEATURES = STATISTICS + tuple(f"log_calibrated_{k}" for k in NAMES)
# The prior's weight is `strength * REFERENCE_SECONDS / seconds of the driver's data`: the
# spacing RMSPE it is added to is a mean, so without this a long recording would be pulled as
# hard as a short one.
REFERENCE_SECONDS = 60.0
# Below this residual spread (log units) a prior would pin a parameter the data cannot.
MIN_SCALE = 0.05
MIN_DRIVERS = 3
# Chosen by grouped (driver-held-out) cross-validation inside the shared real files'
# calibration parts (`persona bench population`; docs/irl.md has the table).
DEFAULT_RIDGE = 1.0
DEFAULT_STRENGTH = 0.003


def population_idm_config(cfg: GBIRLConfig | None = None) -> IDMConfig:
    """The IDM calibration a population's samples use: GBIRL's intent's own (its loop, its
    limits, its seed), without a prior, so the prediction lands where the intent searches."""
    return intent_idm_config(cfg or GBIRLConfig()).model_copy(update={"prior_strength": 0.0})


class PopulationError(ValueError):
    """A population model cannot be fitted or read (too few drivers, a malformed artifact)."""


def summary_statistics(episodes: Sequence[Episode]) -> np.ndarray:
    """The statistics of :data:`STATISTICS` over the episodes' samples together."""
    v = np.concatenate([ep.speed for ep in episodes])
    s = np.concatenate([ep.gap for ep in episodes])
    vl = np.concatenate([ep.leader_speed for ep in episodes])
    a = np.concatenate([ep.accel for ep in episodes])
    moving = v > 1.0
    # a driver who never moves has no time gap: 3 s, a typical value, keeps the row usable
    time_gap = float(np.median(s[moving] / v[moving])) if moving.sum() > 10 else 3.0
    dv = vl - v
    corr = float(np.corrcoef(a, dv)[0, 1]) if a.std() > 0 and dv.std() > 0 else 0.0
    return np.array(
        [
            v.mean(),
            v.std(),
            math.log(s.mean()),
            s.std() / s.mean(),
            math.log(max(time_gap, 0.05)),
            np.abs(a).mean(),
            a.std(),
            dv.std(),
            corr,
            math.log(max(float(np.percentile(s, 10)), 0.1)),
            (v < 0.5).mean(),
            np.percentile(a, 5),
            np.percentile(a, 95),
        ],
        dtype=float,
    )


def _log_calibrated(episodes: Sequence[Episode], idm: IDMConfig) -> np.ndarray:
    """ln of the prior-free IDM calibrated on ``episodes`` (the config's loop and limits)."""
    ((par, _, _),) = calibrate_by_delay(
        episodes, idm.model_copy(update={"prior_strength": 0.0}), [0.0]
    )
    return np.log([par[k] for k in NAMES])


def driver_features(episodes: Sequence[Episode], idm: IDMConfig) -> np.ndarray:
    """The regression's input for one driver's data: statistics and own calibrated IDM."""
    return np.concatenate([summary_statistics(episodes), _log_calibrated(episodes, idm)])


def data_seconds(episodes: Sequence[Episode]) -> float:
    """Seconds of data in ``episodes``."""
    return float(sum(len(ep) * ep.dt for ep in episodes))


def as_intent_prior(prior: IDMPrior, source: str = "") -> IntentPrior:
    """An :class:`IDMPrior` as GBIRL's config takes it (centre inside the search box)."""
    centre = np.clip(np.exp(prior.centre), LO, HI)
    return IntentPrior(
        centre=dict(zip(NAMES, map(float, centre), strict=True)),
        scale=dict(zip(NAMES, map(float, np.clip(prior.scale, 0.01, 5.0)), strict=True)),
        strength=min(prior.strength, 10.0),
        source=source,
    )


@dataclass(frozen=True)
class DriverSample:
    """What one demonstration (or one driver's pooled data) contributes: features of the first
    part of the data, and the (log) IDM calibrated on all of it."""

    driver: str
    features: np.ndarray
    target: np.ndarray
    seconds: float


def driver_sample(
    driver: str, episodes: Sequence[Episode], idm: IDMConfig, first_fraction: float = 0.7
) -> DriverSample:
    """A training sample from one driver's episodes (two IDM calibrations)."""
    firsts = [ep.split(first_fraction)[0] for ep in episodes]
    return DriverSample(
        driver=driver,
        features=driver_features(firsts, idm),
        target=_log_calibrated(episodes, idm),
        seconds=data_seconds(firsts),
    )


@dataclass(frozen=True)
class PopulationModel:
    """A fitted population: the regression, the population's spread, and their provenance."""

    feature_mean: np.ndarray
    feature_scale: np.ndarray
    intercept: np.ndarray  # the population mean of the (log) targets
    coef: np.ndarray  # (features, 5) on standardised features
    residual_scale: np.ndarray  # per parameter, log units: the prior's width
    target_cov: np.ndarray  # the population's covariance of the log targets (5 x 5)
    drivers: int
    ridge: float
    strength: float
    idm: dict[str, Any]  # the IDMConfig the samples were calibrated with
    meta: dict[str, Any] = field(default_factory=dict)

    def predict(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The predicted log IDM parameters of a driver with ``features``, and their width."""
        z = (np.asarray(features, float) - self.feature_mean) / self.feature_scale
        return self.intercept + z @ self.coef, self.residual_scale

    def prior(self, features: np.ndarray, seconds: float) -> IDMPrior:
        """The prior on a driver's intent from their features and how much data they have."""
        centre, scale = self.predict(features)
        weight = self.strength * REFERENCE_SECONDS / max(seconds, 1.0)
        return IDMPrior(centre=centre, scale=scale, strength=float(weight))

    def prior_for(self, episodes: Sequence[Episode]) -> IDMPrior:
        """:meth:`prior` for these episodes (one prior-free IDM calibration on them)."""
        idm = IDMConfig.model_validate(self.idm)
        return self.prior(driver_features(episodes, idm), data_seconds(episodes))

    def intent_prior(self, episodes: Sequence[Episode], source: str = "") -> IntentPrior:
        """:meth:`prior_for` these episodes as GBIRL's config takes it."""
        return as_intent_prior(self.prior_for(episodes), source)

    def to_dict(self) -> dict[str, Any]:
        """The JSON artifact."""
        return {
            "version": VERSION,
            "kind": "idm_intent_ridge",
            "features": list(FEATURES),
            "targets": [f"log_{k}" for k in NAMES],
            "feature_mean": self.feature_mean.tolist(),
            "feature_scale": self.feature_scale.tolist(),
            "intercept": self.intercept.tolist(),
            "coef": self.coef.tolist(),
            "residual_scale": self.residual_scale.tolist(),
            "target_cov": self.target_cov.tolist(),
            "drivers": self.drivers,
            "ridge": self.ridge,
            "strength": self.strength,
            "reference_seconds": REFERENCE_SECONDS,
            "idm": self.idm,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PopulationModel:
        """Read an artifact written by :meth:`to_dict`, checking every shape and value."""
        if data.get("version") != VERSION or data.get("kind") != "idm_intent_ridge":
            raise PopulationError("not a population model this version of Persona reads")
        if list(data.get("features", [])) != list(FEATURES):
            raise PopulationError("the population model's features differ from this version's")
        nf, nt = len(FEATURES), len(NAMES)
        shapes = {
            "feature_mean": (nf,),
            "feature_scale": (nf,),
            "intercept": (nt,),
            "coef": (nf, nt),
            "residual_scale": (nt,),
            "target_cov": (nt, nt),
        }
        arrays = {}
        for key, shape in shapes.items():
            try:
                arr = np.asarray(data[key], dtype=float)
            except (KeyError, TypeError, ValueError) as e:
                raise PopulationError(f"population model: {key} is missing or not numeric") from e
            if arr.shape != shape or not np.isfinite(arr).all():
                raise PopulationError(f"population model: {key} must be finite, shape {shape}")
            arrays[key] = arr
        if (arrays["feature_scale"] <= 0).any() or (arrays["residual_scale"] <= 0).any():
            raise PopulationError("population model: scales must be positive")
        try:
            idm = IDMConfig.model_validate(data["idm"]).model_dump()
            strength, ridge = float(data["strength"]), float(data["ridge"])
            drivers = int(data["drivers"])
        except (KeyError, TypeError, ValueError) as e:
            raise PopulationError(f"population model: {e}") from e
        if not (0 <= strength <= 100 and ridge >= 0 and drivers >= MIN_DRIVERS):
            raise PopulationError("population model: strength, ridge or drivers out of range")
        return cls(
            **arrays,
            drivers=drivers,
            ridge=ridge,
            strength=strength,
            idm=idm,
            meta=dict(data.get("meta") or {}),
        )


def fit_population(
    samples: Sequence[DriverSample],
    idm: IDMConfig,
    *,
    ridge: float = DEFAULT_RIDGE,
    strength: float = DEFAULT_STRENGTH,
    meta: Mapping[str, Any] | None = None,
) -> PopulationModel:
    """The population model of these samples (one per demonstration: a driver with several
    runs gives several, each a view of how their style shows in a little data)."""
    drivers = {s.driver for s in samples}
    if len(drivers) < MIN_DRIVERS:
        raise PopulationError(
            f"a population model needs at least {MIN_DRIVERS} drivers; got {len(drivers)}"
        )
    X = np.array([s.features for s in samples], dtype=float)
    Y = np.array([s.target for s in samples], dtype=float)
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise PopulationError("a driver's features or fit are not finite")
    mean = X.mean(0)
    scale = X.std(0)
    scale = np.where(scale > 1e-9, scale, 1.0)  # a constant feature carries nothing
    Z = (X - mean) / scale
    intercept = Y.mean(0)
    # (Z'Z + ridge I)^-1 Z': the coefficients and the hat matrix from one solve
    projector = np.linalg.solve(Z.T @ Z + ridge * np.eye(Z.shape[1]), Z.T)
    coef = projector @ (Y - intercept)
    residual = Y - intercept - Z @ coef
    # the residual's spread, corrected for the fit's own degrees of freedom (ridge: fewer
    # than the features), floored so that a tight training set does not pin a parameter
    hat = Z @ projector
    dof = max(len(samples) - float(np.trace(hat)), 1.0)
    residual_scale = np.maximum(np.sqrt((residual**2).sum(0) / dof), MIN_SCALE)
    cov = np.cov(Y.T) if len(samples) > 1 else np.eye(len(NAMES))
    return PopulationModel(
        feature_mean=mean,
        feature_scale=scale,
        intercept=intercept,
        coef=coef,
        residual_scale=residual_scale,
        target_cov=np.atleast_2d(cov),
        drivers=len(drivers),
        ridge=float(ridge),
        strength=float(strength),
        idm=idm.model_dump(),
        meta=dict(meta or {}),
    )
