"""``weight-prior`` with today's population intent: each fold's population (its own centre and
check, as ``persona bench population`` builds it from the other folds' drivers) gives every
held-out driver's intent the prior GBIRL with a population would fit it under, for as many
seconds of data as the driver has (the pooled centre at the check's strength where the check
chose it, else the textbook prior; the ridge's prior ships at strength 0). The rules, the
protocol and the table are :mod:`experiments.weight_prior`'s.

    python -m experiments weight-prior-population --data ring_road_tucson.csv \\
        --data openacc_zalazone.csv
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from service.irl import Episode
from service.irl.config import GBIRLConfig
from service.irl.population import PooledCentre, as_intent_prior, pooled_centre

from .delay_prior import discrete_row, summarise_folds
from .length_check import FIRST, Unit, fold_experiment
from .weight_prior import scores_by_weight


def config_for(cfg: GBIRLConfig, pooled: PooledCentre, seconds: float) -> GBIRLConfig:
    """``cfg`` with the intent's prior GBIRL with this population gives a driver with
    ``seconds`` of data (``PopulationModel.intent_prior_from`` at the ridge's strength 0)."""
    if not pooled.choice_at(seconds)[0]:
        return cfg
    prior = as_intent_prior(pooled.prior(seconds), "population", combine="replace")
    return cfg.model_copy(update={"reward": cfg.reward.model_copy(update={"intent_prior": prior})})


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes' weight tables under their fold's population."""
    cals, fold_of, k = unit
    cfg = GBIRLConfig()
    pooled = pooled_centre([c for c in cals if fold_of[c.driver] != k], cfg, FIRST)
    weights = np.sort(np.asarray(cfg.selection.shrinkage_weights, float))

    def scores(part: Sequence[Episode], later: Sequence[Episode], seconds: float) -> list[float]:
        return scores_by_weight(part, later, weights, config_for(cfg, pooled, seconds))

    rows = [discrete_row(cal, weights.tolist(), scores) for cal in cals if fold_of[cal.driver] == k]
    return {"episode": f"fold {k}", "episodes": rows, "pooled": pooled.to_dict()}


run = fold_experiment(fold_rows, summarise_folds)
