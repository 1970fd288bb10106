"""The population model under the honest protocol: every episode is given a prior by a
population model that has never seen its driver (grouped K-fold by driver), and the model's
own choices (ridge, strength) are made by grouped cross-validation inside the calibration parts.

    persona bench population --data FILE.csv [--data FILE2.csv] [--workers 2] --json

prints the choice's table: for each (ridge, strength) and each length of data (10 s, 30 s, all)
the median held-out spacing RMSPE of the IDM intent calibrated under the textbook prior plus
the population's, on the last fifth of every episode's first 70 % (the benchmark's test parts
are never read), next to the same calibration under the textbook prior alone (GBIRL solo's
intent).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from service.bench.progress import BenchProgress
from service.irl import Episode
from service.irl.baselines.idm import calibrate_by_delay
from service.irl.config import GBIRLConfig, IDMConfig, IntentPrior
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import TEXTBOOK_PRIOR, IDMPrior, idm_spacing_errors, parameter_rows
from service.irl.population import (
    CENTRES,
    DEFAULT_CENTRE,
    DEFAULT_RIDGE,
    DEFAULT_STRENGTH,
    DEFAULT_WIDTH,
    MIN_DRIVERS,
    WIDTHS,
    DriverSample,
    PooledCentre,
    PopulationError,
    PopulationModel,
    batched_samples,
    data_seconds,
    driver_features,
    first_seconds,
    fit_population,
    pooled_centre,
    population_idm_config,
)

FOLDS = 5
PROTOCOL = "grouped-kfold-driver"
RIDGES = (1.0, 10.0, 100.0)
# 0 is the textbook prior alone: always among the settings, so "the population adds nothing"
# is a possible answer.
STRENGTHS = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3)
CV_SECONDS: tuple[float | str, ...] = (10.0, 30.0, "all")


def parse_numbers(text: str, *, hi: float) -> tuple[float, ...]:
    """A comma-separated grid of numbers in [0, hi] (a bench option), in the given order."""
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError as e:
        raise ValueError(f"{text!r}: give comma-separated numbers") from e
    if not values or len(values) > 20:
        raise ValueError(f"{text!r}: give 1 to 20 values")
    if not all(0.0 <= v <= hi for v in values):
        raise ValueError(f"{text!r}: every value must lie in [0, {hi:g}]")
    return values


def parse_choices(text: str, choices: Sequence[str]) -> tuple[str, ...]:
    """A comma-separated choice among ``choices`` (a bench option), duplicates dropped."""
    values = tuple(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    if not values or any(v not in choices for v in values):
        raise ValueError(f"{text!r}: choose among {', '.join(choices)}")
    return values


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


def part_of(episode: Episode, seconds: float | str) -> list[Episode]:
    """The first ``seconds`` of ``episode`` (``"all"``: all of it)."""
    return [episode] if seconds == "all" else first_seconds([episode], float(seconds))


class GroupedPopulation:
    """Samples per episode (features of prefixes of its first ``fraction``, target fitted on
    all of it), and per fold a population model of the other folds' drivers only."""

    def __init__(
        self,
        episodes: Sequence[Episode],
        *,
        fraction: float = 0.7,
        folds: int = FOLDS,
        seed: int = 0,
        ridge: float = DEFAULT_RIDGE,
        strength: float = DEFAULT_STRENGTH,
        width: str = DEFAULT_WIDTH,
        centre: str = DEFAULT_CENTRE,
        idm: IDMConfig | None = None,
        progress: BenchProgress | None = None,
    ) -> None:
        self.idm = idm or population_idm_config()
        self.folds, self.seed, self.fraction = folds, seed, fraction
        self.episodes = list(episodes)
        # per fold, the pooled centre of its training drivers (computed once, when asked for)
        self._pooled: dict[int, PooledCentre] = {}
        self.pooled_seconds = 0.0
        # checked before the samples' minutes of work
        self.fold_of = checked_folds([ep.driver for ep in episodes], folds, seed)
        started = time.perf_counter()
        # per episode, its prefixes' samples, the whole first part's last
        self.episode_samples = _samples_of(
            [(ep.driver, [ep]) for ep in self.episodes], self.idm, fraction, progress
        )
        self.sample_seconds = time.perf_counter() - started
        self.models: list[PopulationModel] = []
        self.refit(ridge, strength, width, centre)

    def pooled(self, fold: int) -> PooledCentre:
        """The pooled centre of the drivers outside ``fold``, checked on their own rests."""
        if fold not in self._pooled:
            started = time.perf_counter()
            train = [ep for ep in self.episodes if self.fold_of[ep.driver] != fold]
            self._pooled[fold] = pooled_centre(train, first_fraction=self.fraction)
            self.pooled_seconds += time.perf_counter() - started
        return self._pooled[fold]

    def refit(
        self,
        ridge: float,
        strength: float,
        width: str = DEFAULT_WIDTH,
        centre: str = DEFAULT_CENTRE,
    ) -> None:
        """The folds' models again with another ridge, strength, width and centre (the
        samples and the pooled centres are kept)."""
        self.ridge, self.strength, self.width, self.centre = ridge, strength, width, centre
        self.models = [
            fit_population(
                [
                    s
                    for group in self.episode_samples
                    if self.fold_of[group[0].driver] != k
                    for s in group
                ],
                self.idm,
                ridge=ridge,
                strength=strength,
                width=width,
                pooled=self.pooled(k) if centre == "pooled" else None,
            )
            for k in range(self.folds)
        ]

    def fold(self, index: int) -> int:
        """Episode ``index``'s driver's fold."""
        return self.fold_of[self.episode_samples[index][0].driver]

    def model_for(self, index: int) -> PopulationModel:
        """The population model that never saw episode ``index``'s driver."""
        return self.models[self.fold(index)]

    def features(
        self, index: int, part: Sequence[Episode] | None = None
    ) -> tuple[np.ndarray, float]:
        """Episode ``index``'s features and seconds from ``part`` of its data (default: the
        whole first part); a prefix that is one of its samples' reuses that sample's."""
        seconds = data_seconds(part) if part is not None else None
        known = [
            s
            for s in self.episode_samples[index]
            if seconds is None or abs(s.seconds - seconds) < 1e-6
        ]
        if known:
            features, seconds = known[-1].features, known[-1].seconds
        else:
            assert part is not None and seconds is not None
            features = driver_features(part, self.idm)
        return features, seconds

    def prior(self, index: int, part: Sequence[Episode] | None = None) -> IDMPrior:
        """Episode ``index``'s ridge prior from ``part`` of its data (see :meth:`features`)."""
        return self.model_for(index).prior(*self.features(index, part))

    def intent_idm_prior(
        self, index: int, part: Sequence[Episode] | None, textbook: IDMPrior
    ) -> IDMPrior:
        """Episode ``index``'s whole prior on its intent (PopulationModel.intent_idm_prior)."""
        return self.model_for(index).intent_idm_prior(*self.features(index, part), textbook)

    def intent_prior(self, index: int, part: Sequence[Episode] | None = None) -> IntentPrior:
        """The prior as GBIRL's config takes it (PopulationModel.intent_prior_from)."""
        model = self.model_for(index)
        return model.intent_prior_from(*self.features(index, part), f"fold{self.fold(index)}")

    def describe(self) -> dict[str, Any]:
        """The ``population`` object of the benchmark's JSON."""
        return {
            "protocol": PROTOCOL,
            "folds": self.folds,
            "seed": self.seed,
            "drivers": len(self.fold_of),
            "samples": sum(len(group) for group in self.episode_samples),
            "ridge": self.ridge,
            "strength": self.strength,
            "width": self.width,
            "centre": self.centre,
            "pooled": {str(k): self._pooled[k].to_dict() for k in sorted(self._pooled)},
            "sample_seconds": self.sample_seconds,
            "pooled_seconds": self.pooled_seconds,
        }


