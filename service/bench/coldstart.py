"""Cold start: how well a controller fitted on the first seconds of a driver's data drives the
rest, with and without a population model.

    persona bench coldstart --data FILE.csv [--seconds 10,30,60,all] [--limit N] --json

Each episode is split 70/30 as in ``persona bench realdata``; every algorithm is fitted on the
first ``s`` seconds of the 70 % (``all``: the whole 70 %) and scored in closed loop on the same
last 30 %. GBIRL's population model never saw the episode's driver (grouped K-fold by driver),
and its prior is computed from the same ``s`` seconds the fit sees.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from service.bench.population import GroupedPopulation, part_of
from service.bench.progress import BenchProgress
from service.bench.realdata import (
    PAIRED,
    REFERENCE,
    REPORT_NAME,
    family_fields,
    family_summary,
    load_episodes,
    paired_with_reference,
    select,
    with_intent_prior,
)
from service.irl import closed_loop, fit, spacing_rmspe

ALGORITHMS = ("gbirl", "gbirl_solo", "idm")
SECONDS: tuple[float | str, ...] = (10.0, 30.0, 60.0, "all")


def parse_seconds(text: str) -> list[float | str]:
    """``"10,30,all"`` -> [10.0, 30.0, "all"]; each a positive number of seconds or ``all``."""
    out: list[float | str] = []
    for part in text.split(","):
        part = part.strip()
        if part == "all":
            out.append("all")
            continue
        value = float(part)
        if not 1.0 <= value <= 3600.0:
            raise ValueError(f"seconds must be 1 .. 3600 or 'all'; got {part}")
        out.append(value)
    if not out or len(out) > 10:
        raise ValueError("give 1 to 10 lengths")
    return out


def run(
    data: str,
    *,
    seconds: Sequence[float | str] = SECONDS,
    limit: int | None = None,
    seed: int = 0,
    configs: dict[str, dict[str, Any]] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """The cold-start curve on ``data``."""
    configs = configs or {}
    eps = select(load_episodes(data), limit, seed)
    samples = BenchProgress("population sample", len(eps)) if progress else None
    grouped = GroupedPopulation(eps, seed=seed, progress=samples)
    report = BenchProgress("fit", len(eps) * len(seconds)) if progress else None
    names = [REPORT_NAME.get(a, a) for a in ALGORITHMS]
    scores: dict[str, list[list[float]]] = {n: [[] for _ in seconds] for n in names}
    spent: dict[str, float] = dict.fromkeys(names, 0.0)
    families: dict[str, list[list[dict[str, Any]]]] = {n: [[] for _ in seconds] for n in names}
    per = []
    for i, ep in enumerate(eps):
        cal, val = ep.split(0.7)
        row: dict[str, Any] = {"episode": ep.name, "driver": ep.driver}
        for j, length in enumerate(seconds):
            # the prefixes the population's samples were made of reuse their features
            part = part_of(cal, length)
            for alg, name in zip(ALGORITHMS, names, strict=True):
                cfg = {"seed": seed, **configs.get(alg, {})}
                if alg == "gbirl":
                    cfg = with_intent_prior(cfg, grouped.intent_prior(i, part))
                t0 = time.perf_counter()
                res = fit("gbirl" if alg == "gbirl_solo" else alg, part, cfg)
                spent[name] += time.perf_counter() - t0
                sim = closed_loop(
                    res.controller, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt
                )
                scores[name][j].append(spacing_rmspe(sim["gap"], val.gap))
                row.setdefault(name, []).append(scores[name][j][-1])
                families[name][j].append(family_fields(res))
            if report is not None:
                report.step(f"{ep.name}, {length} s")
        per.append(row)
    return {
        "data": data.replace("\\", "/").rsplit("/", 1)[-1],
        "episodes": len(eps),
        "seed": seed,
        "protocol": "fit on the first `seconds` of the first 70 %, closed loop on the last 30 %",
        "seconds": list(seconds),
        "algorithms": {
            n: {
                "median_spacing_rmspe": [float(np.median(s)) for s in scores[n]],
                "seconds_per_fit": spent[n] / max(len(eps) * len(seconds), 1),
                # per length: how many controllers became Krauss, and the lowest ratio
                "intent_family": [family_summary(f) for f in families[n]],
            }
            for n in names
        },
        PAIRED: paired_by_length(per, names, len(seconds)),
        "population": grouped.describe(),
        "per_episode": per,
    }


def paired_by_length(
    per: Sequence[dict[str, Any]], names: Sequence[str], lengths: int
) -> dict[str, list[dict[str, Any]]]:
    """Per algorithm, one episode-by-episode comparison with calibrated IDM per length
    (:func:`~service.bench.realdata.paired_with_reference`), aligned with ``seconds``: a ratio
    of two medians can move while no episode does."""
    by_length = [
        paired_with_reference(
            [{n: {"spacing_rmspe": row[n][j]} for n in names} for row in per], names
        )
        for j in range(lengths)
    ]
    return {n: [table[n] for table in by_length] for n in names if n != REFERENCE}
