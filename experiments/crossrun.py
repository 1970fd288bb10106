"""What a fit on several of a driver's runs should hold out to make GBIRL's choices.

    python -m experiments crossrun --data openacc.csv [--workers K] [--json]

The cross-episode protocol (``persona bench realdata --cross-episode``) fits each controller on
all of a driver's other runs and scores it on a whole held-out run. GBIRL's selection (reaction
time, policy weight) held out the last part of *each* calibration episode in time, and leaves
the calibrated IDM intent only when a richer candidate beats it there by ``selection_margin``;
its intent is calibrated under a textbook prior of fixed strength. All three were chosen on
single episodes. This experiment asks, on the same folds and without the service (the numpy
closed loop from each test episode's start), what each costs across runs:

* ``time@m``: the selection before this experiment (the end of each episode held out);
* ``run@m``: the training runs but one make the choices, scored on the whole remaining run
  (the last by name); with a single training run it is ``time@m``;
* ``last@m``: the training episodes but the last make the choices, scored on the last whole
  (``selection.holdout_last_episode``: what a fit on a driver's demonstrations can do, as it
  knows episodes, not runs; GBIRL's default since this experiment);
* ``time+s@m``, ``run+s@m``: ``time@m`` and ``run@m`` with the intent's textbook prior
  strength chosen too, among the configured one and ``STRENGTHS``
  (``selection.intent_prior_strengths``); ``last+0@m``: ``last@m`` choosing between the
  configured prior and none, ``last+0/end@m`` only where the end of an episode is held out
  (in a fold with a single training episode: GBIRL's default since session 20); each kind is
  gated by ``selection.intent_prior_min_holdout_s`` of ``config`` (session 18 ran ``time+s``
  and ``run+s`` ungated, session 19 ``last+0`` at 60 s, the default since session 20);
* ``intent``: never leave the simplest candidate (no delay, the IDM intent alone);
* ``intent@s0``: the intent without its textbook prior; ``intent/Ns`` with the prior's strength
  for N seconds of data (``reward.intent_prior_per_s``), ``time/Ns@m`` the selection with it;
* ``idm_calibrated``: the per-driver calibrated IDM, the reference of the ratios.

Each selecting kind is tried at every margin of ``margins`` (``run(..., margins=...)``;
session 19 chose ``selection.whole_episode_margin`` 0 from ``last@0``, ``last@0.03`` and
``last@0.1``). Every candidate's controller is fitted on all of the fold's training runs, as a
fit ships it.
Runs are OpenACC's ("<run>-<vehicle>-<piece>": the part before the first dash).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, Literal

import numpy as np

from experiments.margin import CachedSelection, fit_with_delay, spacing_of
from experiments.nested import Row, compare, map_episodes
from service.irl import Episode, fit
from service.irl.config import GBIRLConfig
from service.irl.gbirl import blended, prefer_simplest
from service.irl.gbirl.problem import with_intent_bagging_for
from service.irl.gbirl.selection import with_intent_prior_strength

MARGINS = (0.1,)
STRENGTHS = (0.1, 0.0)
PER_S = (120.0, 300.0)
REFERENCE = "idm_calibrated"
INTENT = "intent"
UNPRIORED = "intent@s0"


@dataclass(frozen=True)
class Kind:
    """How a candidate makes GBIRL's choices: what it holds out (``none``: no choice, the
    intent alone), the further prior strengths it tries, and its reward options."""

    holdout: Literal["none", "time", "run", "last"]
    strengths: tuple[float, ...] = ()
    reward: tuple[tuple[str, float], ...] = ()
    # the strengths are tried on a whole held-out episode too (False: GBIRL's default)
    on_whole_episode: bool = True

    def config(self, cfg: GBIRLConfig) -> GBIRLConfig:
        selection = cfg.selection.model_copy(
            update={
                "intent_prior_strengths": self.strengths,
                "intent_prior_on_whole_episode": self.on_whole_episode,
                "holdout_last_episode": self.holdout == "last",
            }
        )
        reward = cfg.reward.model_copy(update=dict(self.reward))
        return cfg.model_copy(update={"selection": selection, "reward": reward})


# the fixed candidates; the selecting ones (holdout not "none") are named "<kind>@<margin>"
INTENTS: dict[str, Kind] = {
    INTENT: Kind("none"),
    UNPRIORED: Kind("none", reward=(("intent_prior_strength", 0.0),)),
    **{f"intent/{n:g}s": Kind("none", reward=(("intent_prior_per_s", n),)) for n in PER_S},
}
KINDS: dict[str, Kind] = {
    "time": Kind("time"),
    "run": Kind("run"),
    "time+s": Kind("time", STRENGTHS),
    "run+s": Kind("run", STRENGTHS),
    "last": Kind("last"),
    "last+0": Kind("last", (0.0,)),
    "last+0/end": Kind("last", (0.0,), on_whole_episode=False),
    **{f"time/{n:g}s": Kind("time", reward=(("intent_prior_per_s", n),)) for n in PER_S},
}


def run_of(ep: Episode) -> str:
    """The recording run an OpenACC episode comes from."""
    return ep.name.split("-", 1)[0]


def keys(margins: Sequence[float] = MARGINS) -> list[str]:
    """The candidates' names, the reference first."""
    return [REFERENCE, *INTENTS, *(f"{k}@{m:g}" for k in KINDS for m in margins)]


