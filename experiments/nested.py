"""What the benchmarks that choose a default on calibration data only have in common.

``persona bench margin`` and ``persona bench intent-prior`` never look at an episode's
validation part (its last 30 %, which ``persona bench realdata`` scores on): they split the
calibration part again in time, make each candidate choice on its first part and score it on
the rest. Each file's episodes give one median per candidate; the criterion is the mean over
files of that median divided by the reference candidate's, so each file counts once whatever
its number of episodes.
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

CALIBRATION_FRACTION = 0.7  # the realdata protocol's split

Row = dict[str, Any]


def map_episodes(
    data: Sequence[str],
    fn: Callable[[Any], Row],
    *,
    limit: int | None,
    seed: int,
    workers: int | None,
    describe: Callable[[Row], str],
    progress: Callable[[str], None] | None = None,
    units: Callable[[list[Episode]], Sequence[Any]] | None = None,
) -> dict[str, list[Row]]:
    """``fn`` on every episode of every file in worker processes, rows by file name
    (``units``: what ``fn`` takes instead, made from a file's episodes, e.g. folds)."""
    jobs = [
        (path, unit)
        for path in data
        for unit in (units or (lambda eps: select(eps, limit, seed)))(load_episodes(path))
    ]
    rows: dict[str, list[Row]] = {path: [] for path in data}
    # spawn: the workers start clean of this process's torch threads
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        futures = [(path, pool.submit(fn, unit)) for path, unit in jobs]
        for i, (path, fut) in enumerate(futures):
            row = fut.result()
            rows[path].append(row)
            if progress:
                progress(f"[{i + 1}/{len(jobs)}] {row['episode']}: {describe(row)}")
    return {path.replace("\\", "/").rsplit("/", 1)[-1]: r for path, r in rows.items()}


def compare(
    rows_by_file: dict[str, list[Row]],
    keys: Sequence[str],
    reference: str,
    score: Callable[[Row, str], float],
    label: str,
    group: str = "candidates",
) -> tuple[dict[str, Any], dict[str, float]]:
    """Per file, under ``group``, for each candidate key: median, mean, episodes better /
    worse than the ``reference`` key (``better_than_{label}``, ...) and the median's ratio to
    the reference's (``median_ratio_to_{label}``); and the criterion per key. Rows without a
    score (``"skipped"``) are counted, not scored."""
    files: dict[str, Any] = {}
    for name, rows in rows_by_file.items():
        ok = [r for r in rows if "skipped" not in r]
        per = {k: np.array([score(r, k) for r in ok]) for k in keys}
        ref = per[reference]
        files[name] = {
            "episodes": len(ok),
            "skipped": len(rows) - len(ok),
            group: {
                k: {
                    "median_spacing_rmspe": float(np.median(v)),
                    "mean_spacing_rmspe": float(np.mean(v)),
                    f"better_than_{label}": int(np.sum(v < ref - 1e-9)),
                    f"worse_than_{label}": int(np.sum(v > ref + 1e-9)),
                    f"median_ratio_to_{label}": float(np.median(v) / np.median(ref)),
                }
                for k, v in per.items()
            },
        }
    criterion = {
        k: float(np.mean([f[group][k][f"median_ratio_to_{label}"] for f in files.values()]))
        for k in keys
    }
    return files, criterion


def recommend(
    files: dict[str, Any],
    criterion: dict[str, float],
    keys: Sequence[str],
    current: str,
    group: str = "candidates",
) -> tuple[list[str], str]:
    """The candidates eligible as a default (``current`` and those whose median is below its
    on every file: one that wins on one file and loses on another is not a default), and the
    eligible one with the lowest criterion (ties: the earlier key)."""

    def beats_current_everywhere(k: str) -> bool:
        return all(
            f[group][k]["median_spacing_rmspe"] < f[group][current]["median_spacing_rmspe"]
            for f in files.values()
        )

    eligible = [k for k in keys if k == current or beats_current_everywhere(k)]
    best = min(eligible, key=lambda k: (round(criterion[k], 9), list(keys).index(k)))
    return eligible, best


def run_nested(
    benchmark: str,
    protocol: str,
    candidates: tuple[str, Sequence[float] | Sequence[str]],
    fn: Callable[[Episode], Row],
    summarise: Callable[[dict[str, list[Row]]], dict[str, Any]],
    describe: Callable[[Row], str],
    data: Sequence[str],
    *,
    limit: int | None,
    seed: int,
    workers: int | None,
    progress: Callable[[str], None] | None,
) -> dict[str, Any]:
    """A benchmark's JSON: ``fn`` on every episode, ``summarise`` of the rows by file, and
    the ``candidates`` (name, values) it chose from."""
    t0 = time.perf_counter()
    named = map_episodes(
        data, fn, limit=limit, seed=seed, workers=workers, describe=describe, progress=progress
    )
    name, values = candidates
    return {
        "benchmark": benchmark,
        "protocol": protocol,
        name: list(values),
        **summarise(named),
        "seconds": round(time.perf_counter() - t0, 1),
        "per_episode": named,
    }


def experiment(
    benchmark: str,
    protocol: str,
    candidates: tuple[str, Sequence[float] | Sequence[str]],
    fn: Callable[[Episode], Row],
    summarise: Callable[[dict[str, list[Row]]], dict[str, Any]],
    describe: Callable[[Row], str],
) -> Callable[..., dict[str, Any]]:
    """An experiment's ``run(data, limit=None, seed=0, workers=None, progress=None)``:
    :func:`run_nested` with its own benchmark, candidates and scoring."""

    def run(
        data: Sequence[str],
        limit: int | None = None,
        seed: int = 0,
        workers: int | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> dict[str, Any]:
        return run_nested(
            benchmark,
            protocol,
            candidates,
            fn,
            summarise,
            describe,
            data,
            limit=limit,
            seed=seed,
            workers=workers,
            progress=progress,
        )

    return run
