"""Whether the bag's own spread should say how far a short fit's intent is pulled towards the
population: empirical-Bayes shrinkage with a per-driver, per-parameter uncertainty.

The bagged intent (``reward.intent_bags``) is the geometric mean of five leave-one-block-out
calibrations. Their spread is a jackknife estimate of how uncertain each of the driver's five
parameters is on this data: v = (B - 1) / B * sum_b (ln p_b - mean)^2. The population's
drivers spread around their mean by tau (the training drivers' whole-data fits, as in
``hierarchical_prior.py``). The posterior mean of a normal-normal model pulls each parameter
towards a centre c by the share of its variance that is noise,

    ln p = c + tau^2 / (tau^2 + kappa * v) * (mean - c),

so a parameter the data pin down keeps its fit and one on a ridge of equal error goes to the
population. Unlike the hierarchical prior inside the search (which lost by 46-80 % on OpenACC,
session 23), the pull here is per driver: it depends on how much this driver's data say.
Every held-out episode (grouped folds inside the calibration parts, 80/20, the benchmark's test
parts never read) is fitted on its first 30 s and all of its 80 % under the prior GBIRL with a
population fits its intent under, and driven on its 20 % by

- ``single``: no bag (the reference); ``b5``: the bagged intent (the default at 30 s);
- ``js_prior@K``: ``b5`` pulled towards the centre of the prior it ran under (the fold's pooled
  centre where its check chose it, else the textbook IDM), ``kappa`` = K;
- ``js_textbook@K``: pulled towards the textbook IDM whatever the prior;
- ``js_mean@K``: pulled towards the training drivers' mean fit instead;
- ``nested``: ``js_textbook`` at the pull each fold's training drivers choose for that much
  data (``b5`` where they choose none), by the median of their own solo bags' scores, each
  shrunk with the spread of the drivers outside both folds (no held-out driver's data reach
  a choice).

No candidate is chosen here: one that wins on both files at both lengths is a candidate for a
nested check and then a default.

    python -m experiments bag-shrinkage --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.bench.population import GroupedPopulation, _held_out, part_of
from service.irl.baselines.idm import config_prior
from service.irl.config import GBIRLConfig
from service.irl.episode import Episode
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import NAMES, TEXTBOOK_PRIOR, IDMPrior
from service.irl.population import data_seconds, pooled_centre

from .bagshape import Search, bags_of, fitted_members
from .hierarchical_prior import spread
from .length_check import FIRST, Unit, fold_experiment, length_table

SECONDS: tuple[float | str, ...] = (30.0, "all")
REFERENCE = "single"
BAGS = 5
KAPPAS = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
CENTRES = ("prior", "textbook", "mean")
CANDIDATES = (
    "single",
    "b5",
    *(f"js_{c}@{k:g}" for c in CENTRES for k in KAPPAS),
)


def shrunk(members: np.ndarray, centre: np.ndarray, tau: np.ndarray, kappa: float) -> np.ndarray:
    """The bag's mean in log space pulled towards ``centre`` by each parameter's share of
    noise (jackknife variance of the leave-one-block-out members against ``tau``^2)."""
    logs = np.log(members)
    mean = logs.mean(axis=0)
    b = len(logs)
    noise = (b - 1) / b * ((logs - mean) ** 2).sum(axis=0)
    keep = tau**2 / (tau**2 + kappa * noise)
    return np.exp(centre + keep * (mean - centre))


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under every candidate (one row per fold), and, for the
    nested choice of another fold ``m``, their solo bags shrunk with the spread of the drivers
    in neither fold (``solo_for``): no score a fold's choice reads saw that fold's data."""
    cals, fold_of, k = unit
    intent = intent_idm_config(GBIRLConfig())
    train = [i for i, c in enumerate(cals) if fold_of[c.driver] != k]
    test = [i for i, c in enumerate(cals) if fold_of[c.driver] == k]
    pooled = pooled_centre([cals[i] for i in train], GBIRLConfig(), FIRST)
    grouped = GroupedPopulation(cals, fraction=FIRST, seed=0, centre="textbook")

    def spread_without(folds: set[int]) -> tuple[np.ndarray, np.ndarray]:
        targets: dict[str, list[np.ndarray]] = {}
        for i, c in enumerate(cals):  # a driver's whole-data fit: the last sample's target
            if fold_of[c.driver] not in folds:
                targets.setdefault(c.driver, []).append(grouped.episode_samples[i][-1].target)
        return spread(targets)

    mean, tau = spread_without({k})
    others = sorted(set(fold_of.values()) - {k})
    tau_without = {m: spread_without({k, m})[1] for m in others}

    def prior_for(seconds: float, data: list[Episode]) -> IDMPrior | None:
        if pooled.choice_at(seconds)[0]:
            return pooled.prior(seconds)
        return config_prior(intent, data)

    searches: list[Search] = []
    centres: dict[tuple[int, int], np.ndarray] = {}
    for i in test:
        first = cals[i].split(FIRST)[0]
        for j, length in enumerate(SECONDS):
            part = part_of(first, length)
            seconds = data_seconds(part)
            prior = prior_for(seconds, part)
            centres[(i, j)] = prior.centre if prior is not None else TEXTBOOK_PRIOR.centre
            searches.append((i, j, "single", part, prior))
            pop = pooled.choice_at(seconds)[0]
            for b, data in enumerate(bags_of(part, BAGS, 1)):
                if data:
                    searches.append((i, j, f"bag.{b}", data, prior_for(seconds, data)))
                    if pop:  # the solo bag (textbook prior), for the nested choice
                        searches.append((i, j, f"solo.{b}", data, config_prior(intent, data)))
    rows = fitted_members(searches, intent)
    scores: dict[int, dict[str, list[float]]] = {}
    solo_for: dict[int, dict[str, dict[str, list[float]]]] = {}
    for i in test:
        scores[i] = {c: [] for c in CANDIDATES}
        solo_for[i] = {str(m): {f"{kappa:g}": [] for kappa in (0.0, *KAPPAS)} for m in others}
        rest = cals[i].split(FIRST)[1]
        for j in range(len(SECONDS)):
            r = rows[(i, j)]
            single = r["single"][0]
            members = np.array(r.get("bag") or [single])
            solo = np.array(r.get("solo") or members)
            scores[i]["single"].append(_held_out(single, rest, intent))
            scores[i]["b5"].append(_held_out(np.exp(np.log(members).mean(0)), rest, intent))
            for kappa in KAPPAS:
                for name, centre in (
                    ("prior", centres[(i, j)]),
                    ("textbook", TEXTBOOK_PRIOR.centre),
                    ("mean", mean),
                ):
                    row = shrunk(members, centre, tau, kappa)
                    scores[i][f"js_{name}@{kappa:g}"].append(_held_out(row, rest, intent))
            for m in others:
                for kappa in (0.0, *KAPPAS):
                    row = shrunk(solo, TEXTBOOK_PRIOR.centre, tau_without[m], kappa)
                    solo_for[i][str(m)][f"{kappa:g}"].append(_held_out(row, rest, intent))
    return {
        "episode": f"fold {k}",
        "fold": k,
        "population": {
            "mean": dict(zip(NAMES, np.exp(mean).tolist(), strict=True)),
            "tau_log": dict(zip(NAMES, tau.tolist(), strict=True)),
        },
        "episodes": [
            {
                "episode": cals[i].name,
                "driver": cals[i].driver,
                "scores": scores[i],
                "solo_for": solo_for[i],
            }
            for i in test
        ],
    }