Setting = tuple[float, float, str, str]  # (ridge, strength, width, centre)


def settings(
    ridges: Sequence[float],
    strengths: Sequence[float],
    widths: Sequence[str] = (DEFAULT_WIDTH,),
    centres: Sequence[str] = (DEFAULT_CENTRE,),
) -> list[Setting]:
    """The grid: (ridge, strength, width, centre), strength 0 once per centre (neither ridge
    nor width matters there: with the textbook centre it is the textbook prior alone)."""
    grid: list[Setting] = []
    for centre in centres:
        if 0.0 in strengths:
            grid.append((ridges[0], 0.0, widths[0], centre))
        grid += [
            (ridge, strength, width, centre)
            for width in widths
            for ridge in ridges
            for strength in strengths
            if strength > 0
        ]
    return grid


def choose(
    files: Mapping[str, Sequence[Episode]],
    *,
    ridges: Sequence[float] = RIDGES,
    strengths: Sequence[float] = STRENGTHS,
    widths: Sequence[str] = WIDTHS,
    centres: Sequence[str] = CENTRES,
    seconds: Sequence[float | str] = CV_SECONDS,
    seed: int = 0,
    workers: int = 1,
    progress: bool = False,
) -> dict[str, Any]:
    """The grouped cross-validation of (ridge, strength, width, centre) inside the
    calibration parts.

    Per file, each episode's first 70 % plays the whole episode: its samples' features come
    from prefixes of its first 80 % and their targets from all of it; the intent is calibrated
    on the first ``seconds`` of that 80 % under the textbook prior plus the prior of the model
    that never saw the driver, and scored on the last 20 %, against the textbook prior alone.
    The benchmark's test parts (the last 30 %) are never read. ``workers`` > 1: one process
    per file."""
    grid = settings(ridges, strengths, widths, centres)
    jobs = [(name, list(eps), grid, list(seconds), seed, progress) for name, eps in files.items()]
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
            tables = list(pool.map(_file_table, *zip(*jobs, strict=True)))
    else:
        tables = [_file_table(*job) for job in jobs]
    table = dict(zip(files, tables, strict=True))
    return {
        "protocol": PROTOCOL,
        "folds": FOLDS,
        "seed": seed,
        "seconds": list(seconds),
        "baseline": "the intent's calibration under the textbook prior alone (GBIRL solo's)",
        "files": table,
        "best": _best(table),
    }


