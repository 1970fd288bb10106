"""Whether a population prior over the reaction delay drives held-out drivers better than the
per-driver choice alone.

Issue 18 asks for a hierarchical prior over every personal parameter, the reaction delay among
them. Today a driver's delay is chosen on their own held-out seconds, leaving "no delay" only
if another candidate beats it there by the selection margin; with less than
``selection.min_holdout_s`` held out (a 10-second demonstration) it is not chosen at all and the
controller has none. The delay is a discrete parameter (``selection.reaction_delays_s``), so its
empirical-Bayes prior is the population's distribution over the candidates, and its mode the
population's delay: the candidate with the lowest median error when every training driver is
calibrated with it on as much data as the new driver has (one mode per length of data). The
rules compared, for each held-out episode and each length of its data:

- ``simplest``: no delay at all (the first candidate);
- ``driver``: today's choice (the driver's own held-out part, "no delay" the candidate to beat;
  no delay when too little is held out);
- ``population``: the population's delay for that length, whatever the driver's data say;
- ``hierarchical``: the driver's own choice with the population's delay as the candidate to
  beat (the prior's mode), and the population's delay when too little is held out.

Every rule's delay is then used to calibrate the intent (the textbook prior, GBIRL solo's intent)
on the episode's data and drive its later data with it. Protocol as in ``length-check``:
grouped K-fold by driver (the benchmark's folds, seed 0); inside each calibration part (its
first 70 %; the benchmark's test part is never read) the first 80 % is the driver's data and the
last 20 % their later data. A rule is a default only if it loses on no file at no length.

    python -m experiments delay-prior --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from service.bench.population import FOLDS, checked_folds, part_of
from service.irl import Episode
from service.irl.baselines.idm import calibrate_by_delay
from service.irl.config import GBIRLConfig
from service.irl.episode import delay_steps
from service.irl.gbirl.problem import intent_idm_config
from service.irl.gbirl.selection import holdout_split, prefer_simplest, seconds_of
from service.irl.idm import idm_spacing_errors_by_delay, parameter_rows

from .length_check import FIRST, Unit, fold_experiment, length_table

SECONDS: tuple[float | str, ...] = (10.0, 30.0, "all")
RULES = (
    "simplest",
    "driver",
    "population",
    "hierarchical",
    "population_margin",
    "hierarchical_margin",
)
REFERENCE = "driver"


def candidates(cfg: GBIRLConfig, dt: float) -> list[float]:
    """The delay candidates as the selection has them: whole steps, no delay first."""
    delays = cfg.selection.reaction_delays_s
    return sorted({round(delay_steps(d, dt) * dt, 6) for d in delays} | {0.0})


def scores_by_delay(
    part: Sequence[Episode], later: Sequence[Episode], delays: Sequence[float], cfg: GBIRLConfig
) -> list[float]:
    """The intent calibrated on ``part`` with each delay, and its spacing RMSPE driving
    ``later`` with that delay."""
    intent = intent_idm_config(cfg)
    fitted = calibrate_by_delay(part, intent, delays)
    errors = idm_spacing_errors_by_delay(
        [parameter_rows([par]) for par, _, _ in fitted],
        delays,
        later,
        intent.max_accel,
        intent.max_decel,
        leader_motion=intent.leader_motion,
    )
    return [float(e[0]) for e in errors]


# each value's error on the later episodes after fitting on the data; the last argument: how
# many seconds of data the driver has (the population's prior depends on it)
Scores = Callable[[Sequence[Episode], Sequence[Episode], float], list[float]]


def discrete_row(cal: Episode, values: Sequence[float], scores: Scores) -> dict[str, Any]:
    """Per length of the episode's data: every value's score on its later data (``later``),
    and every value's score in the driver's own holdout split of that data (``own``; None
    when too little is held out for the selection to run). ``scores(data, later, seconds)``:
    each value's error on ``later`` after fitting on ``data``, for a driver with ``seconds`` of
    data (the length's, also when ``data`` is its holdout split's first part)."""
    cfg = GBIRLConfig()
    first, rest = cal.split(FIRST)
    later: list[list[float]] = []
    own: list[list[float] | None] = []
    for length in SECONDS:
        part = part_of(first, length)
        seconds = seconds_of(part)
        later.append(scores(part, [rest], seconds))
        split = holdout_split(part, cfg)
        if split is not None and seconds_of(split[1]) >= cfg.selection.min_holdout_s:
            own.append(scores(split[0], split[1], seconds))
        else:
            own.append(None)
    return {
        "episode": cal.name,
        "driver": cal.driver,
        "values": list(values),
        "later": later,
        "own": own,
    }


def episode_row(cal: Episode) -> dict[str, Any]:
    """:func:`discrete_row` of the reaction delay."""
    cfg = GBIRLConfig()
    delays = candidates(cfg, float(cal.dt))
    return discrete_row(
        cal, delays, lambda part, later, _: scores_by_delay(part, later, delays, cfg)
    )


def population_modes(rows: Sequence[dict[str, Any]], margin: float = 0.0) -> list[int]:
    """Per length: the index of the delay with the lowest median later-data error over
    ``rows`` (the training drivers), no delay unless another beats it by ``margin``."""
    return [
        prefer_simplest(np.median([r["later"][j] for r in rows], axis=0), margin)
        for j in range(len(SECONDS))
    ]


def choose(rule: str, own: Sequence[float] | None, mode: int, margin: float) -> int:
    """The delay's index under ``rule`` given the driver's own held-out scores and the
    population's mode."""
    if rule == "simplest":
        return 0
    if rule.startswith("population"):
        return mode
    reference = 0 if rule == "driver" else mode
    if own is None:
        return reference
    scores = np.asarray(own, float)
    # prefer_simplest with the reference candidate first
    order = [reference] + [i for i in range(len(scores)) if i != reference]
    return order[prefer_simplest(scores[order], margin)]


