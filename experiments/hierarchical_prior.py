"""Whether a hierarchical (empirical-Bayes) prior over the IDM intent, the population's mean and
spread of its drivers' own fits, drives held-out drivers better than today's priors.

Issue 18 asks for "a population mean and covariance fitted from the drivers' fits" in place of
the fixed prior towards the textbook IDM. The intent's prior today is the textbook centre with
wide widths (about 2 to 3 in log units) at strength 0.3, or the population's own IDM (one IDM
calibrated on all its drivers at once) in that centre's place where the population's check
chooses it. Here every fold's training drivers give, per parameter, the mean and standard
deviation (floored at 0.05) of their whole-data fits in log space (a driver with several
episodes counts once, by the mean of their fits): the empirical-Bayes prior. Each held-out
episode is calibrated on its first 10 s, 30 s and all of its 80 % under

- ``textbook@S``: the textbook prior at strength S (0.3 is GBIRL solo's intent),
- ``pooled@0.3``: the population's own IDM with the textbook's widths (today's pooled centre),
- ``pooled_eb@S``: the population's own IDM with the drivers' spread as widths,
- ``mean_eb@S``: the drivers' mean fit with their spread as widths (the hierarchical prior),

and driven on its 20 %; the benchmark's test parts are never read. No candidate is chosen here
(there is no nested choice): a candidate that loses on every file needs none to be rejected, and
one that wins is a candidate for a nested check.

    python -m experiments hierarchical-prior --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from service.bench.population import GroupedPopulation, _held_out, part_of
from service.irl.baselines.idm import calibrate_by_delay, calibrate_each
from service.irl.config import GBIRLConfig
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import NAMES, TEXTBOOK_PRIOR, IDMPrior, parameter_rows
from service.irl.population import MIN_SCALE

from .length_check import FIRST, Unit, fold_experiment, length_table

SECONDS: tuple[float | str, ...] = (10.0, 30.0, "all")
TEXTBOOK_STRENGTHS = (0.3, 1.0, 3.0, 10.0, 30.0)
EB_STRENGTHS = (0.3, 1.0, 3.0)
BASELINE = "textbook@0.3"


def spread(targets_by_driver: dict[str, list[np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """The drivers' mean fit and its spread (log units, floored at ``MIN_SCALE``), each
    driver counted once by the mean of their episodes' fits."""
    per_driver = np.array([np.mean(t, axis=0) for t in targets_by_driver.values()])
    return per_driver.mean(0), np.maximum(per_driver.std(0, ddof=1), MIN_SCALE)


def candidates(pooled: np.ndarray, mean: np.ndarray, sd: np.ndarray) -> dict[str, IDMPrior]:
    """Every prior this experiment compares (see the module's docstring)."""
    out = {
        f"textbook@{s:g}": dataclasses.replace(TEXTBOOK_PRIOR, strength=s)
        for s in TEXTBOOK_STRENGTHS
    }
    out["pooled@0.3"] = IDMPrior(centre=pooled, scale=TEXTBOOK_PRIOR.scale, strength=0.3)
    for s in EB_STRENGTHS:
        out[f"pooled_eb@{s:g}"] = IDMPrior(centre=pooled, scale=sd, strength=s)
        out[f"mean_eb@{s:g}"] = IDMPrior(centre=mean, scale=sd, strength=s)
    return out


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under every candidate (one row per fold)."""
    cals, fold_of, k = unit
    intent = intent_idm_config(GBIRLConfig())
    grouped = GroupedPopulation(cals, fraction=FIRST, seed=0, centre="textbook")
    train = [i for i, c in enumerate(cals) if fold_of[c.driver] != k]
    targets: dict[str, list[np.ndarray]] = {}
    for i in train:  # a sample's target: the fit on all of its episode's calibration part
        targets.setdefault(cals[i].driver, []).append(grouped.episode_samples[i][-1].target)
    mean, sd = spread(targets)
    firsts = [cals[i].split(FIRST)[0] for i in train]
    prior_free = intent.model_copy(update={"prior_strength": 0.0})
    ((par, _, _),) = calibrate_by_delay(firsts, prior_free, [0.0])
    pooled = np.log([par[n] for n in NAMES])
    priors = candidates(pooled, mean, sd)
    searches = []
    test = [i for i, c in enumerate(cals) if fold_of[c.driver] == k]
    for i in test:
        first, rest = cals[i].split(FIRST)
        for j, length in enumerate(SECONDS):
            part = part_of(first, length)
            searches += [(i, j, name, part, rest, prior) for name, prior in priors.items()]
    fitted = calibrate_each([s[3] for s in searches], intent, [s[5] for s in searches])
    scores: dict[int, dict[str, list[float]]] = {i: {n: [] for n in priors} for i in test}
    for (i, _, name, _, rest, _), (par, _, _) in zip(searches, fitted, strict=True):
        scores[i][name].append(_held_out(parameter_rows([par])[0], rest, intent))
    return {
        "episode": f"fold {k}",
        "fold": k,
        "population": {
            "mean": dict(zip(NAMES, np.exp(mean).tolist(), strict=True)),
            "sd_log": dict(zip(NAMES, sd.tolist(), strict=True)),
            "pooled": dict(zip(NAMES, np.exp(pooled).tolist(), strict=True)),
        },
        "episodes": [
            {"episode": cals[i].name, "driver": cals[i].driver, "scores": scores[i]} for i in test
        ],
    }


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The table: per file and length, each candidate's median and its ratio to GBIRL solo's
    intent (``textbook@0.3``)."""
    files: dict[str, dict[str, Any]] = {}
    for name, rows in by_file.items():
        eps = [e for row in rows for e in row["episodes"]]
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, SECONDS, BASELINE, "solo"),
            "populations": {str(row["fold"]): row["population"] for row in rows},
        }
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "baseline": BASELINE,
        "files": files,
    }


run = fold_experiment(fold_rows, summarise)
