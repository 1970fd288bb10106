"""The population model under the honest protocol: every episode is given a prior by a
population model that has never seen its driver (grouped K-fold by driver), and the model's
own choices (ridge, strength) are made by grouped cross-validation inside the calibration parts.

    persona bench population --data FILE.csv [--data FILE2.csv] --json

prints the choice's table: for each (ridge, strength) the median held-out spacing RMSPE of the
IDM intent calibrated under the population prior, on the last fifth of every episode's first
70 % (the benchmark's test parts are never read), next to the same calibration without a prior.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from service.bench.progress import BenchProgress
from service.irl import Episode
from service.irl.baselines.idm import calibrate_by_delay
from service.irl.config import IDMConfig, IntentPrior
from service.irl.idm import NAMES, idm_spacing_errors, parameter_rows
from service.irl.population import (
    DEFAULT_RIDGE,
    DEFAULT_STRENGTH,
    MIN_DRIVERS,
    DriverSample,
    PopulationError,
    PopulationModel,
    as_intent_prior,
    driver_sample,
    fit_population,
    population_idm_config,
)

FOLDS = 5
PROTOCOL = "grouped-kfold-driver"
RIDGES = (1.0, 10.0)
STRENGTHS = (0.001, 0.003, 0.01, 0.03, 0.1)


def driver_folds(drivers: Sequence[str], folds: int = FOLDS, seed: int = 0) -> dict[str, int]:
    """Each driver's fold: the drivers in a seeded random order, dealt round the folds."""
    unique = sorted(set(drivers))
    order = np.random.default_rng(seed).permutation(len(unique))
    return {unique[i]: k % folds for k, i in enumerate(order)}


def checked_folds(drivers: Sequence[str], folds: int = FOLDS, seed: int = 0) -> dict[str, int]:
    """:func:`driver_folds`, refused unless every fold leaves enough drivers to learn from."""
    fold_of = driver_folds(drivers, folds, seed)
    used = set(fold_of.values())
    if min(sum(k != f for k in fold_of.values()) for f in used) < MIN_DRIVERS:
        raise PopulationError(
            f"the grouped protocol needs at least {MIN_DRIVERS} drivers outside every "
            f"fold; these episodes have {len(fold_of)} drivers"
        )
    return fold_of


class GroupedPopulation:
    """One sample per episode (features of its first ``fraction``, target fitted on all of
    it), and per fold a population model of the other folds' drivers only."""

    def __init__(
        self,
        episodes: Sequence[Episode],
        *,
        fraction: float = 0.7,
        folds: int = FOLDS,
        seed: int = 0,
        ridge: float = DEFAULT_RIDGE,
        strength: float = DEFAULT_STRENGTH,
        idm: IDMConfig | None = None,
        progress: BenchProgress | None = None,
    ) -> None:
        self.idm = idm or population_idm_config()
        self.folds, self.seed = folds, seed
        # checked before the samples' minutes of work
        self.fold_of = checked_folds([ep.driver for ep in episodes], folds, seed)
        started = time.perf_counter()
        self.samples: list[DriverSample] = []
        for ep in episodes:
            self.samples.append(driver_sample(ep.driver, [ep], self.idm, fraction))
            if progress is not None:
                progress.step(f"population sample of {ep.name}")
        self.sample_seconds = time.perf_counter() - started
        self.models: list[PopulationModel] = []
        self.refit(ridge, strength)

    def refit(self, ridge: float, strength: float) -> None:
        """The folds' models again with another ridge and strength (the samples are kept)."""
        self.ridge, self.strength = ridge, strength
        self.models = [
            fit_population(
                [s for s in self.samples if self.fold_of[s.driver] != k],
                self.idm,
                ridge=ridge,
                strength=strength,
            )
            for k in range(self.folds)
        ]

    def model_for(self, index: int) -> PopulationModel:
        """The population model that never saw episode ``index``'s driver."""
        return self.models[self.fold_of[self.samples[index].driver]]

    def intent_prior(self, index: int) -> IntentPrior:
        """Episode ``index``'s prior, from its first part's features (already computed)."""
        sample = self.samples[index]
        prior = self.model_for(index).prior(sample.features, sample.seconds)
        return as_intent_prior(prior, f"fold{self.fold_of[sample.driver]}")

    def describe(self) -> dict[str, Any]:
        """The ``population`` object of the benchmark's JSON."""
        return {
            "protocol": PROTOCOL,
            "folds": self.folds,
            "seed": self.seed,
            "drivers": len(self.fold_of),
            "samples": len(self.samples),
            "ridge": self.ridge,
            "strength": self.strength,
            "sample_seconds": self.sample_seconds,
        }


