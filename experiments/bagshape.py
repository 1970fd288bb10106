"""Which bag shape steadies a short fit's intent most: how many blocks, how many left out.

GBIRL's intent on 25 to 120 s of data is the geometric mean of five leave-one-block-out
calibrations (``reward.intent_bags``, chosen by ``python -m experiments ensemble``). A bag that
leaves out a fifth differs from the full data by little, so five of them average away only
part of a short fit's variance. Here every held-out episode (grouped folds inside the
calibration parts, 80/20, the benchmark's test parts never read) is fitted on its first 30 s
and on all of its 80 % under the prior GBIRL with a population fits its intent under (the
fold's pooled centre where its check chose it for that much data, else the textbook prior), and
driven on its 20 % by one IDM, the geometric mean of

- ``single``: no bag (the full fit alone, the reference);
- ``b5``: 5 blocks, each bag without one of them (today's default);
- ``b3``, ``b10``: 3 and 10 blocks, leave one out;
- ``l2o5``: 5 blocks, each of the 10 bags without two of them (60 % of the data each);
- ``b5_median``: today's bags, the median of their parameters instead of the mean.

No candidate is chosen here: one that wins on both files at both lengths is a candidate for a
default, to be checked on the benchmark's own protocol.

    python -m experiments bagshape --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from typing import Any, NamedTuple

import numpy as np

from service.bench.population import _held_out, part_of
from service.irl.baselines.idm import calibrate_each, config_prior
from service.irl.config import GBIRLConfig, IDMConfig
from service.irl.episode import Episode
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import IDMPrior, parameter_rows
from service.irl.population import PooledCentre, data_seconds, pooled_centre

from .length_check import FIRST, Unit, episode_tables, fold_experiment

SECONDS: tuple[float | str, ...] = (30.0, "all")
REFERENCE = "single"
# name: (blocks, how many left out of each bag); "single" is no bag
SHAPES: dict[str, tuple[int, int]] = {"b5": (5, 1), "b3": (3, 1), "b10": (10, 1), "l2o5": (5, 2)}
CANDIDATES = ("single", *SHAPES, "b5_median")


def without_blocks(
    episodes: Sequence[Episode], drop: Sequence[int], blocks: int, min_piece_s: float = 2.0
) -> list[Episode]:
    """``episodes`` without the ``drop`` blocks of ``blocks`` contiguous blocks of each: the
    runs of kept blocks, in order, each kept if at least ``min_piece_s`` long (for one block
    left out, ``service.irl.episode.without_block``)."""
    pieces = []
    for ep in episodes:
        n = len(ep)
        kept = [j not in drop for j in range(blocks)]
        for keep, run in itertools.groupby(range(blocks), key=lambda j: kept[j]):
            if not keep:
                continue
            js = list(run)
            a, b = (js[0] * n) // blocks, ((js[-1] + 1) * n) // blocks
            if b - a >= 3 and (b - a) * ep.dt >= min_piece_s:
                pieces.append(ep.slice(a, b, f"bag{'-'.join(map(str, drop))}.{js[0]}"))
    return pieces


def bags_of(part: list[Episode], blocks: int, left_out: int) -> list[list[Episode]]:
    """Every bag of a shape (each combination of ``left_out`` blocks dropped)."""
    return [
        without_blocks(part, drop, blocks)
        for drop in itertools.combinations(range(blocks), left_out)
    ]


Search = tuple[int, int, str, list[Episode], IDMPrior | None]


class HeldOutFold(NamedTuple):
    """A fold experiment's unit, ready: every calibration part, the held-out fold's indices
    into them, the population model of the other folds' drivers, and GBIRL's intent config."""

    cals: list[Episode]
    test: list[int]
    pooled: PooledCentre
    intent: IDMConfig

    def parts(self, seconds: Sequence[float | str]) -> Iterator[tuple[int, int, list[Episode]]]:
        """(episode, length's index, the first ``seconds[j]`` of its 80 %) for every held-out
        episode and length."""
        for i in self.test:
            first = self.cals[i].split(FIRST)[0]
            for j, length in enumerate(seconds):
                yield i, j, part_of(first, length)


def held_out_fold(unit: Unit) -> HeldOutFold:
    cals, fold_of, k = unit
    cfg = GBIRLConfig()
    training = [c for c in cals if fold_of[c.driver] != k]
    return HeldOutFold(
        cals,
        [i for i, c in enumerate(cals) if fold_of[c.driver] == k],
        pooled_centre(training, cfg, FIRST),
        intent_idm_config(cfg),
    )


def population_prior(fold: HeldOutFold, seconds: float, data: list[Episode]) -> IDMPrior | None:
    """The prior GBIRL with the fold's population fits its intent under on ``data`` for a
    driver with ``seconds`` of data: the pooled centre where the fold's check chose it for
    that much data, else the textbook prior."""
    if fold.pooled.choice_at(seconds)[0]:
        return fold.pooled.prior(seconds)
    return config_prior(fold.intent, data)


def fitted_members(
    searches: Sequence[Search], intent: IDMConfig
) -> dict[tuple[int, int], dict[str, list[np.ndarray]]]:
    """Every search (episode, length, "name.member", data, prior) calibrated in lockstep: the
    fitted rows by (episode, length) and name, members in order."""
    fitted = calibrate_each([s[3] for s in searches], intent, [s[4] for s in searches])
    rows: dict[tuple[int, int], dict[str, list[np.ndarray]]] = {}
    for (i, j, name, _, _), (par, _, _) in zip(searches, fitted, strict=True):
        rows.setdefault((i, j), {}).setdefault(name.split(".")[0], []).append(
            parameter_rows([par])[0]
        )
    return rows


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under every candidate (one row per fold)."""
    fold = held_out_fold(unit)
    cals, test, intent = fold.cals, fold.test, fold.intent
    searches: list[Search] = []
    for i, j, part in fold.parts(SECONDS):
        seconds = data_seconds(part)
        searches.append((i, j, "single", part, population_prior(fold, seconds, part)))
        for name, (blocks, left_out) in SHAPES.items():
            for b, data in enumerate(bags_of(part, blocks, left_out)):
                if data:
                    searches.append(
                        (i, j, f"{name}.{b}", data, population_prior(fold, seconds, data))
                    )
    rows = fitted_members(searches, intent)
    scores: dict[int, dict[str, list[float]]] = {}
    for i in test:
        scores[i] = {c: [] for c in CANDIDATES}
        rest = cals[i].split(FIRST)[1]
        for j in range(len(SECONDS)):
            r = rows[(i, j)]
            for name in ("single", *SHAPES):
                members = np.array(r.get(name) or r["single"])  # too short to cut: one fit
                centre = np.exp(np.log(members).mean(axis=0))
                scores[i][name].append(_held_out(centre, rest, intent))
            median = np.exp(np.median(np.log(np.array(r.get("b5") or r["single"])), axis=0))
            scores[i]["b5_median"].append(_held_out(median, rest, intent))
    return {
        "episode": f"fold {unit[2]}",
        "fold": unit[2],
        "episodes": [
            {"episode": cals[i].name, "driver": cals[i].driver, "scores": scores[i]} for i in test
        ],
    }


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file and length, each candidate's median and its ratio to ``single``."""
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "shapes": {k: list(v) for k, v in SHAPES.items()},
        "files": episode_tables(by_file, SECONDS, REFERENCE, "single"),
    }


run = fold_experiment(fold_rows, summarise)
