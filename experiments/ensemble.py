"""Whether an ensemble of intents, averaged in the action, drives a driver's later data better
than the one intent fitted on all of their data: bagging against the variance of short fits.

The cold start at 30 s (GBIRL 0.95 × calibrated IDM on OpenACC, 0.98 × on the ring; the issue's
target 0.8 ×) is a problem of variance: a five-parameter IDM fitted on 30 s of one drive pins
some parameters down and leaves others on a ridge of equal error, and the prior's strength
that would steady them cannot be chosen (no strength wins on both files, docs/benchmarks.md).
Bagging (Breiman 1996) averages fits that each saw a different part of the data, so what one
window's noise pushed a parameter to is outvoted by the others. Here every held-out episode
(grouped folds inside the calibration parts, 80/20, the benchmark's test parts never read) is
fitted on its first 10 s, 30 s and all of its 80 % and driven on its 20 % by

- ``single``: GBIRL solo's intent, the textbook prior at 0.3 (the reference);
- ``idm``: calibrated IDM, the baseline the cold start is judged against;
- ``bag``: the mean acceleration of ``BAGS`` intents, each fitted on the data without one
  contiguous ``1/BAGS`` of it (leave-one-block-out: the drive's order kept inside each block);
- ``bag+single``: the same with the full fit as one more member;
- ``bag_params``: one IDM, the mean of the bag's parameters in log space (deployable as today's
  intent, no new controller);
- ``strengths``: the mean acceleration of the full-data fits under the textbook prior at
  each of ``STRENGTHS`` (a model average over the strength no check could choose);
- ``pop_single``, ``pop_bag``, ``pop_bag_params``: ``single``, ``bag`` and ``bag_params`` under
  the prior GBIRL with a population fits its intent under (the fold's pooled centre at the
  check's strength where its check chose it for that much data, else the textbook prior; every
  bag member under the full fit's prior).

Each member's acceleration is clipped to the vehicle's bounds before the mean (what it would
do alone). No candidate is chosen here: one that wins on both files at every length is a
candidate for a default, to be checked on the benchmark's own protocol.

    python -m experiments ensemble --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from service.bench.population import part_of
from service.irl import closed_loop, fit, spacing_rmspe
from service.irl.baselines.idm import calibrate_each, config_prior
from service.irl.config import GBIRLConfig, IDMConfig
from service.irl.episode import Episode, simulate, without_block
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import NAMES, TEXTBOOK_PRIOR, IDMPrior, parameter_rows, population_policy
from service.irl.population import data_seconds, pooled_centre

from .length_check import FIRST, Unit, fold_experiment, length_table

SECONDS: tuple[float | str, ...] = (10.0, 30.0, "all")
BAGS = 5
STRENGTHS = (0.3, 1.0, 3.0, 10.0)
REFERENCE = "single"
CANDIDATES = (
    "single",
    "idm",
    "bag",
    "bag+single",
    "bag_params",
    "strengths",
    "pop_single",
    "pop_bag",
    "pop_bag_params",
)


def ensemble_rmspe(rows: np.ndarray, rest: Episode, intent: IDMConfig) -> float:
    """Closed-loop spacing RMSPE on ``rest`` (from its start, leader as in the benchmark's
    loop) of the controller whose acceleration is the mean of the IDMs in ``rows`` (each
    clipped to the bounds first; a member that breaks down brakes fully, as in the loop)."""
    k, max_accel, max_decel = len(rows), intent.max_accel, intent.max_decel
    members = population_policy(np.asarray(rows, float), max_decel)

    def policy(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        acc = members(*(np.repeat(x, k) for x in (s, v, vl, ap)))
        acc = np.minimum(np.fmax(acc, -max_decel), max_accel)
        return acc.reshape(len(s), k).mean(axis=1)

    sim = simulate(
        policy,
        rest.leader_speed,
        v0=rest.speed[0],
        s0=rest.gap[0],
        dt=rest.dt,
        max_accel=max_accel,
        max_decel=max_decel,
        leader_motion=intent.leader_motion,
    )
    return spacing_rmspe(sim["gap"][0], rest.gap)


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under every candidate (one row per fold)."""
    cals, fold_of, k = unit
    intent = intent_idm_config(GBIRLConfig())
    by_strength = [dataclasses.replace(TEXTBOOK_PRIOR, strength=s) for s in STRENGTHS]
    test = [i for i, c in enumerate(cals) if fold_of[c.driver] == k]
    pooled = pooled_centre([c for c in cals if fold_of[c.driver] != k], GBIRLConfig(), FIRST)
    searches: list[tuple[int, int, str, list[Episode], IDMPrior | None]] = []
    for i in test:
        first = cals[i].split(FIRST)[0]
        for j, length in enumerate(SECONDS):
            part = part_of(first, length)
            searches.append((i, j, "single", part, config_prior(intent, part)))
            for b in range(BAGS):
                data = without_block(part, b, BAGS)
                searches.append((i, j, f"bag{b}", data, config_prior(intent, data)))
            for s, prior in zip(STRENGTHS, by_strength, strict=True):
                searches.append((i, j, f"strength{s:g}", part, prior))
            seconds = data_seconds(part)
            if pooled.choice_at(seconds)[0]:  # else the population's intent is the textbook's
                pop = pooled.prior(seconds)
                searches.append((i, j, "pop", part, pop))
                for b in range(BAGS):
                    searches.append((i, j, f"pop_bag{b}", without_block(part, b, BAGS), pop))
    fitted = calibrate_each([s[3] for s in searches], intent, [s[4] for s in searches])
    rows: dict[tuple[int, int], dict[str, np.ndarray]] = {}
    for (i, j, name, _, _), (par, _, _) in zip(searches, fitted, strict=True):
        rows.setdefault((i, j), {})[name] = parameter_rows([par])[0]
    scores: dict[int, dict[str, list[float]]] = {}
    members: dict[int, list[dict[str, Any]]] = {}
    for i in test:
        scores[i] = {c: [] for c in CANDIDATES}
        members[i] = []
        first, rest = cals[i].split(FIRST)
        for j, length in enumerate(SECONDS):
            r = rows[(i, j)]
            bag = np.array([r[f"bag{b}"] for b in range(BAGS)])
            strengths = np.array([r[f"strength{s:g}"] for s in STRENGTHS])
            idm = fit("idm", part_of(first, length), {"seed": 0})
            sim = closed_loop(
                idm.controller, rest.leader_speed, v0=rest.speed[0], s0=rest.gap[0], dt=rest.dt
            )
            scores[i]["single"].append(ensemble_rmspe(r["single"][None], rest, intent))
            scores[i]["idm"].append(spacing_rmspe(sim["gap"], rest.gap))
            scores[i]["bag"].append(ensemble_rmspe(bag, rest, intent))
            scores[i]["bag+single"].append(
                ensemble_rmspe(np.vstack([bag, r["single"][None]]), rest, intent)
            )
            log_mean = np.exp(np.log(bag).mean(axis=0))
            scores[i]["bag_params"].append(ensemble_rmspe(log_mean[None], rest, intent))
            scores[i]["strengths"].append(ensemble_rmspe(strengths, rest, intent))
            if "pop" in r:
                pop_bag = np.array([r[f"pop_bag{b}"] for b in range(BAGS)])
                fits = (r["pop"], pop_bag, np.exp(np.log(pop_bag).mean(axis=0)))
                scores[i]["pop_single"].append(ensemble_rmspe(fits[0][None], rest, intent))
                scores[i]["pop_bag"].append(ensemble_rmspe(fits[1], rest, intent))
                scores[i]["pop_bag_params"].append(ensemble_rmspe(fits[2][None], rest, intent))
            else:
                for name in ("single", "bag", "bag_params"):
                    scores[i][f"pop_{name}"].append(scores[i][name][-1])
            members[i].append(
                {
                    "seconds": length,
                    "single": dict(zip(NAMES, r["single"].tolist(), strict=True)),
                    "bag_log_sd": dict(zip(NAMES, np.log(bag).std(0).tolist(), strict=True)),
                }
            )
    return {
        "episode": f"fold {k}",
        "fold": k,
        "pooled": pooled.to_dict(),
        "episodes": [
            {
                "episode": cals[i].name,
                "driver": cals[i].driver,
                "scores": scores[i],
                "members": members[i],
            }
            for i in test
        ],
    }