def _file_table(
    name: str,
    eps: Sequence[Episode],
    grid: Sequence[Setting],
    seconds: Sequence[float | str],
    seed: int,
    progress: bool,
) -> dict[str, Any]:
    """One file's rows of the choice's table."""
    solo_idm = intent_idm_config(GBIRLConfig())  # GBIRL solo's intent: the textbook prior
    textbook = dataclasses.replace(TEXTBOOK_PRIOR, strength=solo_idm.prior_strength)
    # the textbook centre at strength 0 is the baseline's own pass
    passes = 1 + sum(strength > 0 or centre != "textbook" for _, strength, _, centre in grid)
    report = BenchProgress(f"{name}: episode", len(eps) * passes) if progress else None
    cals = [ep.split(0.7)[0] for ep in eps]
    pairs = [cal.split(0.8) for cal in cals]
    grouped = GroupedPopulation(cals, fraction=0.8, seed=seed, idm=population_idm_config())
    parts = [[part_of(first, length) for length in seconds] for first, _ in pairs]

    def scores(prior_of: Any, label: str) -> list[list[float]]:
        out: list[list[float]] = [[] for _ in seconds]
        for i, (_, rest) in enumerate(pairs):
            for j, part in enumerate(parts[i]):
                ((par, _, _),) = calibrate_by_delay(part, solo_idm, [0.0], prior=prior_of(i, part))
                out[j].append(_held_out(parameter_rows([par])[0], rest, solo_idm))
            if report is not None:
                report.step(label)
        return out

    solo = [float(np.median(s)) for s in scores(lambda i, part: textbook, "textbook prior")]
    rows = []
    for ridge, strength, width, centre in grid:
        grouped.refit(ridge, strength, width, centre)
        medians = (
            solo
            if strength == 0 and centre == "textbook"
            else [
                float(np.median(s))
                for s in scores(
                    lambda i, part: grouped.intent_idm_prior(i, part, textbook),
                    f"ridge {ridge:g} strength {strength:g} width {width} centre {centre}",
                )
            ]
        )
        rows.append(
            {
                "ridge": ridge,
                "strength": strength,
                "width": width,
                "centre": centre,
                # the first fold's prior widths (log units) at 10 s, 30 s and 60 s of data
                "prior_width": {
                    f"{s:g}s": grouped.models[0].scale_at(np.log(s)).tolist()
                    for s in (10.0, 30.0, 60.0)
                },
                "median_holdout_spacing_rmspe": medians,
                "ratio_to_solo": [m / b for m, b in zip(medians, solo, strict=True)],
            }
        )
    return {
        "episodes": len(eps),
        "samples": sum(len(g) for g in grouped.episode_samples),
        "sample_seconds": grouped.sample_seconds,
        "pooled": grouped.describe()["pooled"],
        "pooled_seconds": grouped.pooled_seconds,
        "solo_median": solo,
        "rows": rows,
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
    """The (ridge, strength, width) with the lowest mean ratio to the textbook prior alone over
    the files and lengths, among those that lose on no file at no length (else the lowest
    worst ratio): a default must win everywhere."""

    def key_of(row: Mapping[str, Any]) -> Setting:
        return (
            row["ridge"],
            row["strength"],
            row.get("width", DEFAULT_WIDTH),
            row.get("centre", DEFAULT_CENTRE),
        )

    keys = [key_of(r) for r in next(iter(table.values()))["rows"]]
    ratios = {
        key: [
            ratio
            for f in table.values()
            for r in f["rows"]
            if key_of(r) == key
            for ratio in r["ratio_to_solo"]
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
        "width": key[2],
        "centre": key[3],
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
    # one driver id per file: the two files' drivers are different people
    drivers = [(f"{name}:{ep.driver}", [ep]) for name, episodes in files.items() for ep in episodes]
    samples = [s for got in _samples_of(drivers, idm, 0.7, report) for s in got]
    pooled = pooled_centre(eps) if DEFAULT_CENTRE == "pooled" else None
    meta = {
        "name": "default",
        "sources": [SOURCES.get(name, name) for name in files],
        "samples": len(samples),
        "demonstrations": len(eps),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "files": {
            name: {"episodes": len(episodes), "source": SOURCES.get(name, "")}
            for name, episodes in files.items()
        },
        "seconds_to_fit": round(time.perf_counter() - started, 1),
    }
    return fit_population(samples, idm, pooled=pooled, meta=meta)


def one_minute_drivers(
    files: Mapping[str, Sequence[Episode]], drivers: int = 60, seconds: float = 60.0
) -> list[Episode]:
    """``drivers`` demonstrations of ``seconds`` each, each its own driver: the first such
    stretch of every episode of ``files`` in turn, then the second, and so on (the population
    timing's data: many short recordings, as a service would hold)."""
    episodes = [ep for eps in files.values() for ep in eps]
    out: list[Episode] = []
    index = 0
    while len(out) < drivers:
        made = False
        for ep in episodes:
            n = int(round(seconds / ep.dt))
            a, b = index * n, (index + 1) * n
            if b <= len(ep):
                part = ep.slice(a, b, tag=f"minute{index + 1}")
                out.append(dataclasses.replace(part, driver=f"{ep.driver}:{index + 1}"))
                made = True
                if len(out) == drivers:
                    break
        if not made:
            raise PopulationError(f"the files hold fewer than {drivers} stretches of {seconds:g} s")
        index += 1
    return out


def training_time(
    files: Mapping[str, Sequence[Episode]], drivers: int = 60, seconds: float = 60.0
) -> dict[str, Any]:
    """How long a population model of ``drivers`` one-minute demonstrations takes to train,
    exactly as a ``population`` job trains it (its samples, its pooled centre and check, then
    the regression), in this process. The issue's target: 60 drivers within 120 s."""
    demos = one_minute_drivers(files, drivers, seconds)
    idm = population_idm_config()
    started = time.perf_counter()
    samples = [s for got in _samples_of([(ep.driver, [ep]) for ep in demos], idm) for s in got]
    sampled = time.perf_counter()
    pooled = pooled_centre(demos) if DEFAULT_CENTRE == "pooled" else None
    centred = time.perf_counter()
    model = fit_population(samples, idm, pooled=pooled)
    done = time.perf_counter()
    return {
        "benchmark": "population-training-time",
        "drivers": model.drivers,
        "demonstrations": len(demos),
        "seconds_per_demonstration": seconds,
        "samples": len(samples),
        "samples_seconds": round(sampled - started, 3),
        "pooled_seconds": round(centred - sampled, 3),
        "pooled_chosen": model.replaces_textbook,
        "fit_seconds": round(done - centred, 4),
        "total_seconds": round(done - started, 3),
        "target_seconds": 120.0,
        "target_met": bool(done - started <= 120.0) if drivers >= 60 else None,
    }


def _samples_of(
    drivers: Sequence[tuple[str, Sequence[Episode]]],
    idm: IDMConfig,
    fraction: float = 0.7,
    progress: BenchProgress | None = None,
) -> list[list[DriverSample]]:
    """Every driver's samples as a population job computes them (in batches, in lockstep); a
    benchmark's data must all be usable, so an unusable recording stops it."""
    done = 0

    def step(upto: int) -> None:
        nonlocal done
        if progress is not None:
            for driver, _ in drivers[done:upto]:
                progress.step(f"population samples of {driver}")
        done = upto

    out = []
    for got in batched_samples(drivers, idm, fraction, progress=step):
        if isinstance(got, Exception):
            raise got
        out.append(got)
    return out
