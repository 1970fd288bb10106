"""The population model: what many drivers' fits say about a new driver's IDM intent.

The thesis's IRL side is a parameter network, a map from an expert demonstration to the
reward's parameters trained across demonstrations (thesis Sections 3.1-3.2, Figures 3 and 5).
Persona's version is deliberately small, because the data are: a ridge regression from a
dozen summary statistics of a demonstration (and the IDM calibrated on it alone) to the IDM
that the driver's *whole* data pin down, learned on other drivers. Its prediction is the centre
of a Gaussian prior on the new driver's intent and its residual spread the prior's width
(empirical Bayes: the population's own scatter around the prediction); the prior's weight
falls as the driver's own data grow, so a driver with a long recording is hardly pulled. The
prior is *added* to GBIRL's textbook prior (precisions add), so at weight 0 GBIRL is exactly
GBIRL without a population.

Why the target is the fit on all of a training driver's data, and the features come from
prefixes of its first part (10 s, 30 s, 60 s and all of it): that is exactly the gap a new
driver's fit has to bridge (a little data must say what more data would show), at every
length a new driver may bring, so a 10-second demonstration is compared with 10-second
samples rather than extrapolated from whole parts. How much data a sample saw is a feature
too. Outside the span of the training features the prior's weight falls to zero (the guard),
so a driver unlike every training sample is fitted under the textbook prior alone.

The population's own centre (:class:`PooledCentre`, the default): the IDM calibrated on every
training driver's first part at once, which takes the textbook centre's place (same widths,
same strength) where a check on the training drivers' own later data says intents calibrated
under it drive better. On the ring's drivers it does (their stop-and-go is far from the
textbook's highway IDM); on OpenACC's it does not, and the model stays textbook-centred.

Everything here is numpy and JSON: a population model is a small artifact that a service
stores per account, ships as a default, and applies in milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .baselines.idm import calibrate_by_delay, calibrate_each
from .config import INTENT_PRIOR_MAX_STRENGTH, GBIRLConfig, IDMConfig, IntentPrior
from .episode import Episode, data_seconds
from .gbirl.problem import intent_idm_config
from .idm import HI, LO, NAMES, TEXTBOOK_PRIOR, IDMPrior, RunPlan, parameter_rows

# Version 2: samples at several lengths, the data's length a feature, the training span kept
# for the guard. Version 1 artifacts are refused (their features differ).
VERSION = 2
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
FEATURES = STATISTICS + ("log_seconds",) + tuple(f"log_calibrated_{k}" for k in NAMES)
# The prefixes of a demonstration's first part that give training samples (besides all of it).
PREFIX_SECONDS = (10.0, 30.0, 60.0)
# The guard: the prior's weight is full inside the training features' span and falls linearly
# to zero this many (training) standard deviations outside it, in the worst feature.
GUARD_SD = 1.0
# The prior's weight is `strength * REFERENCE_SECONDS / seconds of the driver's data`: the
# spacing RMSPE it is added to is a mean, so without this a long recording would be pulled as
# hard as a short one.
REFERENCE_SECONDS = 60.0
# Below this residual spread (log units) a prior would pin a parameter the data cannot.
MIN_SCALE = 0.05
MIN_DRIVERS = 3
# How the prior's width is read off the regression's residuals: "global", one spread over all
# samples; "length", the spread of the samples of about the same length (10 s, 30 s, 60 s,
# longer), interpolated in log seconds. One global spread is dominated by the long samples,
# whose target the features nearly contain (their own calibration on most of the same data),
# so it makes a 10-second demonstration's prior as confident as a whole part's.
WIDTHS = ("global", "length")
# The length bins' edges (s): geometric midpoints between the prefixes, and 1.5 x the longest.
WIDTH_EDGES = (math.sqrt(10.0 * 30.0), math.sqrt(30.0 * 60.0), 90.0)
# A length bin with fewer samples than this has no spread of its own (its samples still count
# in the neighbours' interpolation through the global correction).
MIN_BIN_SAMPLES = 5
# Chosen by grouped (driver-held-out) cross-validation inside the shared real files'
# calibration parts (`persona bench population`; docs/irl.md has the table): every strength
# above 0 loses on OpenACC at some length, so the population's prior is shipped at 0 (GBIRL
# with a population is GBIRL solo) until a model wins on both files.
DEFAULT_RIDGE = 1.0
DEFAULT_STRENGTH = 0.0
DEFAULT_WIDTH = "global"
# Where the intent's prior is centred: "textbook" (the ridge's prior added to the textbook
# one), or "pooled" (the population's own IDM in the textbook centre's place, where its check
# on the training drivers chooses it; see PooledCentre). "pooled" was chosen by the grouped CV
# inside the shared files' calibration parts (docs/irl.md): on the ring every fold's check
# chose it (-33 %, -7 %, -15 % with 10 s, 30 s, all of the data), on OpenACC none did (no
# change at any length).
CENTRES = ("textbook", "pooled")
DEFAULT_CENTRE = "pooled"
# The population's own centre replaces the textbook centre only where, on the training drivers'
# own later data, intents calibrated under it beat intents calibrated under the textbook prior
# by this much at the median (relative). Chosen by the same grouped CV (docs/irl.md).
POOLED_MARGIN = 0.0
# The check also asks, for a driver with only a little data, which prior drove the training
# drivers best from that much data: the textbook's, or the population's own centre at the
# textbook's strength or stronger (100 all but pins the intent to the population's IDM: with
# 10 s of stop-and-go there is next to nothing to calibrate on). One row per (seconds, up to):
# a driver with up to that many seconds takes the row's choice, with more the whole-data
# choice above. Chosen by grouped CV inside the shared files' calibration parts
# (`python -m experiments length-check`, docs/irl.md): a row at 10 s takes the ring's median at
# 10 s from 0.716 to 0.246 and leaves OpenACC as it was (every fold keeps the textbook); a row
# at 30 s, (30, sqrt(30 * 60)), loses on the ring by 11 % (its folds chose 0.3 to 100), so
# it is not one of the defaults.
CHECK_ROWS: tuple[tuple[float, float], ...] = ((10.0, math.sqrt(10.0 * 30.0)),)
CHECK_STRENGTHS = (1.0, 10.0, 100.0)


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


def first_seconds(episodes: Sequence[Episode], seconds: float) -> list[Episode]:
    """The first ``seconds`` of the episodes taken in order (at least 3 samples of the first;
    all of them when they are shorter)."""
    out, left = [], float(seconds)
    for ep in episodes:
        n = max(int(round(left / ep.dt)), 3)
        if n >= len(ep):
            out.append(ep)
            left -= len(ep) * ep.dt
        else:
            out.append(ep.slice(0, n, tag=f"first{seconds:g}s"))
            break
        if left <= 0:
            break
    return out


def _log_calibrated(datasets: Sequence[Sequence[Episode]], idm: IDMConfig) -> list[np.ndarray]:
    """ln of the prior-free IDM calibrated on each of ``datasets`` (the config's loop and
    limits; every search in lockstep, each as alone)."""
    found = calibrate_each(datasets, idm.model_copy(update={"prior_strength": 0.0}), None)
    return [np.log([par[k] for k in NAMES]) for par, _, _ in found]


def _features(episodes: Sequence[Episode], log_calibrated: np.ndarray) -> np.ndarray:
    """The regression's input for one driver's data: statistics, how much data, and its own
    calibrated IDM."""
    return np.concatenate(
        [
            summary_statistics(episodes),
            [math.log(max(data_seconds(episodes), 1.0))],
            log_calibrated,
        ]
    )


def driver_features(episodes: Sequence[Episode], idm: IDMConfig) -> np.ndarray:
    """:func:`_features` of one driver's data (one prior-free IDM calibration on them)."""
    return _features(episodes, _log_calibrated([episodes], idm)[0])


