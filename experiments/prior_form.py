"""The form of the intent's prior: added to the error, relative to it, or weighed down by the
data's length; chosen on calibration data only.

    python -m experiments prior-form --data A.csv --data B.csv [--limit N] [--json]

The additive prior (spacing RMSPE + strength x penalty, ``intent_prior.py``) pulls a driver
whose data an IDM fits closely as hard as one it fits badly: on SUMO personas that are not
IDMs (Krauss, ACC) it holds the intent's comfortable deceleration near the textbook 1.5 m/s²
although the data show 2.5-4.5, and GBIRL ends worse than calibrated IDM there (docs/irl.md).
Two further forms weigh the prior against what the data say:

- ``relative``: ln RMSPE + strength x penalty (the error times exp(strength x penalty)),
  the posterior when the error's scale is unknown: the closer the fit, the weaker the prior;
- ``/Ns`` (``prior_per_s``): the strength is the prior's weight for N seconds of data and
  falls in proportion beyond, as a likelihood grows with its data and a prior does not.

The protocol is ``intent_prior.py``'s (nested time split; the validation part is never read);
the criterion the same (mean over files of the median / the median without a prior). The
recommendation is the lowest criterion among candidates that beat the current default
(additive 0.3) on every file: a form that wins on one file and loses on another is not a
default. :func:`personas` scores the intent alone on SUMO's personas, as a report only.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from experiments.nested import CALIBRATION_FRACTION, Row, compare, experiment, recommend
from service.irl import Episode
from service.irl.baselines.idm import fit_idm
from service.irl.config import IDMConfig
from service.irl.idm import idm_spacing_errors, parameter_rows

# (form, strength, seconds the strength is for, or None: a fixed weight)
Candidate = tuple[str, float, float | None]
CANDIDATES: tuple[Candidate, ...] = (
    ("additive", 0.0, None),
    ("additive", 0.3, None),
    ("additive", 1.0, None),
    ("relative", 0.5, None),
    ("relative", 1.0, None),
    ("relative", 1.5, None),
    ("relative", 3.0, None),
    ("relative", 5.0, None),
    ("additive", 0.1, 60.0),
    ("additive", 0.3, 60.0),
    ("additive", 1.0, 60.0),
    ("additive", 3.0, 60.0),
    ("relative", 3.0, 60.0),
    ("relative", 10.0, 60.0),
    ("relative", 30.0, 60.0),
)
NONE, CURRENT = "additive:0", "additive:0.3"


def key(candidate: Candidate) -> str:
    form, strength, per_s = candidate
    return f"{form}:{strength:g}" + (f"/{per_s:g}s" if per_s else "")


def config(candidate: Candidate, seed: int = 0) -> IDMConfig:
    form, strength, per_s = candidate
    return IDMConfig(seed=seed, prior_strength=strength, prior_form=form, prior_per_s=per_s)


def episode_scores(ep: Episode, candidates: Sequence[Candidate] = CANDIDATES, seed: int = 0) -> Row:
    """Inner-validation spacing RMSPE of the intent calibrated under each prior."""
    t0 = time.perf_counter()
    cal, _ = ep.split(CALIBRATION_FRACTION)  # the validation part is never touched
    first, rest = cal.split(CALIBRATION_FRACTION)
    row: Row = {"episode": ep.name, "driver": ep.driver, "n_calibration": len(cal)}
    scores: dict[str, dict[str, Any]] = {}
    for candidate in candidates:
        cfg = config(candidate, seed)
        res = fit_idm([first], cfg)
        par = {k: float(v["value"]) for k, v in res.controller.parameters.items()}
        err = idm_spacing_errors(parameter_rows([par]), [rest], cfg.max_accel, cfg.max_decel)[0]
        scores[key(candidate)] = {"spacing_rmspe": float(err), "parameters": par}
    row["priors"] = scores
    row["seconds"] = time.perf_counter() - t0
    return row


def summarise(
    rows_by_file: dict[str, list[Row]], candidates: Sequence[Candidate] = CANDIDATES
) -> dict[str, Any]:
    """Per-file medians for each prior, the criterion, and the recommended prior."""
    keys = [key(c) for c in candidates]
    files, criterion = compare(
        rows_by_file,
        keys,
        NONE,
        lambda row, k: float(row["priors"][k]["spacing_rmspe"]),
        label="no_prior",
    )

    eligible, best = recommend(files, criterion, keys, CURRENT)
    return {
        "criterion": "mean over files of median / median without a prior (lower is better); "
        f"only priors below {CURRENT} on every file are eligible",
        "criterion_by_prior": criterion,
        "eligible": eligible,
        "recommended_prior": best,
        "files": files,
    }


run = experiment(
    "prior-form",
    "calibration part (first 70 %) of every episode only: the IDM intent calibrated on "
    "its first 70 % under each prior, driven on the rest",
    ("priors", [key(c) for c in CANDIDATES]),
    episode_scores,
    summarise,
    lambda row: ", ".join(f"{k} {v['spacing_rmspe']:.4f}" for k, v in row["priors"].items()),
)


def persona_episodes(models: Sequence[str], seed: int = 0) -> list[tuple[str, Episode, Episode]]:
    """SUMO's personas of ``models``, each recorded for 5 min behind the bench's stop-and-go
    leader (to fit on) and behind a held-out one (to score on)."""
    from service.bench import personas as bench

    dt, duration = 0.1, 300.0
    leaders = bench.stop_and_go(duration, dt, seed), bench.stop_and_go(duration, dt, seed + 1000)
    out = []
    for name, (model, params) in bench.persona_table(models).items():
        train, test = (
            Episode.from_columns(
                bench._record(bench.sumo_record, model, params, leader, dt, seed + i),
                name=name,
                driver=name,
            )
            for i, leader in enumerate(leaders)
        )
        out.append((name, train, test))
    return out


def personas(
    models: Sequence[str] = ("IDM", "Krauss", "EIDM", "ACC", "W99"),
    candidates: Sequence[Candidate] = CANDIDATES,
    seed: int = 0,
) -> dict[str, Any]:
    """The intent alone under each prior on SUMO's personas (5 min behind the bench's
    stop-and-go leader, scored behind a held-out one): a report, never a criterion."""
    from service.irl.config import GBIRLConfig
    from service.irl.gbirl.problem import fit_intents

    per: dict[str, dict[str, float]] = {}
    for name, train, test in persona_episodes(models, seed):
        per[name] = {}
        for form, strength, per_s in candidates:
            reward = {
                "intent_prior_strength": strength,
                "intent_prior_form": form,
                "intent_prior_per_s": per_s,
            }
            cfg = GBIRLConfig.model_validate({"seed": seed, "reward": reward})
            (par,) = fit_intents([train], cfg, [0.0])
            err = idm_spacing_errors(parameter_rows([par]), [test], cfg.max_accel, cfg.max_decel)
            per[name][key((form, strength, per_s))] = float(err[0])
    not_idm = [n for n in per if n.split("-")[0] in {m.lower() for m in models} - {"idm"}]
    keys = [key(c) for c in candidates]
    return {
        "per_persona": per,
        "median_not_idm": {k: float(np.median([per[n][k] for n in not_idm])) for k in keys},
        "median_all": {k: float(np.median([per[n][k] for n in per])) for k in keys},
    }
