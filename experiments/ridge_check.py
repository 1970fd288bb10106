"""Whether the ridge's prior (the parameter network's stand-in) should be added to the intent's
prior for drivers with more data than the check's 10-s row, where a check on the training
drivers' own data says so.

Session 22's grouped CV (docs/benchmarks.md, "The ridge's prior with today's centre and rows")
found ridge 100 at strength 0.003 9 % better on OpenACC with 30 s of data and level with all of
it, but losing with 10 s, where the check's row (up to 17.3 s) decides anyway. That candidate
was read off the table it is judged by. Here the choice is made inside each outer fold, from the
fold's training drivers only, so the held-out drivers judge a choice they had no part in:

* **The nested check.** The fold's training episodes are split again, grouped by driver
  (``INNER_FOLDS``); every training episode's ridge prior comes from a ridge fitted on the other
  inner folds' drivers. Each training episode's first 30 s and all of its first part (the first
  80 %) are calibrated under the textbook prior alone and under the textbook prior plus each
  candidate's ridge prior (``CANDIDATES``: ridge, strength), and driven on its rest. A candidate
  is eligible if its median held-out error is no higher than the textbook's at either length;
  the eligible one with the lowest mean ratio wins, none eligible: the ridge stays at weight 0.
* **The outer fold.** Its population (samples, pooled centre and check rows as the default
  computes them, plus the ridge the nested check chose) never saw its drivers. Each held-out
  episode is calibrated on its first 10 s, 30 s and all of its 80 % under

  - ``default``: today's default (the pooled centre where the check chose it, else the
    textbook prior; the ridge at weight 0),
  - ``checked``: the default plus the chosen ridge prior, for drivers with more data than the
    check's last row (17.3 s) whose prior is not the pooled centre,
  - ``fixed``: the same with ridge 100 at 0.003 in every fold (what session 22's table read),

  and driven on its 20 %. The benchmark's test parts (the last 30 % of each episode) are never
  read.

**The rule, fixed before the run**: ``checked`` becomes the default if its median loses to
``default`` on no file at no length and is at least 1 % lower at one.

    python -m experiments ridge-check --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from service.bench.population import (
    FOLDS,
    GroupedPopulation,
    _held_out,
    checked_folds,
    part_of,
)
from service.irl import Episode
from service.irl.baselines.idm import calibrate_each
from service.irl.config import GBIRLConfig
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import TEXTBOOK_PRIOR, IDMPrior, RunPlan, parameter_rows
from service.irl.population import (
    CHECK_ROWS,
    DriverSample,
    PopulationModel,
    data_seconds,
    fit_population,
    pooled_centre,
    population_idm_config,
)

from .length_check import FIRST, Unit, fold_experiment, length_table

SECONDS: tuple[float | str, ...] = (10.0, 30.0, "all")
CHECK_SECONDS: tuple[float | str, ...] = (30.0, "all")
CANDIDATES: tuple[tuple[float, float], ...] = ((10.0, 0.003), (100.0, 0.003), (100.0, 0.01))
FIXED = (100.0, 0.003)
INNER_FOLDS = 5
CHOICES = ("default", "checked", "fixed")
# the ridge's prior serves only drivers with more data than the check's last row
FROM_S = max(up_to for _, up_to in CHECK_ROWS)


def _features(samples: Sequence[DriverSample], part: Sequence[Episode]) -> tuple[np.ndarray, float]:
    """The features of ``part`` from the episode's own samples (one per prefix, all of it last)."""
    seconds = data_seconds(part)
    (sample,) = [s for s in samples if abs(s.seconds - seconds) < 1e-6][-1:]
    return sample.features, sample.seconds


def choose(ratios: dict[int, list[float]]) -> int | None:
    """The candidate with the lowest mean ratio to the textbook prior among those that lose at
    no check length; ``None`` if every one loses somewhere."""
    eligible = [c for c, r in ratios.items() if max(r) <= 1.0]
    return min(eligible, key=lambda c: float(np.mean(ratios[c]))) if eligible else None


