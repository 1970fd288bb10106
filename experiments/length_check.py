"""Whether the population's check should also choose the intent's prior per length of data.

The population's own centre (``service.irl.population.PooledCentre``) replaces the textbook
centre, at the textbook's strength, where its check on the training drivers' later data says
so, one decision for every length of data. With 10 s of a ring driver's stop-and-go there is
next to nothing to calibrate on, and the population's IDM itself may drive better than any
calibration; on other traffic the textbook may do better at one length and worse at another.
The check's rows by length (``CHECK_ROWS``: the textbook prior against the pooled centre at
the textbook's strength and at ``CHECK_STRENGTHS``) let the population say so itself.

Protocol: grouped K-fold by driver (the benchmark's folds and seed); inside each episode's
calibration part (its first 70 %; the benchmark's test part is never read) the first 80 %
plays the driver's data and the last 20 % the later data, as in ``persona bench population``.
Each fold's population (its pooled centre and check) is computed on the other folds' drivers;
each of the fold's episodes is calibrated on the first 10 s, 30 s and all of its 80 % under

- ``textbook``: the textbook prior alone (GBIRL solo's intent),
- ``whole``: the population's choice made on whole parts only (the default before the rows),
- ``by_length``: the choice of the check's row for that much data, rows at 10 s and 30 s,
- ``rows_10``: the same with the 10-s row alone (the default, ``CHECK_ROWS``),

and driven on the 20 %. A choice is the default only if it loses on no file at no length.

    python -m experiments length-check --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from service.bench.population import FOLDS, _held_out, checked_folds, part_of
from service.irl import Episode
from service.irl.baselines.idm import calibrate_by_delay
from service.irl.config import GBIRLConfig
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import TEXTBOOK_PRIOR, IDMPrior, parameter_rows
from service.irl.population import CHECK_ROWS, PooledCentre, data_seconds, pooled_centre

from .nested import CALIBRATION_FRACTION, map_episodes

SECONDS: tuple[float | str, ...] = (10.0, 30.0, "all")
CHOICES = ("textbook", "whole", "by_length", "rows_10")
# the rows the check is run with: the default's (10 s) and one at 30 s
ROWS = (*CHECK_ROWS, (30.0, math.sqrt(30.0 * 60.0)))
FIRST = 0.8  # of a calibration part: the driver's data; the rest: their later data

Unit = tuple[list[Episode], dict[str, int], int]


def folds(episodes: list[Episode]) -> list[Unit]:
    """One unit per fold: every calibration part, each driver's fold, the fold's index."""
    cals = [ep.split(CALIBRATION_FRACTION)[0] for ep in episodes]
    fold_of = checked_folds([ep.driver for ep in cals], FOLDS, 0)
    return [(cals, fold_of, k) for k in sorted(set(fold_of.values()))]


def map_folds(
    data: Sequence[str],
    fn: Callable[[Unit], dict[str, Any]],
    *,
    limit: int | None,
    workers: int | None,
    progress: Callable[[str], None] | None,
) -> dict[str, list[dict[str, Any]]]:
    """``fn`` on each file's folds (the first ``limit``) in worker processes: its rows (one
    per fold, each holding its ``episodes``) by file name."""
    return map_episodes(
        data,
        fn,
        limit=limit,
        seed=0,
        workers=workers,
        describe=lambda row: f"{len(row['episodes'])} episodes",
        progress=progress,
        units=lambda eps: folds(eps)[:limit],
    )


def fold_experiment(
    fn: Callable[[Unit], dict[str, Any]],
    summarise: Callable[[dict[str, list[dict[str, Any]]]], dict[str, Any]],
) -> Callable[..., dict[str, Any]]:
    """A fold experiment's ``run(data, limit=None, seed=0, workers=None, progress=None)``:
    ``fn`` on every file's folds (the benchmark's, seed 0), then ``summarise`` of the rows by
    file."""

    def run(
        data: Sequence[str],
        *,
        limit: int | None = None,
        seed: int = 0,
        workers: int | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> dict[str, Any]:
        del seed  # the benchmark's folds (seed 0), as its population uses
        return summarise(map_folds(data, fn, limit=limit, workers=workers, progress=progress))

    return run


def length_table(
    episodes: Sequence[dict[str, Any]],
    seconds: Sequence[float | str],
    reference: str,
    label: str,
) -> dict[str, dict[str, dict[str, float | int]]]:
    """Per length (``episodes[i]["scores"][choice][j]`` for ``seconds[j]``) and choice: the
    median held-out spacing RMSPE, its ratio to the ``reference`` choice's
    (``median_ratio_to_{label}``), on how many episodes it is better or worse, and the median
    and mean of its per-episode log ratios to the reference (paired: a median of many
    episodes can move while no episode does)."""
    table = {}
    for j, length in enumerate(seconds):
        per = {c: np.array([e["scores"][c][j] for e in episodes]) for c in episodes[0]["scores"]}
        ref = per[reference]
        table[str(length)] = {
            c: {
                "median_spacing_rmspe": float(np.median(v)),
                f"median_ratio_to_{label}": float(np.median(v) / np.median(ref)),
                f"better_than_{label}": int(np.sum(v < ref - 1e-9)),
                f"worse_than_{label}": int(np.sum(v > ref + 1e-9)),
                f"median_log_ratio_to_{label}": float(np.median(np.log(v / ref))),
                f"mean_log_ratio_to_{label}": float(np.mean(np.log(v / ref))),
            }
            for c, v in per.items()
        }
    return table


def episode_tables(
    by_file: dict[str, list[dict[str, Any]]],
    seconds: Sequence[float | str],
    reference: str,
    label: str,
) -> dict[str, dict[str, Any]]:
    """Per file, a fold experiment's episodes (its rows' ``episodes``), their
    :func:`length_table` and the episodes themselves."""
    files = {}
    for name, rows in by_file.items():
        eps = [e for row in rows for e in row["episodes"]]
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, seconds, reference, label),
            "per_episode": eps,
        }
    return files


def prior_of(choice: str, pooled: PooledCentre, seconds: float, textbook: IDMPrior) -> IDMPrior:
    """The intent's prior under ``choice`` for a driver with ``seconds`` of data."""
    if choice == "whole":
        replace, strength = pooled.chosen, pooled.strength
    elif choice == "by_length":
        replace, strength = pooled.choice_at(seconds)
    elif choice == "rows_10":
        rows = tuple(r for r in pooled.by_length if (r.seconds, r.up_to_s) in CHECK_ROWS)
        replace, strength = dataclasses.replace(pooled, by_length=rows).choice_at(seconds)
    else:
        replace, strength = False, textbook.strength
    if not replace:
        return textbook
    return IDMPrior(centre=pooled.centre, scale=TEXTBOOK_PRIOR.scale, strength=strength)


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under each choice (one row per fold)."""
    cals, fold_of, k = unit
    cfg = GBIRLConfig()
    intent = intent_idm_config(cfg)
    textbook = dataclasses.replace(TEXTBOOK_PRIOR, strength=intent.prior_strength)
    pooled = pooled_centre([c for c in cals if fold_of[c.driver] != k], cfg, FIRST, check_rows=ROWS)
    episodes = []
    for cal in (c for c in cals if fold_of[c.driver] == k):
        first, rest = cal.split(FIRST)
        scores: dict[str, list[float]] = {c: [] for c in CHOICES}
        for length in SECONDS:
            part = part_of(first, length)
            seconds = data_seconds(part)
            done: dict[tuple[float, ...], float] = {}
            for choice in CHOICES:
                prior = prior_of(choice, pooled, seconds, textbook)
                key = (*prior.centre, prior.strength)
                if key not in done:
                    ((par, _, _),) = calibrate_by_delay(part, intent, [0.0], prior=prior)
                    done[key] = _held_out(parameter_rows([par])[0], rest, intent)
                scores[choice].append(done[key])
        episodes.append({"episode": cal.name, "driver": cal.driver, "scores": scores})
    return {"episode": f"fold {k}", "fold": k, "pooled": pooled.to_dict(), "episodes": episodes}


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The table: per file and length, each choice's median and its ratio to ``whole``."""
    files: dict[str, dict[str, Any]] = {}
    for name, rows in by_file.items():
        eps = [e for row in rows for e in row["episodes"]]
        files[name] = {
            "episodes": len(eps),
            "lengths": length_table(eps, SECONDS, "whole", "whole"),
            "checks": {str(row["fold"]): row["pooled"] for row in rows},
        }
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "files": files,
        # a default must lose on no file at no length
        "loses_somewhere": {
            c: any(
                t[c]["median_spacing_rmspe"] > t["whole"]["median_spacing_rmspe"] + 1e-12
                for f in files.values()
                for t in f["lengths"].values()
            )
            for c in ("by_length", "rows_10")
        },
    }


run = fold_experiment(fold_rows, summarise)
