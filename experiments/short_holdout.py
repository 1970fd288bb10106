"""Whether GBIRL's holdout choices should be skipped on very short data (the intent alone).

GBIRL chooses its reaction time and how far it may leave its IDM intent on the end of its
data (``selection.holdout_fraction``, 30 %). With 10 s of data that is 3 s: a choice made on
three seconds of one drive is noise, and a wrong one (a policy weight or a delay the rest of
the drive does not bear out) can drive far off. This compares, for drivers with the first
10 s and 30 s of their data, full GBIRL against its intent alone (one weight, 0, and no
delay), each without a population and with the population its fold gives (the check's row
for that much data, as ``persona bench coldstart`` applies it).

Protocol: that of ``length_check`` (grouped 5-fold by driver, the benchmark's folds; inside
each episode's calibration part, the first 80 % the driver's data and the last 20 % their
later data; each fold's population computed on the other folds' drivers; the benchmark's test
parts never read). A gate is a default only if the intent alone loses on no file at the
lengths it would apply to.

    python -m experiments short-holdout --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.bench.population import part_of
from service.bench.realdata import with_intent_prior
from service.irl import closed_loop, fit, spacing_rmspe
from service.irl.config import GBIRLConfig
from service.irl.population import as_intent_prior, data_seconds, pooled_centre

from .length_check import FIRST, Unit, fold_experiment

SECONDS = (10.0, 30.0)
PRIORS = ("solo", "population")
KINDS = ("gbirl", "intent")
INTENT_ALONE = {"selection": {"shrinkage_weights": [0.0], "reaction_delays_s": [0.0]}}


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes: every (prior, kind) at every length (one row per fold)."""
    cals, fold_of, k = unit
    pooled = pooled_centre([c for c in cals if fold_of[c.driver] != k], GBIRLConfig(), FIRST)
    episodes = []
    for cal in (c for c in cals if fold_of[c.driver] == k):
        first, rest = cal.split(FIRST)
        scores: dict[str, list[float]] = {}
        for length in SECONDS:
            part = part_of(first, length)
            seconds = data_seconds(part)
            for prior in PRIORS:
                for kind in KINDS:
                    cfg: dict[str, Any] = {"seed": 0, **(INTENT_ALONE if kind == "intent" else {})}
                    if prior == "population" and pooled.choice_at(seconds)[0]:
                        given = as_intent_prior(pooled.prior(seconds), f"fold{k}", "replace")
                        cfg = with_intent_prior(cfg, given)
                    res = fit("gbirl", part, cfg)
                    sim = closed_loop(
                        res.controller,
                        rest.leader_speed,
                        v0=rest.speed[0],
                        s0=rest.gap[0],
                        dt=rest.dt,
                    )
                    err = spacing_rmspe(sim["gap"], rest.gap)
                    scores.setdefault(f"{prior}/{kind}", []).append(float(err))
        episodes.append({"episode": cal.name, "driver": cal.driver, "scores": scores})
    return {"episode": f"fold {k}", "fold": k, "episodes": episodes}


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file, prior and length: GBIRL's and the intent's medians, and how often each wins."""
    files = {}
    for name, rows in by_file.items():
        eps = [e for row in rows for e in row["episodes"]]
        table: dict[str, Any] = {}
        for j, length in enumerate(SECONDS):
            for prior in PRIORS:
                g = np.array([e["scores"][f"{prior}/gbirl"][j] for e in eps])
                i = np.array([e["scores"][f"{prior}/intent"][j] for e in eps])
                table[f"{prior}@{length:g}"] = {
                    "gbirl_median": float(np.median(g)),
                    "intent_median": float(np.median(i)),
                    "intent_ratio": float(np.median(i) / np.median(g)),
                    "intent_better": int(np.sum(i < g - 1e-9)),
                    "intent_worse": int(np.sum(i > g + 1e-9)),
                    "gbirl_mean": float(np.mean(g)),
                    "intent_mean": float(np.mean(i)),
                }
        files[name] = {"episodes": len(eps), "table": table, "per_episode": eps}
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "files": files,
    }


run = fold_experiment(fold_rows, summarise)
