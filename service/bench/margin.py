"""GBIRL's selection margin, chosen on calibration data only.

    persona bench margin --data A.csv --data B.csv [--limit N] [--workers K] [--json]

GBIRL leaves its simplest candidate (no reaction delay, policy weight 0: the calibrated IDM
intent) only when a richer one is better on held-out data by ``selection_margin``. Held-out
parts are short, so the margin trades noise against gains, and choosing it on the benchmark's
validation parts would tune on the test data. This benchmark never looks at them.

For every episode only its calibration part (the first 70 %, which every algorithm is fitted on
in ``persona bench realdata``) is used. It is split again in time at 70 %: on the first part
GBIRL makes its choices exactly as in a fit (its own time split inside that part), once per
candidate margin; the controller each choice yields is fitted on the whole first part and driven
in closed loop behind the recorded leader on the rest, from the observed state. Choices are
cached, so a margin costs nothing beyond the fits of the distinct delays it picks.

The recommended margin is the one with the lowest mean over files of (median spacing RMSPE
with that margin) / (median of the intent alone); ties go to the larger margin. The criterion
is the benchmark's own headline statistic, per file, so each file counts once whatever its
number of episodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from service.bench.nested import CALIBRATION_FRACTION, Row, compare, run_nested
from service.irl import Episode
from service.irl.config import GBIRLConfig
from service.irl.gbirl import HoldoutSelection, blended, fit_with_delay, spacing_of

MARGINS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1)
INTENT = "intent"  # the reference: never leave the simplest candidate


def episode_scores(
    ep: Episode, margins: Sequence[float] = MARGINS, config: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Inner-validation spacing RMSPE of GBIRL's choice with each margin on one episode."""
    t0 = time.perf_counter()
    cfg = GBIRLConfig(**{"seed": 0, **(config or {})})
    cal, _ = ep.split(CALIBRATION_FRACTION)  # the validation part is never touched
    first, rest = cal.split(1 - cfg.holdout_fraction)
    row: dict[str, Any] = {"episode": ep.name, "driver": ep.driver, "n_calibration": len(cal)}
    selection = HoldoutSelection.of([first], cfg)
    if selection is None:
        row["skipped"] = "calibration part too short for a nested split"
        return row
    fitted: dict[float, Any] = {}
    choices: dict[str, dict[str, float]] = {}
    for key, margin in [(INTENT, None), *((f"{m:g}", m) for m in margins)]:
        delay_s, weight = (0.0, 0.0) if margin is None else selection.choose(margin)
        if delay_s not in fitted:
            fitted[delay_s] = fit_with_delay([first], cfg, delay_s)
        err = spacing_of(blended(fitted[delay_s], weight), rest)
        choices[key] = {"reaction_delay_s": delay_s, "policy_weight": weight, "spacing_rmspe": err}
    row["choices"] = choices
    row["seconds"] = time.perf_counter() - t0
    return row


def summarise(
    rows_by_file: dict[str, list[dict[str, Any]]], margins: Sequence[float] = MARGINS
) -> dict[str, Any]:
    """Per-file medians and means for each margin, and the recommended margin."""
    keys = [INTENT, *(f"{m:g}" for m in margins)]
    files, criterion = compare(rows_by_file, keys, INTENT, _score, label=INTENT, group="margins")
    by_margin = {f"{m:g}": criterion[f"{m:g}"] for m in margins}
    # lowest criterion; among equal ones the larger (more conservative) margin
    best = min(margins, key=lambda m: (round(by_margin[f"{m:g}"], 9), -m))
    return {
        "criterion": "mean over files of median / median of the intent alone (lower is better)",
        "criterion_by_margin": by_margin,
        "recommended_margin": best,
        "files": files,
    }


def _score(row: Row, key: str) -> float:
    return float(row["choices"][key]["spacing_rmspe"])


def _describe(row: Row) -> str:
    ch = row.get("choices", {})
    return ", ".join(f"{k} {v['spacing_rmspe']:.4f}" for k, v in ch.items()) or row.get(
        "skipped", ""
    )


def run(
    data: Sequence[str],
    limit: int | None = None,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    return run_nested(
        "margin",
        "calibration part (first 70 %) of every episode only: GBIRL's choices made on its "
        "first 70 % for each margin, the chosen controller driven on the rest",
        ("margins", MARGINS),
        episode_scores,
        summarise,
        _describe,
        data,
        limit=limit,
        seed=seed,
        workers=workers,
        progress=progress,
    )
