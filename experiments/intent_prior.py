"""The strength of GBIRL's prior on its IDM intent, chosen on calibration data only.

    python -m experiments intent-prior --data A.csv --data B.csv [--limit N] [--workers K] [--json]

GBIRL's reward measures the driver's acceleration against an intended one, an IDM whose five
parameters are calibrated per episode. Calibrated without a prior, that IDM validates worse
than the textbook IDM on about a third of the real episodes (docs/irl.md): a short
calibration part in a narrow speed band leaves the parameters poorly identified and the
search lands where the part fits, not where the driver is. A prior towards the textbook
parameters (``GBIRLConfig.intent_prior_strength``, a MAP estimate) trades that against fit.

As the margin experiment does, this benchmark never looks at a validation part: on every
episode's calibration part (the first 70 %) the intent is calibrated with each strength on
its first 70 % and driven in closed loop behind the recorded leader on the rest, from the
observed state. Recommended: the lowest mean over files of (median with the strength) /
(median without a prior); ties go to the weaker prior.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from experiments.nested import CALIBRATION_FRACTION, Row, compare, experiment
from service.irl import Episode
from service.irl.baselines.idm import fit_idm
from service.irl.config import IDMConfig
from service.irl.idm import idm_spacing_errors, parameter_rows

STRENGTHS = (0.0, 0.03, 0.1, 0.3, 1.0)
NONE = "0"  # the reference: the classic calibration


def episode_scores(ep: Episode, strengths: Sequence[float] = STRENGTHS, seed: int = 0) -> Row:
    """Inner-validation spacing RMSPE of the intent calibrated with each prior strength."""
    t0 = time.perf_counter()
    cal, _ = ep.split(CALIBRATION_FRACTION)  # the validation part is never touched
    first, rest = cal.split(CALIBRATION_FRACTION)
    row: Row = {"episode": ep.name, "driver": ep.driver, "n_calibration": len(cal)}
    scores: dict[str, dict[str, Any]] = {}
    for strength in strengths:
        cfg = IDMConfig(seed=seed, prior_strength=strength)
        res = fit_idm([first], cfg)
        par = {k: float(v["value"]) for k, v in res.controller.parameters.items()}
        err = idm_spacing_errors(parameter_rows([par]), [rest], cfg.max_accel, cfg.max_decel)[0]
        scores[f"{strength:g}"] = {"spacing_rmspe": float(err), "parameters": par}
    row["strengths"] = scores
    row["seconds"] = time.perf_counter() - t0
    return row


def summarise(
    rows_by_file: dict[str, list[Row]], strengths: Sequence[float] = STRENGTHS
) -> dict[str, Any]:
    """Per-file medians and means for each strength, and the recommended strength."""
    keys = [f"{s:g}" for s in strengths]
    files, criterion = compare(
        rows_by_file,
        keys,
        NONE,
        lambda row, key: float(row["strengths"][key]["spacing_rmspe"]),
        label="no_prior",
    )
    # lowest criterion; among equal ones the weaker prior
    best = min(strengths, key=lambda s: (round(criterion[f"{s:g}"], 9), s))
    return {
        "criterion": "mean over files of median / median without a prior (lower is better)",
        "criterion_by_strength": criterion,
        "recommended_strength": best,
        "files": files,
    }


run = experiment(
    "intent-prior",
    "calibration part (first 70 %) of every episode only: the IDM intent calibrated on "
    "its first 70 % with each prior strength, driven on the rest",
    ("strengths", STRENGTHS),
    episode_scores,
    summarise,
    lambda row: ", ".join(f"{k} {v['spacing_rmspe']:.4f}" for k, v in row["strengths"].items()),
)