def nested_kappa(rows: list[dict[str, Any]]) -> dict[int, list[float]]:
    """Per fold and length, the pull (0: none) its training drivers' solo bags drive their
    later data best with, by the median, each scored with the spread of the drivers in
    neither fold."""
    out = {}
    for row in rows:
        k = row["fold"]
        train = [e for other in rows if other["fold"] != k for e in other["episodes"]]
        if not train:  # a single fold run (--limit 1): nothing to choose on, no pull
            out[k] = [0.0] * len(SECONDS)
            continue
        choice = []
        for j in range(len(SECONDS)):
            medians = {
                float(kappa): float(np.median([e["solo_for"][str(k)][kappa][j] for e in train]))
                for kappa in train[0]["solo_for"][str(k)]
            }
            choice.append(min(medians, key=lambda kappa: (medians[kappa], kappa)))
        out[k] = choice
    return out


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file and length, each candidate's median and its ratio to ``single``."""
    files = {}
    for name, rows in by_file.items():
        choices = nested_kappa(rows)
        for row in rows:
            for e in row["episodes"]:
                e["scores"]["nested"] = [
                    e["scores"]["b5" if not kappa else f"js_textbook@{kappa:g}"][j]
                    for j, kappa in enumerate(choices[row["fold"]])
                ]
        eps = [e for row in rows for e in row["episodes"]]
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, SECONDS, REFERENCE, "single"),
            "nested_kappa": {str(k): v for k, v in sorted(choices.items())},
            "populations": [row["population"] for row in rows],
            "per_episode": [
                {"episode": e["episode"], "driver": e["driver"], "scores": e["scores"]} for e in eps
            ],
        }
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "kappas": list(KAPPAS),
        "files": files,
    }


run = fold_experiment(fold_rows, summarise)
