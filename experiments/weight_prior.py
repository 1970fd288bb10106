"""Whether a population prior over GBIRL's policy weight drives held-out drivers better than the
per-driver choice alone.

The policy weight w of u = w * u_GBIRL + (1 - w) * u_intent is, like the reaction delay, a
discrete choice (``selection.shrinkage_weights``) made on the driver's own held-out seconds,
w = 0 (the intent) the candidate to beat. Its empirical-Bayes prior is the population's
distribution over the weights, and its mode the weight with the lowest median error when every
training driver's GBIRL fit (on as much data as the new driver has) is driven with it. The rules
and the protocol are ``delay-prior``'s (:mod:`experiments.delay_prior`): ``simplest`` is w = 0,
``driver`` today's choice. Every fit here has no reaction delay, which is what the per-driver
delay choice keeps on these files at every length (``delay-prior``'s ``driver`` rule equals
``simplest`` on every episode).

    python -m experiments weight-prior --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from service.irl import Episode
from service.irl.config import GBIRLConfig
from service.irl.gbirl.fit import fit_once
from service.irl.gbirl.scoring import blend_policy, policy_score

from .delay_prior import discrete_row, rows_of_fold, summarise_folds
from .length_check import Unit, fold_experiment


def scores_by_weight(
    part: Sequence[Episode], later: Sequence[Episode], weights: np.ndarray, cfg: GBIRLConfig
) -> list[float]:
    """GBIRL fitted on ``part``, blended with its intent at each weight, and each blend's
    spacing RMSPE driving ``later`` from its observed start."""
    fitted = fit_once(part, cfg, None, None)
    scores = policy_score(
        blend_policy(fitted.controller, weights),
        len(weights),
        later,
        cfg,
        tail_fraction=0.0,
        selection_restarts=0,
    )
    return [float(s) for s in scores]


def episode_row(cal: Episode) -> dict[str, Any]:
    """:func:`~experiments.delay_prior.discrete_row` of the policy weight."""
    cfg = GBIRLConfig()
    weights = np.sort(np.asarray(cfg.selection.shrinkage_weights, float))
    return discrete_row(
        cal, weights.tolist(), lambda part, later, _: scores_by_weight(part, later, weights, cfg)
    )


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The policy weight's tables of the fold's episodes."""
    return rows_of_fold(unit, episode_row)


run = fold_experiment(fold_rows, summarise_folds)