def as_intent_prior(prior: IDMPrior, source: str = "", combine: str = "add") -> IntentPrior:
    """An :class:`IDMPrior` as GBIRL's config takes it (centre inside the search box)."""
    centre = np.clip(np.exp(prior.centre), LO, HI)
    return IntentPrior(
        centre=dict(zip(NAMES, map(float, centre), strict=True)),
        scale=dict(zip(NAMES, map(float, np.clip(prior.scale, 0.01, 5.0)), strict=True)),
        strength=min(prior.strength, INTENT_PRIOR_MAX_STRENGTH),
        source=source,
        combine=combine,
    )


@dataclass(frozen=True)
class LengthChoice:
    """The check's answer for drivers with about ``seconds`` of data (up to ``up_to_s``): the
    centre (``"textbook"`` or ``"pooled"``) and strength of the intent's prior whose intents,
    calibrated on the first ``seconds`` of the training drivers' first parts, drove their rests
    best; ``scores`` holds every candidate's median held-out spacing RMSPE."""

    seconds: float
    up_to_s: float
    centre: str
    strength: float
    scores: dict[str, float]
    episodes: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "seconds": self.seconds,
            "up_to_s": self.up_to_s,
            "centre": self.centre,
            "strength": self.strength,
            "scores": self.scores,
            "episodes": self.episodes,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LengthChoice:
        try:
            out = cls(
                seconds=float(data["seconds"]),
                up_to_s=float(data["up_to_s"]),
                centre=str(data["centre"]),
                strength=float(data["strength"]),
                scores={str(k): float(v) for k, v in dict(data["scores"]).items()},
                episodes=int(data["episodes"]),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise PopulationError(f"population model: a length's choice: {e}") from e
        values = [out.seconds, out.up_to_s, out.strength, *out.scores.values()]
        if not np.isfinite(values).all() or len(out.scores) > 20:
            raise PopulationError("population model: a length's choice must be finite")
        if out.centre not in CENTRES or not 0 <= out.strength <= INTENT_PRIOR_MAX_STRENGTH:
            raise PopulationError("population model: a length's centre or strength is invalid")
        if not 0 < out.seconds <= out.up_to_s <= 3600 or out.episodes < 0:
            raise PopulationError("population model: a length's seconds are out of range")
        return out


@dataclass(frozen=True)
class PooledCentre:
    """The population's own IDM (calibrated on every training driver's first part at once)
    as the centre of the intent's prior, and the check that decides whether it replaces the
    textbook centre: the median held-out spacing RMSPE, over the training drivers, of their
    intents calibrated on their first parts under each centre (same strength and widths)."""

    centre: np.ndarray  # ln of (v0, T, s0, a, b)
    strength: float  # the textbook prior's: the pooled prior takes its place, not its weight
    textbook_score: float
    pooled_score: float
    margin: float = POOLED_MARGIN
    # the check's answers for drivers with little data, shortest first (empty: the whole-data
    # choice at every length, as artifacts before them)
    by_length: tuple[LengthChoice, ...] = ()

    @property
    def chosen(self) -> bool:
        """Whether the pooled centre drives the training drivers better than the textbook."""
        return self.pooled_score < self.textbook_score * (1.0 - self.margin)

    def choice_at(self, seconds: float) -> tuple[bool, float]:
        """For a driver with ``seconds`` of data: whether the pooled centre replaces the
        textbook's, and at which strength."""
        for row in self.by_length:
            if seconds <= row.up_to_s:
                return row.centre == "pooled", row.strength
        return self.chosen, self.strength

    def prior(self, seconds: float = math.inf) -> IDMPrior:
        """The intent's prior with the pooled centre: the textbook's widths, and the strength
        the check chose for ``seconds`` of data (the textbook's with more than its rows)."""
        strength = self.choice_at(seconds)[1]
        return IDMPrior(centre=self.centre, scale=TEXTBOOK_PRIOR.scale, strength=strength)

    def to_dict(self) -> dict[str, Any]:
        return {
            "centre": dict(zip(NAMES, map(float, np.exp(self.centre)), strict=True)),
            "strength": self.strength,
            "textbook_score": self.textbook_score,
            "pooled_score": self.pooled_score,
            "margin": self.margin,
            "chosen": self.chosen,
            "by_length": [row.to_dict() for row in self.by_length],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PooledCentre:
        try:
            centre = np.log([float(data["centre"][k]) for k in NAMES])
            out = cls(
                centre=centre,
                strength=float(data["strength"]),
                textbook_score=float(data["textbook_score"]),
                pooled_score=float(data["pooled_score"]),
                margin=float(data.get("margin", POOLED_MARGIN)),
                by_length=tuple(
                    LengthChoice.from_dict(row) for row in list(data.get("by_length") or [])[:10]
                ),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise PopulationError(f"population model: pooled centre: {e}") from e
        if [r.up_to_s for r in out.by_length] != sorted({r.up_to_s for r in out.by_length}):
            raise PopulationError("population model: the lengths' choices must be in order")
        values = [*out.centre, out.strength, out.textbook_score, out.pooled_score, out.margin]
        if not np.isfinite(values).all():
            raise PopulationError("population model: the pooled centre must be finite")
        if not (0 <= out.strength <= 10 and 0 <= out.margin < 1):
            raise PopulationError("population model: pooled strength or margin out of range")
        lo, hi = np.log(LO), np.log(HI)
        if ((out.centre < lo - 1e-9) | (out.centre > hi + 1e-9)).any():
            raise PopulationError("population model: the pooled centre lies outside IDM's box")
        return out


def pooled_centre(
    episodes: Sequence[Episode],
    cfg: GBIRLConfig | None = None,
    first_fraction: float = 0.7,
    margin: float = POOLED_MARGIN,
    check_rows: Sequence[tuple[float, float]] = CHECK_ROWS,
    check_strengths: Sequence[float] = CHECK_STRENGTHS,
) -> PooledCentre:
    """The population's own centre from the training drivers' ``episodes`` (one or more per
    driver), and its check on their later data: each episode's first ``first_fraction`` is
    calibrated (GBIRL's own intent search) under the textbook prior and under the pooled one,
    and driven on its rest; then, per row of ``check_rows`` (seconds, up to), the first that many
    seconds of each longer first part under the textbook prior and under the pooled one at
    the textbook's strength and each of ``check_strengths``. Costs one calibration on all the
    first parts together, two per episode, and a few short ones per episode and length."""
    cfg = cfg or GBIRLConfig()
    intent = intent_idm_config(cfg)
    pairs = [ep.split(first_fraction) for ep in episodes]
    firsts = [a for a, _ in pairs]
    ((par, _, _),) = calibrate_by_delay(
        firsts, intent.model_copy(update={"prior_strength": 0.0}), [0.0]
    )
    strength = float(cfg.reward.intent_prior_strength)
    centre = np.log([par[k] for k in NAMES])

    def prior_of(centre_of: str, s: float) -> IDMPrior:
        return IDMPrior(
            centre=centre if centre_of == "pooled" else TEXTBOOK_PRIOR.centre,
            scale=TEXTBOOK_PRIOR.scale,
            strength=s,
        )

    # The candidates: under each centre at the textbook's strength on the whole first part, and
    # per row the textbook's and the pooled centre at each strength on its first seconds.
    whole_candidates = [("textbook", strength), ("pooled", strength)]
    row_candidates = [("textbook", strength)] + [
        ("pooled", s) for s in dict.fromkeys((strength, *check_strengths))
    ]
    # Every episode's searches: under each whole-data candidate on its first part, and per row
    # (for first parts longer than its seconds) under each row candidate on its first seconds.
    searches: list[tuple[int, int | None, int, Episode]] = []
    for e, (first, _) in enumerate(pairs):
        searches += [(e, None, c, first) for c in range(len(whole_candidates))]
        for row, (seconds, _) in enumerate(check_rows):
            if data_seconds([first]) > seconds:
                short = first_seconds([first], seconds)[0]
                searches += [(e, row, c, short) for c in range(len(row_candidates))]
    # all of them in lockstep, one closed loop for all; then every intent on its episode's rest
    fitted = calibrate_each(
        [[part] for *_, part in searches],
        intent,
        [
            prior_of(*(whole_candidates if r is None else row_candidates)[c])
            for _, r, c, _ in searches
        ],
    )
    held = RunPlan([[pairs[e][1]] for e, *_ in searches], [0.0] * len(searches)).errors(
        [parameter_rows([par]) for par, _, _ in fitted],
        intent.max_accel,
        intent.max_decel,
        intent.leader_motion,
    )
    # errors[(row, candidate)]: held-out spacing RMSPE per episode (row None: whole first part)
    errors: dict[tuple[int | None, int], list[float]] = {}
    for (_, of_row, c, _), err in zip(searches, held, strict=True):
        errors.setdefault((of_row, c), []).append(float(err[0]))

    def medians(r: int | None, candidates: Sequence[tuple[str, float]]) -> dict[str, float]:
        return {
            f"{name}@{s:g}": float(np.median(errors[(r, c)]))
            for c, (name, s) in enumerate(candidates)
        }

    whole = medians(None, whole_candidates)
    by_length = []
    for row, (seconds, up_to) in enumerate(check_rows):
        episodes_in_row = len(errors.get((row, 0), []))
        if episodes_in_row < MIN_DRIVERS:  # too few to judge: the whole-data choice serves
            continue
        scores = medians(row, row_candidates)
        best = min(row_candidates[1:], key=lambda cs: scores[f"{cs[0]}@{cs[1]:g}"])
        # the population's centre must beat the textbook's by the margin, as on whole data
        won = scores[f"pooled@{best[1]:g}"] < scores[f"textbook@{strength:g}"] * (1.0 - margin)
        centre_of, s = best if won else row_candidates[0]
        by_length.append(LengthChoice(seconds, up_to, centre_of, s, scores, episodes_in_row))
    return PooledCentre(
        centre=centre,
        strength=strength,
        textbook_score=whole[f"textbook@{strength:g}"],
        pooled_score=whole[f"pooled@{strength:g}"],
        margin=margin,
        by_length=tuple(by_length),
    )


@dataclass(frozen=True)
class DriverSample:
    """What one prefix of a demonstration (or of one driver's pooled data) contributes: its
    features, and the (log) IDM calibrated on all of the data."""

    driver: str
    features: np.ndarray
    target: np.ndarray
    seconds: float


def driver_samples(
    driver: str,
    episodes: Sequence[Episode],
    idm: IDMConfig,
    first_fraction: float = 0.7,
    prefix_seconds: Sequence[float] = PREFIX_SECONDS,
) -> list[DriverSample]:
    """Training samples from one driver's episodes: one per prefix of their first part that is
    shorter than it, and one of all of it (last), every one with the same target, calibrated
    once on all of the data. Costs one IDM calibration per sample plus the target's."""
    (samples,) = many_driver_samples([(driver, episodes)], idm, first_fraction, prefix_seconds)
    return samples


def many_driver_samples(
    drivers: Sequence[tuple[str, Sequence[Episode]]],
    idm: IDMConfig,
    first_fraction: float = 0.7,
    prefix_seconds: Sequence[float] = PREFIX_SECONDS,
) -> list[list[DriverSample]]:
    """:func:`driver_samples` of each (driver, episodes), every calibration of all of them in
    lockstep: each search as alone, one closed loop for all (the loop's cost is mostly per
    step, so many drivers' searches cost little more than one driver's)."""
    plans = []
    for _, episodes in drivers:
        firsts = [ep.split(first_fraction)[0] for ep in episodes]
        whole = data_seconds(firsts)
        plans.append([first_seconds(firsts, s) for s in prefix_seconds if s < whole] + [firsts])
    # per driver its target's dataset (all of its data), then its parts'
    datasets = [
        d for (_, episodes), parts in zip(drivers, plans, strict=True) for d in (episodes, *parts)
    ]
    calibrated = iter(_log_calibrated(datasets, idm))
    out = []
    for (driver, _), parts in zip(drivers, plans, strict=True):
        target = next(calibrated)
        out.append(
            [
                DriverSample(
                    driver=driver,
                    features=_features(part, next(calibrated)),
                    target=target,
                    seconds=data_seconds(part),
                )
                for part in parts
            ]
        )
    return out


# Demonstrations whose samples are calibrated together (a population job reports its progress
# after each batch; a batch of 16 one-minute demonstrations is one closed loop).
SAMPLE_BATCH = 16


def batched_samples(
    drivers: Sequence[tuple[str, Sequence[Episode]]],
    idm: IDMConfig,
    first_fraction: float = 0.7,
    *,
    batch: int = SAMPLE_BATCH,
    progress: Callable[[int], None] | None = None,
) -> list[list[DriverSample] | Exception]:
    """:func:`many_driver_samples` in batches of ``batch`` drivers (``progress(done)`` before
    each and after the last), as a population job computes them: per driver its samples or,
    for data that cannot give any (too short, never moving), the error it raised; the other
    drivers of its batch are sampled one by one then, so one unusable recording costs only
    itself."""
    out: list[list[DriverSample] | Exception] = []
    for lo in range(0, len(drivers), batch):
        if progress is not None:
            progress(lo)
        chunk = drivers[lo : lo + batch]
        try:
            out.extend(many_driver_samples(chunk, idm, first_fraction))
        except (ValueError, FloatingPointError):
            for driver, episodes in chunk:
                try:
                    out.append(driver_samples(driver, episodes, idm, first_fraction))
                except (ValueError, FloatingPointError) as exc:
                    out.append(exc)
    if progress is not None:
        progress(len(drivers))
    return out


@dataclass(frozen=True)
class PopulationModel:
    """A fitted population: the regression, the population's spread, and their provenance."""

    feature_mean: np.ndarray
    feature_scale: np.ndarray
    feature_lo: np.ndarray  # the training features' span, for the guard
    feature_hi: np.ndarray
    intercept: np.ndarray  # the population mean of the (log) targets
    coef: np.ndarray  # (features, 5) on standardised features
    residual_scale: np.ndarray  # per parameter, log units: the prior's width
    target_cov: np.ndarray  # the population's covariance of the log targets (5 x 5)
    drivers: int
    ridge: float
    strength: float
    idm: dict[str, Any]  # the IDMConfig the samples were calibrated with
    meta: dict[str, Any] = field(default_factory=dict)
    # width "length": the bins' median log seconds and each bin's residual spread (bins x 5);
    # empty: the global residual_scale at every length
    width_log_seconds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    width_by_length: np.ndarray = field(default_factory=lambda: np.zeros((0, len(NAMES))))
    # the population's own centre and its check (None: the textbook centre, as before it)
    pooled: PooledCentre | None = None

    @property
    def width(self) -> str:
        """How the prior's width depends on the data's length (see :data:`WIDTHS`)."""
        return "length" if len(self.width_log_seconds) else "global"

    def scale_at(self, log_seconds: float) -> np.ndarray:
        """The prior's width (log units, per parameter) for a demonstration of
        ``exp(log_seconds)`` seconds."""
        if not len(self.width_log_seconds):
            return self.residual_scale
        return np.array(
            [
                np.interp(log_seconds, self.width_log_seconds, self.width_by_length[:, j])
                for j in range(len(NAMES))
            ]
        )

    def _capped(self, features: np.ndarray) -> np.ndarray:
        """``features`` with more data than the longest sample counted as the longest: more
        data is no reason to distrust the regression (the prior's weight falls with it)."""
        x = np.array(features, dtype=float)
        k = FEATURES.index("log_seconds")
        x[k] = min(x[k], self.feature_hi[k])
        return x

    def predict(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The predicted log IDM parameters of a driver with ``features``, and their width."""
        x = self._capped(features)
        z = (x - self.feature_mean) / self.feature_scale
        return self.intercept + z @ self.coef, self.scale_at(x[FEATURES.index("log_seconds")])

    def coverage(self, features: np.ndarray) -> float:
        """1 inside the span of the training features, falling linearly to 0 at
        :data:`GUARD_SD` standard deviations outside it in the worst feature: how far the
        regression may be trusted for a driver with ``features``."""
        x = self._capped(features)
        outside = np.maximum(self.feature_lo - x, 0.0) + np.maximum(x - self.feature_hi, 0.0)
        excess = float((outside / self.feature_scale).max())
        return max(0.0, 1.0 - excess / GUARD_SD)

    def prior(self, features: np.ndarray, seconds: float) -> IDMPrior:
        """The prior on a driver's intent from their features and how much data they have;
        its weight is zero where the features lie beyond the training span (the guard)."""
        centre, scale = self.predict(features)
        weight = self.strength * REFERENCE_SECONDS / max(seconds, 1.0) * self.coverage(features)
        return IDMPrior(centre=centre, scale=scale, strength=float(weight))

    def prior_for(self, episodes: Sequence[Episode]) -> IDMPrior:
        """:meth:`prior` for these episodes (one prior-free IDM calibration on them)."""
        idm = IDMConfig.model_validate(self.idm)
        return self.prior(driver_features(episodes, idm), data_seconds(episodes))

    @property
    def replaces_textbook(self) -> bool:
        """Whether the intent's prior is centred on the population's own IDM instead of the
        textbook's for a driver with a whole part of data (its check on the training drivers
        chose it)."""
        return self.pooled is not None and self.pooled.chosen

    def replaces_textbook_at(self, seconds: float) -> bool:
        """:attr:`replaces_textbook` for a driver with ``seconds`` of data (the check's row
        for that length where it has one)."""
        return self.pooled is not None and self.pooled.choice_at(seconds)[0]

    def intent_idm_prior(
        self, features: np.ndarray, seconds: float, textbook: IDMPrior
    ) -> IDMPrior:
        """The whole prior on a driver's intent, as the calibration applies it: the pooled
        centre's in place of ``textbook`` where it was chosen, else ``textbook`` plus
        :meth:`prior`."""
        if self.replaces_textbook_at(seconds):
            assert self.pooled is not None
            return self.pooled.prior(seconds)
        return textbook.combined(self.prior(features, seconds))

    def intent_prior_from(
        self, features: np.ndarray, seconds: float, source: str = ""
    ) -> IntentPrior:
        """The prior on the intent of a driver with ``features`` as GBIRL's config takes it:
        the pooled centre replacing the textbook one where it was chosen, else :meth:`prior`
        added to the textbook one."""
        if self.replaces_textbook_at(seconds):
            assert self.pooled is not None
            return as_intent_prior(self.pooled.prior(seconds), source, combine="replace")
        return as_intent_prior(self.prior(features, seconds), source)

    def intent_prior(self, episodes: Sequence[Episode], source: str = "") -> IntentPrior:
        """:meth:`intent_prior_from` these episodes (one prior-free IDM calibration on them
        for the features)."""
        idm = IDMConfig.model_validate(self.idm)
        features = driver_features(episodes, idm)
        return self.intent_prior_from(features, data_seconds(episodes), source)

    def to_dict(self) -> dict[str, Any]:
        """The JSON artifact."""
        return {
            "version": VERSION,
            "kind": "idm_intent_ridge",
            "features": list(FEATURES),
            "targets": [f"log_{k}" for k in NAMES],
            "feature_mean": self.feature_mean.tolist(),
            "feature_scale": self.feature_scale.tolist(),
            "feature_lo": self.feature_lo.tolist(),
            "feature_hi": self.feature_hi.tolist(),
            "intercept": self.intercept.tolist(),
            "coef": self.coef.tolist(),
            "residual_scale": self.residual_scale.tolist(),
            "target_cov": self.target_cov.tolist(),
            "drivers": self.drivers,
            "ridge": self.ridge,
            "strength": self.strength,
            "reference_seconds": REFERENCE_SECONDS,
            "guard_sd": GUARD_SD,
            "width": self.width,
            "width_log_seconds": self.width_log_seconds.tolist(),
            "width_by_length": self.width_by_length.tolist(),
            "pooled": self.pooled.to_dict() if self.pooled is not None else None,
            "idm": self.idm,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PopulationModel:
        """Read an artifact written by :meth:`to_dict`, checking every shape and value."""
        if data.get("kind") != "idm_intent_ridge":
            raise PopulationError("not a population model this version of Persona reads")
        if data.get("version") != VERSION:
            raise PopulationError(
                f"population model version {data.get('version')} is not read by this version "
                f"of Persona (it reads version {VERSION}: samples at several lengths); "
                "train the population model again"
            )
        if list(data.get("features", [])) != list(FEATURES):
            raise PopulationError("the population model's features differ from this version's")
        nf, nt = len(FEATURES), len(NAMES)
        shapes = {
            "feature_mean": (nf,),
            "feature_scale": (nf,),
            "feature_lo": (nf,),
            "feature_hi": (nf,),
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
        # optional (absent before the width by length): empty means the global width
        try:
            knots = np.asarray(data.get("width_log_seconds") or [], dtype=float).reshape(-1)
            by_length = np.asarray(data.get("width_by_length") or [], dtype=float)
            by_length = by_length.reshape(len(knots), nt)
        except (TypeError, ValueError) as e:
            raise PopulationError("population model: the width by length is malformed") from e
        if not (np.isfinite(knots).all() and np.isfinite(by_length).all()):
            raise PopulationError("population model: the width by length must be finite")
        if (np.diff(knots) <= 0).any() or (by_length <= 0).any():
            raise PopulationError(
                "population model: the width's lengths must increase and its spreads be positive"
            )
        arrays["width_log_seconds"], arrays["width_by_length"] = knots, by_length
        if (arrays["feature_scale"] <= 0).any() or (arrays["residual_scale"] <= 0).any():
            raise PopulationError("population model: scales must be positive")
        if (arrays["feature_lo"] > arrays["feature_hi"]).any():
            raise PopulationError("population model: feature_lo must not exceed feature_hi")
        try:
            idm = IDMConfig.model_validate(data["idm"]).model_dump()
            strength, ridge = float(data["strength"]), float(data["ridge"])
            drivers = int(data["drivers"])
        except (KeyError, TypeError, ValueError) as e:
            raise PopulationError(f"population model: {e}") from e
        if not (0 <= strength <= 100 and ridge >= 0 and drivers >= MIN_DRIVERS):
            raise PopulationError("population model: strength, ridge or drivers out of range")
        pooled = data.get("pooled")
        return cls(
            **arrays,
            pooled=PooledCentre.from_dict(pooled) if pooled else None,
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
    width: str = DEFAULT_WIDTH,
    pooled: PooledCentre | None = None,
    meta: Mapping[str, Any] | None = None,
) -> PopulationModel:
    """The population model of these samples (several per demonstration, one per prefix: a
    driver with several runs gives several views of how their style shows in a little data)."""
    if width not in WIDTHS:
        raise PopulationError(f"width must be one of {WIDTHS}; got {width!r}")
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
    knots, by_length = (
        _width_by_length(residual, np.array([s.seconds for s in samples]), len(samples) / dof)
        if width == "length"
        else (np.zeros(0), np.zeros((0, len(NAMES))))
    )
    cov = np.cov(Y.T) if len(samples) > 1 else np.eye(len(NAMES))
    return PopulationModel(
        feature_mean=mean,
        feature_scale=scale,
        feature_lo=X.min(0),
        feature_hi=X.max(0),
        intercept=intercept,
        coef=coef,
        residual_scale=residual_scale,
        target_cov=np.atleast_2d(cov),
        drivers=len(drivers),
        ridge=float(ridge),
        strength=float(strength),
        idm=idm.model_dump(),
        meta=dict(meta or {}),
        width_log_seconds=knots,
        width_by_length=by_length,
        pooled=pooled,
    )


def _width_by_length(
    residual: np.ndarray, seconds: np.ndarray, dof_factor: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per length bin (:data:`WIDTH_EDGES`) with enough samples: its median log seconds and
    the residual spread of its samples (the fit's degrees of freedom corrected as for the
    global spread, floored likewise). No such bin: the global width (empty arrays)."""
    bins = np.searchsorted(np.asarray(WIDTH_EDGES), seconds)
    knots, spreads = [], []
    for b in np.unique(bins):
        mask = bins == b
        if mask.sum() < MIN_BIN_SAMPLES:
            continue
        knots.append(float(np.median(np.log(np.maximum(seconds[mask], 1.0)))))
        rms = np.sqrt((residual[mask] ** 2).mean(0) * dof_factor)
        spreads.append(np.maximum(rms, MIN_SCALE))
    if not knots:
        return np.zeros(0), np.zeros((0, residual.shape[1]))
    return np.array(knots), np.array(spreads)