def fold_scores(rows: list[dict[str, Any]], fold_of: dict[str, int]) -> list[dict[str, Any]]:
    """Every episode's score under every rule, each with its fold's population delays."""
    margin = GBIRLConfig().selection.selection_margin
    out = []
    for k in sorted(set(fold_of.values())):
        train = [r for r in rows if fold_of[r["driver"]] != k]
        modes = population_modes(train)
        strict = population_modes(train, margin)
        for r in (r for r in rows if fold_of[r["driver"]] == k):
            picks = {
                rule: [
                    choose(rule, r["own"][j], (strict if "margin" in rule else modes)[j], margin)
                    for j in range(len(SECONDS))
                ]
                for rule in RULES
            }
            out.append(
                {
                    "episode": r["episode"],
                    "driver": r["driver"],
                    "fold": k,
                    "population_value": [r["values"][m] for m in modes],
                    "population_value_with_margin": [r["values"][m] for m in strict],
                    "value": {rule: [r["values"][i] for i in p] for rule, p in picks.items()},
                    "scores": {
                        rule: [r["later"][j][i] for j, i in enumerate(p)]
                        for rule, p in picks.items()
                    },
                }
            )
    return out


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The table: per file and length, each rule's median and its ratio to today's."""
    files: dict[str, Any] = {}
    for name, rows in by_file.items():
        fold_of = checked_folds([r["driver"] for r in rows], FOLDS, 0)
        eps = fold_scores(rows, fold_of)
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, SECONDS, REFERENCE, "driver"),
            "population_value": {
                str(k): next(e["population_value"] for e in eps if e["fold"] == k)
                for k in sorted(set(fold_of.values()))
            },
            "episodes_detail": eps,
            "tables": rows,
        }
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "files": files,
        "loses_somewhere": {
            rule: any(
                t[rule]["median_spacing_rmspe"] > t[REFERENCE]["median_spacing_rmspe"] + 1e-12
                for f in files.values()
                for t in f["lengths"].values()
            )
            for rule in RULES
            if rule != REFERENCE
        },
    }


def rows_of_fold(unit: Unit, row: Callable[[Episode], dict[str, Any]]) -> dict[str, Any]:
    """``row`` (a calibration part's tables of a discrete parameter: ``values``, ``later``,
    ``own``) of each of the fold's episodes."""
    cals, fold_of, k = unit
    return {"episode": f"fold {k}", "episodes": [row(c) for c in cals if fold_of[c.driver] == k]}


def summarise_folds(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """:func:`summarise` of the folds' episodes, with each fold's population check where it
    has one (``pooled``)."""
    out = summarise(
        {f: [e for row in rows for e in row["episodes"]] for f, rows in by_file.items()}
    )
    for f, rows in by_file.items():
        if any("pooled" in row for row in rows):
            out["files"][f]["checks"] = {row["episode"]: row["pooled"] for row in rows}
    return out


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The reaction delay's tables of the fold's episodes."""
    return rows_of_fold(unit, episode_row)


run = fold_experiment(fold_rows, summarise_folds)
