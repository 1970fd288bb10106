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
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import numpy as np

from service.bench.realdata import load_episodes, select
from service.irl import Episode
from service.irl.config import GBIRLConfig
from service.irl.gbirl import HoldoutSelection, blended, fit_with_delay, spacing_of

MARGINS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1)
INTENT = "intent"  # the reference: never leave the simplest candidate
CALIBRATION_FRACTION = 0.7  # the realdata protocol's split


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
    files: dict[str, Any] = {}
    for name, rows in rows_by_file.items():
        ok = [r for r in rows if "choices" in r]
        per = {k: np.array([r["choices"][k]["spacing_rmspe"] for r in ok]) for k in keys}
        ref = per[INTENT]
        files[name] = {
            "episodes": len(ok),
            "skipped": len(rows) - len(ok),
            "margins": {
                k: {
                    "median_spacing_rmspe": float(np.median(v)),
                    "mean_spacing_rmspe": float(np.mean(v)),
                    "better_than_intent": int(np.sum(v < ref - 1e-9)),
                    "worse_than_intent": int(np.sum(v > ref + 1e-9)),
                    "median_ratio_to_intent": float(np.median(v) / np.median(ref)),
                }
                for k, v in per.items()
            },
        }
    criterion = {
        f"{m:g}": float(
            np.mean([f["margins"][f"{m:g}"]["median_ratio_to_intent"] for f in files.values()])
        )
        for m in margins
    }
    # lowest criterion; among equal ones the larger (more conservative) margin
    best = min(margins, key=lambda m: (round(criterion[f"{m:g}"], 9), -m))
    return {
        "criterion": "mean over files of median / median of the intent alone (lower is better)",
        "criterion_by_margin": criterion,
        "recommended_margin": best,
        "files": files,
    }


def run(
    data: Sequence[str],
    limit: int | None = None,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    t0 = time.perf_counter()
    jobs = [(path, ep) for path in data for ep in select(load_episodes(path), limit, seed)]
    rows: dict[str, list[dict[str, Any]]] = {path: [] for path in data}
    # spawn: the workers start clean of this process's torch threads
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        futures = [(path, pool.submit(episode_scores, ep)) for path, ep in jobs]
        for i, (path, fut) in enumerate(futures):
            row = fut.result()
            rows[path].append(row)
            if progress:
                ch = row.get("choices", {})
                progress(
                    f"[{i + 1}/{len(jobs)}] {row['episode']}: "
                    + ", ".join(f"{k} {v['spacing_rmspe']:.4f}" for k, v in ch.items())
                )
    named = {path.replace("\\", "/").rsplit("/", 1)[-1]: r for path, r in rows.items()}
    return {
        "benchmark": "margin",
        "protocol": (
            "calibration part (first 70 %) of every episode only: GBIRL's choices made on its "
            "first 70 % for each margin, the chosen controller driven on the rest"
        ),
        "margins": list(MARGINS),
        **summarise(named),
        "seconds": round(time.perf_counter() - t0, 1),
        "per_episode": named,
    }