def nested_choice(rows: list[dict[str, Any]]) -> dict[int, list[bool]]:
    """Per fold and length, whether its training drivers (the other folds' episodes) drive
    their later data better with the bagged intent (``bag_params``) than with the one fit
    (``single``), by the median: the population's check's rule (no margin). Both are fits of
    each driver alone, so no held-out driver's data reaches a choice."""
    out = {}
    for row in rows:
        train = [e for other in rows if other["fold"] != row["fold"] for e in other["episodes"]]
        out[row["fold"]] = [
            bool(
                np.median([e["scores"]["bag_params"][j] for e in train])
                < np.median([e["scores"]["single"][j] for e in train])
            )
            for j in range(len(SECONDS))
        ]
    return out


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file and length, each candidate's median and its ratio to ``single``, with
    ``nested``: the population's intent bagged at the lengths its fold's training drivers
    chose bagging for (:func:`nested_choice`)."""
    files = {}
    for name, rows in by_file.items():
        choices = nested_choice(rows)
        for row in rows:
            for e in row["episodes"]:
                e["scores"]["nested"] = [
                    e["scores"]["pop_bag_params" if bag else "pop_single"][j]
                    for j, bag in enumerate(choices[row["fold"]])
                ]
        eps = [e for row in rows for e in row["episodes"]]
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, SECONDS, REFERENCE, "single"),
            "nested_bagging": {str(k): v for k, v in sorted(choices.items())},
            "per_episode": [
                {"episode": e["episode"], "driver": e["driver"], "scores": e["scores"]} for e in eps
            ],
        }
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "bags": BAGS,
        "strengths": list(STRENGTHS),
        "files": files,
    }


run = fold_experiment(fold_rows, summarise)