def folds(episodes: Sequence[Episode]) -> list[tuple[str, str, list[Episode], list[Episode]]]:
    """(driver, held-out run, training episodes, test episodes) for every run of every driver
    with at least two runs, as the cross-episode protocol makes them."""
    by_driver: dict[str, dict[str, list[Episode]]] = defaultdict(lambda: defaultdict(list))
    for ep in episodes:
        by_driver[ep.driver][run_of(ep)].append(ep)
    out = []
    for driver, runs in sorted(by_driver.items()):
        if len(runs) < 2:
            continue
        for held in sorted(runs):
            train = [ep for r in sorted(runs) if r != held for ep in runs[r]]
            out.append((driver, held, train, list(runs[held])))
    return out


def run_split(train: Sequence[Episode]) -> tuple[list[Episode], list[Episode]] | None:
    """The training episodes of every run but the last (by name), and the last run's; None
    with a single training run."""
    runs = sorted({run_of(ep) for ep in train})
    if len(runs) < 2:
        return None
    return [ep for ep in train if run_of(ep) != runs[-1]], [
        ep for ep in train if run_of(ep) == runs[-1]
    ]


def fold_scores(
    fold: tuple[str, str, list[Episode], list[Episode]],
    margins: Sequence[float] = MARGINS,
    config: dict[str, Any] | None = None,
    only: Sequence[str] | None = None,
) -> Row:
    """Every candidate's spacing RMSPE on each test episode of one fold (``only``: these
    candidates, by name without the margin, besides the reference)."""
    t0 = time.perf_counter()
    driver, held, train, test = fold
    # the bagging a fit on the training runs would get (fit_gbirl decides it once, as here)
    cfg = with_intent_bagging_for(GBIRLConfig.model_validate({"seed": 0, **(config or {})}), train)
    split = run_split(train)
    wanted = set(only) if only is not None else set(INTENTS) | set(KINDS)
    selections: dict[str, tuple[Kind, CachedSelection | None]] = {}
    for name, kind in KINDS.items():
        if name not in wanted:
            continue
        kind_cfg = kind.config(cfg)
        if kind.holdout == "run" and split is not None:
            selections[name] = kind, CachedSelection(split[0], split[1], kind_cfg)
        else:
            selections[name] = kind, CachedSelection.of(train, kind_cfg)
    if any(sel is None for _, sel in selections.values()):
        return {"episode": f"{driver}/{held}", "skipped": "training runs too short"}
    idm = fit("idm", train, {"seed": 0}).controller
    fitted: dict[tuple[tuple[tuple[str, float], ...], float, float], Any] = {}
    choices: dict[str, dict[str, Any]] = {}

    def choose(key: str, kind: Kind, delay_s: float, strength: float, weight: float) -> None:
        # the fit depends on the reward options alone, not on how the choice was made
        fit_key = (kind.reward, delay_s, strength)
        if fit_key not in fitted:
            kind_cfg = with_intent_prior_strength(kind.config(cfg), strength)
            fitted[fit_key] = fit_with_delay(train, kind_cfg, delay_s)
        ctrl = blended(fitted[fit_key], weight)
        choices[key] = {
            "reaction_delay_s": delay_s,
            "intent_prior_strength": strength,
            "policy_weight": weight,
            "spacing_rmspe": [spacing_of(ctrl, ep) for ep in test],
        }

    for name, kind in INTENTS.items():
        if name in wanted:
            choose(name, kind, 0.0, kind.config(cfg).reward.intent_prior_strength, 0.0)
    for name, (kind, sel) in selections.items():
        assert sel is not None
        for m in margins:
            delay_s, strength = sel.intent_for(m)
            scores = sel.weight_scores(delay_s, strength=strength)
            weight = float(sel.weights[prefer_simplest(scores, m)])
            choose(f"{name}@{m:g}", kind, delay_s, strength, weight)
    choices[REFERENCE] = {"spacing_rmspe": [spacing_of(idm, ep) for ep in test]}
    return {
        "episode": f"{driver}/{held}",
        "driver": driver,
        "held_out_run": held,
        "training_runs": len({run_of(ep) for ep in train}),
        "test_episodes": [ep.name for ep in test],
        "choices": choices,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def per_episode_rows(rows: Sequence[Row]) -> list[Row]:
    """One row per test episode (the protocol's unit), each candidate's score under
    ``choices``, so that :func:`experiments.nested.compare` takes them."""
    out = []
    for row in rows:
        if "skipped" in row:
            out.append(row)
            continue
        for i, name in enumerate(row["test_episodes"]):
            out.append(
                {
                    "episode": name,
                    "choices": {k: v["spacing_rmspe"][i] for k, v in row["choices"].items()},
                }
            )
    return out


def summarise(rows_by_file: dict[str, list[Row]], margins: Sequence[float] = MARGINS) -> Any:
    """Per file, each candidate's median over the test episodes and its ratio to calibrated
    IDM's (the candidates the rows hold: a run of a subset, or two merged)."""
    present = {k for rows in rows_by_file.values() for r in rows for k in r.get("choices", {})}
    names = [k for k in keys(margins) if k in present]
    files, criterion = compare(
        {f: per_episode_rows(r) for f, r in rows_by_file.items()},
        names,
        REFERENCE,
        lambda row, k: float(row["choices"][k]),
        label=REFERENCE,
    )
    for name, rows in rows_by_file.items():
        scored = [r for r in rows if "skipped" not in r]
        for k in names[1:]:
            files[name]["candidates"][k].update(uncertainty(scored, k))
    return {
        "criterion": "mean over files of median / calibrated IDM's median (lower is better)",
        "criterion_by_candidate": criterion,
        "files": files,
    }


BOOTSTRAP = 2000


def uncertainty(rows: Sequence[Row], key: str, seed: int = 0) -> dict[str, Any]:
    """How far the median ratio to calibrated IDM can be trusted: its 90 % interval when the
    folds are resampled (a fold's test episodes share a driver and a fit, so they are drawn
    together), and the median of the per-episode log ratios, which one unusual episode near
    the median does not swing."""
    ours = [np.asarray(r["choices"][key]["spacing_rmspe"], float) for r in rows]
    ref = [np.asarray(r["choices"][REFERENCE]["spacing_rmspe"], float) for r in rows]
    rng = np.random.default_rng(seed)
    ratios = []
    for _ in range(BOOTSTRAP):
        idx = rng.integers(0, len(rows), len(rows))
        a = np.concatenate([ours[i] for i in idx])
        b = np.concatenate([ref[i] for i in idx])
        ratios.append(np.median(a) / np.median(b))
    lo, hi = np.percentile(ratios, [5, 95])
    paired = np.log(np.concatenate(ours) / np.concatenate(ref))
    return {
        "median_ratio_ci90": [round(float(lo), 4), round(float(hi), 4)],
        "median_log_ratio_per_episode": float(np.median(paired)),
    }


def run(
    data: Sequence[str],
    limit: int | None = None,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    only: Sequence[str] | None = None,
    margins: Sequence[float] = MARGINS,
    config: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The experiment's JSON (``limit``: folds per file, the first ones; ``seed`` unused:
    every fold is taken; ``only``: as in :func:`fold_scores`; ``margins``: the selection
    margins each selecting kind is tried at; ``config``: GBIRL's, as in :func:`fold_scores`)."""
    t0 = time.perf_counter()
    rows = map_episodes(
        data,
        partial(fold_scores, margins=margins, config=config, only=only),
        limit=limit,
        seed=seed,
        workers=workers,
        describe=_describe,
        progress=progress,
        units=lambda eps: folds(eps)[:limit],
    )
    return {
        "benchmark": "crossrun",
        "protocol": "fit on a driver's other runs, score every episode of the held-out run "
        "from its start (numpy closed loop)",
        "margins": list(margins),
        "strengths": list(STRENGTHS),
        "per_s": list(PER_S),
        **summarise(rows, margins),
        "seconds": round(time.perf_counter() - t0, 1),
        "per_fold": rows,
    }


def _describe(row: Row) -> str:
    if "skipped" in row:
        return str(row["skipped"])
    return (
        ", ".join(
            f"{k} {float(np.median(v['spacing_rmspe'])):.4f}" for k, v in row["choices"].items()
        )
        + f" ({row['seconds']} s)"
    )
