"""Whether the end of a demonstration predicts a driver's later driving better than all of it.

Issue 18's measurements say that what the intent lacks on long data is information about the
*later* drive: one IDM fitted on the last 30 % alone drives it far better (OpenACC 0.092) than
one fitted on both parts (0.129), and both far better than the calibration on the first 70 %
(0.19). A driver's behaviour drifts within a drive, so a calibration that weighs the end of
its data more (the part closest in time to what it must predict) may forecast better, as
forgetting does in any drifting estimation. Here every held-out episode (grouped folds inside
the calibration parts, 80/20, the benchmark's test parts never read) is fitted on all of its
80 % under the prior GBIRL with a population fits its intent under (the fold's pooled centre
where its check chose it for that much data, else the textbook prior) and with today's bagging
rule (five leave-one-block-out bags for 25 to 120 s of data), and driven on its 20 % by the
intent fitted on

- ``all``: all of it (today's intent, the reference);
- ``last_half``: its last half only;
- ``last120``, ``last60``: its last 120 s or 60 s only (all of it where shorter);
- ``recent2x``: all of it plus its last half again, so the later half counts twice in the
  objective (a step-shaped forgetting that keeps every sample);
- ``recent3x``: all of it plus its last half and its last quarter (weights 1, 2, 3).

The prior is the one for the whole part's length of data (what the driver has shown), whatever
part the candidate fits. The summary gives, per file, each candidate's median, its ratio to
``all``, the episodes it is better and worse on and its median paired log ratio to ``all``
(a median can move with no paired gain: session 27). No candidate is chosen here: one that wins
on both files, at the median and paired, is a candidate for a default, to be checked on the
benchmark's own protocol.

    python -m experiments recency --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from service.bench.population import _held_out
from service.irl.config import GBIRLConfig
from service.irl.episode import Episode
from service.irl.gbirl.problem import intent_bags
from service.irl.population import data_seconds

from .bagshape import Search, fitted_members, held_out_fold, population_prior
from .length_check import FIRST, Unit, episode_tables, fold_experiment

SECONDS: tuple[float | str, ...] = ("all",)
REFERENCE = "all"
MIN_PIECE = 3  # samples: the shortest slice a calibration is given


def last_fraction(episodes: Sequence[Episode], fraction: float) -> list[Episode]:
    """The last ``fraction`` of each episode (the whole of one too short to cut)."""
    out = []
    for ep in episodes:
        n = len(ep)
        a = n - int(round(fraction * n))
        out.append(ep.slice(a, n, f"last{fraction:g}") if n - a >= MIN_PIECE else ep)
    return out


def last_seconds(episodes: Sequence[Episode], seconds: float) -> list[Episode]:
    """The last ``seconds`` of each episode (all of one that is shorter)."""
    out = []
    for ep in episodes:
        k = int(round(seconds / ep.dt))
        out.append(ep.slice(len(ep) - k, len(ep), f"last{seconds:g}s") if len(ep) > k else ep)
    return out


def recent_twice(episodes: Sequence[Episode]) -> list[Episode]:
    return [*episodes, *last_fraction(episodes, 0.5)]


def recent_thrice(episodes: Sequence[Episode]) -> list[Episode]:
    return [*episodes, *last_fraction(episodes, 0.5), *last_fraction(episodes, 0.25)]


# name: the data a candidate's intent is fitted on, from the data GBIRL would fit on
TRANSFORMS: dict[str, Callable[[Sequence[Episode]], list[Episode]]] = {
    "all": list,
    "last_half": lambda eps: last_fraction(eps, 0.5),
    "last120": lambda eps: last_seconds(eps, 120.0),
    "last60": lambda eps: last_seconds(eps, 60.0),
    "recent2x": recent_twice,
    "recent3x": recent_thrice,
}
CANDIDATES = tuple(TRANSFORMS)


# the candidates that keep every sample and weigh some twice: bagged as the part is (each bag
# weighted the same way), where the others are bagged by the length of what they keep
WEIGHTING = {"recent2x", "recent3x"}


def members_of(part: list[Episode], name: str, cfg: GBIRLConfig) -> list[list[Episode]]:
    """The data of each of a candidate's calibrations under today's bagging rule (five
    leave-one-block-out bags where the data last 25 to 120 s)."""
    transform = TRANSFORMS[name]
    kept = part if name in WEIGHTING else transform(part)
    lo, hi = cfg.reward.intent_bag_seconds
    bags = intent_bags(kept, cfg.reward.intent_bags if lo <= data_seconds(kept) <= hi else 0)
    return [transform(bag) for bag in bags] if name in WEIGHTING else bags


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under every candidate (one row per fold)."""
    fold = held_out_fold(unit)
    cals, test, intent, cfg = fold.cals, fold.test, fold.intent, GBIRLConfig()
    searches: list[Search] = []
    for i in test:
        part = [cals[i].split(FIRST)[0]]
        prior = population_prior(fold, data_seconds(part), part)
        for name in CANDIDATES:
            for b, data in enumerate(members_of(part, name, cfg)):
                searches.append((i, 0, f"{name}.{b}", data, prior))
    rows = fitted_members(searches, intent)
    episodes = []
    for i in test:
        rest = cals[i].split(FIRST)[1]
        r = rows[(i, 0)]
        scores = {
            name: [_held_out(np.exp(np.log(np.array(r[name])).mean(axis=0)), rest, intent)]
            for name in CANDIDATES
        }
        episodes.append({"episode": cals[i].name, "driver": cals[i].driver, "scores": scores})
    return {"episode": f"fold {unit[2]}", "fold": unit[2], "episodes": episodes}


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file, each candidate's median, its ratio to ``all`` and its paired log ratios."""
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "files": episode_tables(by_file, SECONDS, REFERENCE, REFERENCE),
    }


run = fold_experiment(fold_rows, summarise)
