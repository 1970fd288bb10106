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
- ``js_mean@K``: pulled towards the training drivers' mean fit instead.

No candidate is chosen here: one that wins on both files at both lengths is a candidate for a
nested check and then a default.

    python -m experiments bag-shrinkage --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.bench.population import GroupedPopulation, _held_out, part_of
from service.irl.baselines.idm import calibrate_each, config_prior
from service.irl.config import GBIRLConfig
from service.irl.episode import Episode
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import NAMES, TEXTBOOK_PRIOR, IDMPrior, parameter_rows
from service.irl.population import data_seconds, pooled_centre

from .bagshape import bags_of
from .hierarchical_prior import spread
from .length_check import FIRST, Unit, fold_experiment, length_table

SECONDS: tuple[float | str, ...] = (30.0, "all")
REFERENCE = "single"
BAGS = 5
KAPPAS = (0.5, 1.0, 2.0, 4.0)
CANDIDATES = (
    "single",
    "b5",
    *(f"js_prior@{k:g}" for k in KAPPAS),
    *(f"js_mean@{k:g}" for k in KAPPAS),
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
    """The held-out fold's episodes under every candidate (one row per fold)."""
    cals, fold_of, k = unit
    intent = intent_idm_config(GBIRLConfig())
    train = [i for i, c in enumerate(cals) if fold_of[c.driver] != k]
    test = [i for i, c in enumerate(cals) if fold_of[c.driver] == k]
    pooled = pooled_centre([cals[i] for i in train], GBIRLConfig(), FIRST)
    grouped = GroupedPopulation(cals, fraction=FIRST, seed=0, centre="textbook")
    targets: dict[str, list[np.ndarray]] = {}
    for i in train:  # a driver's whole-data fit: the last sample's target
        targets.setdefault(cals[i].driver, []).append(grouped.episode_samples[i][-1].target)
    mean, tau = spread(targets)

    def prior_for(seconds: float, data: list[Episode]) -> IDMPrior | None:
        if pooled.choice_at(seconds)[0]:
            return pooled.prior(seconds)
        return config_prior(intent, data)

    searches: list[tuple[int, int, str, list[Episode], IDMPrior | None]] = []
    centres: dict[tuple[int, int], np.ndarray] = {}
    for i in test:
        first = cals[i].split(FIRST)[0]
        for j, length in enumerate(SECONDS):
            part = part_of(first, length)
            seconds = data_seconds(part)
            prior = prior_for(seconds, part)
            centres[(i, j)] = prior.centre if prior is not None else TEXTBOOK_PRIOR.centre
            searches.append((i, j, "single", part, prior))
            for b, data in enumerate(bags_of(part, BAGS, 1)):
                if data:
                    searches.append((i, j, f"bag.{b}", data, prior_for(seconds, data)))
    fitted = calibrate_each([s[3] for s in searches], intent, [s[4] for s in searches])
    rows: dict[tuple[int, int], dict[str, list[np.ndarray]]] = {}
    for (i, j, name, _, _), (par, _, _) in zip(searches, fitted, strict=True):
        rows.setdefault((i, j), {}).setdefault(name.split(".")[0], []).append(
            parameter_rows([par])[0]
        )
    scores: dict[int, dict[str, list[float]]] = {}
    for i in test:
        scores[i] = {c: [] for c in CANDIDATES}
        rest = cals[i].split(FIRST)[1]
        for j in range(len(SECONDS)):
            single = rows[(i, j)]["single"][0]
            members = np.array(rows[(i, j)].get("bag") or [single])
            scores[i]["single"].append(_held_out(single, rest, intent))
            scores[i]["b5"].append(_held_out(np.exp(np.log(members).mean(0)), rest, intent))
            for kappa in KAPPAS:
                for name, centre in (("js_prior", centres[(i, j)]), ("js_mean", mean)):
                    row = shrunk(members, centre, tau, kappa)
                    scores[i][f"{name}@{kappa:g}"].append(_held_out(row, rest, intent))
    return {
        "episode": f"fold {k}",
        "fold": k,
        "population": {
            "mean": dict(zip(NAMES, np.exp(mean).tolist(), strict=True)),
            "tau_log": dict(zip(NAMES, tau.tolist(), strict=True)),
        },
        "episodes": [
            {"episode": cals[i].name, "driver": cals[i].driver, "scores": scores[i]} for i in test
        ],
    }


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file and length, each candidate's median and its ratio to ``single``."""
    files = {}
    for name, rows in by_file.items():
        eps = [e for row in rows for e in row["episodes"]]
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, SECONDS, REFERENCE, "single"),
            "populations": [row["population"] for row in rows],
            "per_episode": eps,
        }
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "kappas": list(KAPPAS),
        "files": files,
    }


run = fold_experiment(fold_rows, summarise)
