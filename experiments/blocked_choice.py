"""Whether a driver's own data can choose the intent's prior strength without a held-out
minute: the bag's left-out blocks as a blocked cross-validation.

GBIRL chooses between the textbook prior (0.3) and none only where a minute or more of the
end of the data is held out (``selection.intent_prior_min_holdout_s``), so on 25 to 120 s of
data its bagged intent is always pulled by the prior, and on short drives far from the textbook
IDM that pull costs most: the session-26 cold start's worst OpenACC episodes at 30 s (2.2 to
2.8 × calibrated IDM's error) are such drives. But the bag already is a cross-validation: each
of its five calibrations leaves one contiguous block of the drive out, so each can be scored
on the block it did not see, closed loop from that block's observed start. Here every held-out
episode (grouped folds inside the calibration parts, 80/20, the benchmark's test parts never
read) is fitted on its first 30 s and 60 s, with five leave-one-block-out bags under the prior
GBIRL with a population fits its intent under (``prior``: the fold's pooled centre where its
check chose it for that much data, else the textbook prior at 0.3) and under none (``none``),
and driven on its 20 % by

- ``prior``: the bag under the prior (today's intent, the reference);
- ``none``: the bag without a prior;
- ``blocked``: whichever of the two the bag's own left-out blocks score lower (mean spacing
  RMSPE over the five blocks; a tie keeps the prior);
- ``blocked_margin``: the same, leaving the prior only if its blocks' error is 10 % lower
  (GBIRL's selection margin).

The summary gives each candidate's median, its ratio to ``prior`` and the paired log ratios.
No candidate is chosen here: one that wins on both files at both lengths, at the median and
paired, is a candidate for a default, to be checked on the benchmark's own protocol. (Below
25 s of data, which only very short drives give here, today's intent is one fit, not a bag;
the reference is the bag at every length.)

    python -m experiments blocked-choice --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from service.bench.population import _held_out, part_of
from service.irl.episode import Episode, without_block
from service.irl.population import data_seconds

from .bagshape import Search, fitted_members, held_out_fold, population_prior
from .length_check import FIRST, Unit, episode_tables, fold_experiment

SECONDS: tuple[float | str, ...] = (30.0, 60.0)
BAGS = 5
MARGIN = 0.1
REFERENCE = "prior"
CANDIDATES = ("prior", "none", "blocked", "blocked_margin")


def left_out_block(part: Sequence[Episode], j: int, blocks: int) -> list[Episode]:
    """The ``j``-th of ``blocks`` contiguous blocks of each episode: what
    :func:`~service.irl.episode.without_block` leaves out (each kept if 3 samples or more)."""
    out = []
    for ep in part:
        lo, hi = (j * len(ep)) // blocks, ((j + 1) * len(ep)) // blocks
        if hi - lo >= 3:
            out.append(ep.slice(lo, hi, f"block{j}"))
    return out


def blocked_error(members: Sequence[np.ndarray], part: Sequence[Episode], intent: Any) -> float:
    """The mean spacing RMSPE of each bag member on the block it left out (closed loop from
    the block's observed start)."""
    errors = [
        _held_out(p, block, intent)
        for j, p in enumerate(members)
        for block in left_out_block(part, j, len(members))
    ]
    return float(np.mean(errors)) if errors else float("nan")


def choose(blocked: dict[str, float], margin: float) -> str:
    """``"none"`` where its blocks' error is below the prior's by more than ``margin`` (as a
    fraction), else ``"prior"`` (a NaN error keeps the prior)."""
    return "none" if blocked["none"] < (1.0 - margin) * blocked["prior"] else "prior"


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under every candidate (one row per fold)."""
    fold = held_out_fold(unit)
    cals, test, intent = fold.cals, fold.test, fold.intent
    searches: list[Search] = []
    for i, j, part in fold.parts(SECONDS):
        prior = population_prior(fold, data_seconds(part), part)
        for name, p in (("prior", prior), ("none", None)):
            for b in range(BAGS):
                searches.append((i, j, f"{name}.{b}", without_block(part, b, BAGS), p))
    rows = fitted_members(searches, intent)
    episodes = []
    for i in test:
        first, rest = cals[i].split(FIRST)
        scores: dict[str, list[float]] = {c: [] for c in CANDIDATES}
        blocked_by_length = []
        for j, length in enumerate(SECONDS):
            part = part_of(first, length)
            r = rows[(i, j)]
            held = {
                name: _held_out(np.exp(np.log(np.array(r[name])).mean(axis=0)), rest, intent)
                for name in ("prior", "none")
            }
            blocked = {name: blocked_error(r[name], part, intent) for name in ("prior", "none")}
            scores["prior"].append(held["prior"])
            scores["none"].append(held["none"])
            scores["blocked"].append(held[choose(blocked, 0.0)])
            scores["blocked_margin"].append(held[choose(blocked, MARGIN)])
            blocked_by_length.append(blocked)
        episodes.append(
            {
                "episode": cals[i].name,
                "driver": cals[i].driver,
                "scores": scores,
                "blocked": blocked_by_length,
            }
        )
    return {"episode": f"fold {unit[2]}", "fold": unit[2], "episodes": episodes}


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file and length, each candidate's median, its ratio to ``prior`` and its paired
    log ratios."""
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "margin": MARGIN,
        "files": episode_tables(by_file, SECONDS, REFERENCE, REFERENCE),
    }


run = fold_experiment(fold_rows, summarise)