def choose(
    files: Mapping[str, Sequence[Episode]],
    *,
    ridges: Sequence[float] = RIDGES,
    strengths: Sequence[float] = STRENGTHS,
    seed: int = 0,
    progress: bool = False,
) -> dict[str, Any]:
    """The grouped cross-validation of (ridge, strength) inside the calibration parts.

    Per file, each episode's first 70 % plays the whole episode: its samples' features come
    from its first 80 % and their targets from all of it; the intent is calibrated on that 80 %
    under the prior of the model that never saw the driver, and scored on the last 20 %. The
    benchmark's test parts (the last 30 %) are never read."""
    idm = population_idm_config()
    table: dict[str, Any] = {}
    total = sum(len(eps) for eps in files.values())
    report = (
        BenchProgress("episode", total * (1 + len(ridges) * len(strengths))) if progress else None
    )
    for name, eps in files.items():
        cals = [ep.split(0.7)[0] for ep in eps]
        pairs = [cal.split(0.8) for cal in cals]
        grouped = GroupedPopulation(
            cals,
            fraction=0.8,
            seed=seed,
            ridge=ridges[0],
            strength=strengths[0],
            idm=idm,
            progress=report,
        )
        # the prior-free calibration on the 80 % is the samples' own last features
        solo = [
            _held_out(np.exp(s.features[-len(NAMES) :]), rest, idm)
            for s, (_, rest) in zip(grouped.samples, pairs, strict=True)
        ]
        rows = []
        for ridge, strength in itertools.product(ridges, strengths):
            grouped.refit(ridge, strength)
            scores = []
            for i, (first, rest) in enumerate(pairs):
                sample = grouped.samples[i]
                prior = grouped.model_for(i).prior(sample.features, sample.seconds)
                ((par, _, _),) = calibrate_by_delay([first], idm, [0.0], prior=prior)
                scores.append(_held_out(parameter_rows([par])[0], rest, idm))
                if report is not None:
                    report.step(f"{name} ridge {ridge:g} strength {strength:g}")
            rows.append(
                {
                    "ridge": ridge,
                    "strength": strength,
                    "median_holdout_spacing_rmspe": float(np.median(scores)),
                    "ratio_to_solo": float(np.median(scores) / np.median(solo)),
                }
            )
        table[name] = {"episodes": len(eps), "solo_median": float(np.median(solo)), "rows": rows}
    return {
        "protocol": PROTOCOL,
        "folds": FOLDS,
        "seed": seed,
        "files": table,
        "best": _best(table),
    }


def _held_out(p: np.ndarray, rest: Episode, idm: IDMConfig) -> float:
    return float(
        idm_spacing_errors(
            np.asarray(p, float)[None],
            [rest],
            idm.max_accel,
            idm.max_decel,
            leader_motion=idm.leader_motion,
        )[0]
    )


def _best(table: dict[str, Any]) -> dict[str, Any]:
    """The (ridge, strength) with the lowest mean ratio to solo over the files, among those
    that lose on no file (else the lowest worst ratio): a default must win everywhere."""
    keys = [(r["ridge"], r["strength"]) for r in next(iter(table.values()))["rows"]]
    ratios = {
        key: [
            next(r["ratio_to_solo"] for r in f["rows"] if (r["ridge"], r["strength"]) == key)
            for f in table.values()
        ]
        for key in keys
    }
    safe = [k for k in keys if max(ratios[k]) <= 1.0]
    key = (
        min(safe, key=lambda k: np.mean(ratios[k]))
        if safe
        else min(keys, key=lambda k: max(ratios[k]))
    )
    return {
        "ridge": key[0],
        "strength": key[1],
        "ratios_to_solo": ratios[key],
        "loses_nowhere": bool(safe),
    }


# Where the shipped default population model's data come from (the files' own README).
SOURCES = {
    "ring_road_tucson.csv": "2016 ring-road experiments in Tucson (Stern et al. 2018, "
    "Transportation Research Part C; trajectories by Wu et al. 2019), via the public repository "
    "georgegunter/Car-Following-Stability-Analysis",
    "openacc_zalazone.csv": "JRC OpenACC database, ZalaZONE runs of October 2019 with driver "
    "assistance off, via the public repository thibault-charlottin/ACC-platoon-fuel-consumption",
}


def build(files: Mapping[str, Sequence[Episode]], progress: bool = False) -> PopulationModel:
    """One population model of every episode of ``files`` (the shipped default's recipe), with
    the chosen ridge and strength and the files' sources in its metadata."""
    idm = population_idm_config()
    eps = [ep for episodes in files.values() for ep in episodes]
    report = BenchProgress("population sample", len(eps)) if progress else None
    started = time.perf_counter()
    samples = []
    for name, episodes in files.items():
        for ep in episodes:
            # one driver id per file: the two files' drivers are different people
            samples.append(driver_sample(f"{name}:{ep.driver}", [ep], idm))
            if report is not None:
                report.step(f"{name}: {ep.name}")
    meta = {
        "name": "default",
        "sources": [SOURCES.get(name, name) for name in files],
        "samples": len(samples),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "files": {
            name: {"episodes": len(episodes), "source": SOURCES.get(name, "")}
            for name, episodes in files.items()
        },
        "seconds_to_fit": round(time.perf_counter() - started, 1),
    }
    return fit_population(samples, idm, meta=meta)