def nested_check(
    train: Sequence[int],
    cals: Sequence[Episode],
    samples: Sequence[Sequence[DriverSample]],
    intent: Any,
    textbook: IDMPrior,
) -> dict[str, Any]:
    """The ridge the training episodes ``train`` (indices into ``cals``) choose for themselves."""
    drivers = [cals[i].driver for i in train]
    inner_of = checked_folds(drivers, INNER_FOLDS, 0)
    models: dict[tuple[int, tuple[float, float]], PopulationModel] = {}
    for k in sorted(set(inner_of.values())):
        fit_on = [s for i in train if inner_of[cals[i].driver] != k for s in samples[i]]
        for ridge, strength in CANDIDATES:
            models[(k, (ridge, strength))] = fit_population(
                fit_on, population_idm_config(), ridge=ridge, strength=strength
            )
    # every training episode's searches: per check length, the textbook and each candidate
    searches: list[tuple[int, int, int, list[Episode], IDMPrior]] = []
    for i in train:
        first, _ = cals[i].split(FIRST)
        k = inner_of[cals[i].driver]
        for j, length in enumerate(CHECK_SECONDS):
            if length != "all" and data_seconds([first]) <= float(length):
                continue
            part = part_of(first, length)
            features, seconds = _features(samples[i], part)
            searches.append((i, j, -1, part, textbook))
            for c, cand in enumerate(CANDIDATES):
                prior = textbook.combined(models[(k, cand)].prior(features, seconds))
                searches.append((i, j, c, part, prior))
    fitted = calibrate_each([s[3] for s in searches], intent, [s[4] for s in searches])
    held = RunPlan([[cals[s[0]].split(FIRST)[1]] for s in searches], [0.0] * len(searches)).errors(
        [parameter_rows([par]) for par, _, _ in fitted],
        intent.max_accel,
        intent.max_decel,
        intent.leader_motion,
    )
    errors: dict[tuple[int, int], list[float]] = {}
    for (_, j, c, _, _), err in zip(searches, held, strict=True):
        errors.setdefault((j, c), []).append(float(err[0]))
    medians = {(j, c): float(np.median(v)) for (j, c), v in errors.items()}
    ratios = {
        c: [medians[(j, c)] / medians[(j, -1)] for j in range(len(CHECK_SECONDS))]
        for c in range(len(CANDIDATES))
    }
    best = choose(ratios)
    return {
        "chosen": None if best is None else list(CANDIDATES[best]),
        "textbook_medians": [medians[(j, -1)] for j in range(len(CHECK_SECONDS))],
        "ratios": {f"ridge {r:g} @ {s:g}": ratios[c] for c, (r, s) in enumerate(CANDIDATES)},
        "episodes": len(train),
    }


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under each choice (one row per fold)."""
    cals, fold_of, k = unit
    cfg = GBIRLConfig()
    intent = intent_idm_config(cfg)
    textbook = dataclasses.replace(TEXTBOOK_PRIOR, strength=intent.prior_strength)
    # every episode's samples (features of prefixes of its first 80 %, target on all of it)
    grouped = GroupedPopulation(cals, fraction=FIRST, seed=0, centre="textbook")
    samples = grouped.episode_samples
    train = [i for i, c in enumerate(cals) if fold_of[c.driver] != k]
    pooled = pooled_centre([cals[i] for i in train], cfg, FIRST)
    check = nested_check(train, cals, samples, intent, textbook)
    fit_on = [s for i in train for s in samples[i]]
    ridges = {
        "checked": tuple(check["chosen"]) if check["chosen"] else None,
        "fixed": FIXED,
    }
    models = {
        name: fit_population(
            fit_on, population_idm_config(), ridge=rs[0], strength=rs[1], pooled=pooled
        )
        for name, rs in ridges.items()
        if rs is not None
    }
    episodes = []
    for i in (i for i, c in enumerate(cals) if fold_of[c.driver] == k):
        first, rest = cals[i].split(FIRST)
        scores: dict[str, list[float]] = {c: [] for c in CHOICES}
        for length in SECONDS:
            part = part_of(first, length)
            features, seconds = _features(samples[i], part)
            replace, strength = pooled.choice_at(seconds)
            default = (
                IDMPrior(centre=pooled.centre, scale=TEXTBOOK_PRIOR.scale, strength=strength)
                if replace
                else textbook
            )
            done: dict[tuple[float, ...], float] = {}
            for choice in CHOICES:
                prior = default
                if choice in models and not replace and seconds > FROM_S:
                    prior = textbook.combined(models[choice].prior(features, seconds))
                key = (*prior.centre, *prior.scale, prior.strength)
                if key not in done:
                    ((par, _, _),) = calibrate_each([part], intent, [prior])
                    done[key] = _held_out(parameter_rows([par])[0], rest, intent)
                scores[choice].append(done[key])
        episodes.append({"episode": cals[i].name, "driver": cals[i].driver, "scores": scores})
    return {
        "episode": f"fold {k}",
        "fold": k,
        "check": check,
        "pooled_chosen": pooled.chosen,
        "episodes": episodes,
    }


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The table: per file and length, each choice's median and its ratio to ``default``."""
    files: dict[str, dict[str, Any]] = {}
    for name, rows in by_file.items():
        eps = [e for row in rows for e in row["episodes"]]
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, SECONDS, "default", "default"),
            "checks": {str(row["fold"]): row["check"] for row in rows},
            "pooled_chosen": {str(row["fold"]): row["pooled_chosen"] for row in rows},
        }
    ratios = {
        c: [t[c]["median_ratio_to_default"] for f in files.values() for t in f["lengths"].values()]
        for c in ("checked", "fixed")
    }
    return {
        "protocol": "grouped-kfold-driver, nested, inside the calibration parts (80/20)",
        "folds": FOLDS,
        "inner_folds": INNER_FOLDS,
        "candidates": [list(c) for c in CANDIDATES],
        "from_s": FROM_S,
        "seconds": list(SECONDS),
        "files": files,
        # the rule, fixed before the run
        "adopt_checked": max(ratios["checked"]) <= 1.0 and min(ratios["checked"]) <= 0.99,
        "ratios": ratios,
    }


run = fold_experiment(fold_rows, summarise)
