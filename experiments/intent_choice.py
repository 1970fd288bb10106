"""The intent's prior chosen per driver on held-out data, against one prior for everyone;
chosen on calibration data only.

    python -m experiments intent-choice --data A.csv --data B.csv [--limit N] [--json]

One textbook prior (strength 0.3) regularises a real driver's short, noisy calibration, but
holds back a driver who is not an IDM: on SUMO's Krauss and ACC personas it keeps the
intent's comfortable deceleration near the textbook 1.5 m/s² although the data show 2.5-4.5,
and GBIRL ends worse than calibrated IDM (docs/irl.md, "Synthetic personas"). A global form
that serves both does not exist (``prior_form.py``). So each driver's data choose: GBIRL's
holdout selection (``selection.intent_prior_strengths``) calibrates the intent under each
candidate strength on the first part of the data, and leaves the configured prior only where
another beats it on the held-out rest by the selection margin (0.1), as it does for the
reaction time.

The protocol is ``prior_form.py``'s: every episode's calibration part (its first 70 %) is
split again at 70 %; each candidate intent is calibrated on the first part (the choices on
that part's own 70/30 split) and driven on the rest. The criterion is the mean over files of
the median / the median under the current prior; a candidate is recommended only if it beats
the current prior on every file. :func:`personas` scores the same candidates on SUMO's
personas, as a report.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from experiments.nested import CALIBRATION_FRACTION, Row, compare, experiment, recommend
from service.irl import Episode
from service.irl.config import GBIRLConfig
from service.irl.gbirl import HoldoutSelection
from service.irl.gbirl.problem import fit_intents
from service.irl.gbirl.selection import with_intent_prior_strength
from service.irl.idm import idm_spacing_errors, parameter_rows

CURRENT = 0.3  # reward.intent_prior_strength's default
# name -> the strengths tried besides the current one; () is one prior for everyone
CANDIDATES: dict[str, tuple[float, ...]] = {
    "prior 0.3": (),
    "prior 0": (0.0,),  # placeholder: scored as the fixed strength 0, not as a choice
    "choose 0.3|0": (0.0,),
    "choose 0.3|0.1|0": (0.1, 0.0),
    "choose 0.3|1|0": (1.0, 0.0),
    "choose 0.3|0 @0": (0.0,),
    "choose 0.3|0 @0.03": (0.0,),
}
FIXED = {"prior 0.3": CURRENT, "prior 0": 0.0}
# the choices made at another margin than selection.selection_margin (session 20)
MARGINS = {"choose 0.3|0 @0": 0.0, "choose 0.3|0 @0.03": 0.03}


def _config(seed: int, strengths: Sequence[float] = ()) -> GBIRLConfig:
    # the intent alone: no reaction time to choose, so the prior's choice is what differs
    return GBIRLConfig.model_validate(
        {
            "seed": seed,
            # ungated: session 19 applied its gate by hand to the rows' lengths (docs/irl.md)
            "selection": {
                "reaction_delays_s": (0.0,),
                "intent_prior_strengths": strengths,
                "intent_prior_min_holdout_s": 0.0,
            },
        }
    )


def intent_scores(
    train: Episode, test: Episode, seed: int = 0, candidates: Sequence[str] = tuple(CANDIDATES)
) -> dict[str, dict[str, Any]]:
    """Each candidate's intent, calibrated on ``train`` (a choice made on its own 70/30 split),
    its strength and its spacing RMSPE on ``test``."""
    cfg = _config(seed)
    fitted: dict[float, dict[str, float]] = {}

    def intent(strength: float) -> dict[str, float]:
        if strength not in fitted:
            (fitted[strength],) = fit_intents(
                [train], with_intent_prior_strength(cfg, strength), [0.0]
            )
        return fitted[strength]

    # the widest choice's table holds every narrower one's rows (same fits, same split)
    tried = sorted({s for c in candidates for s in CANDIDATES[c] if c not in FIXED})
    selection = HoldoutSelection.of([train], _config(seed, tried))
    out: dict[str, dict[str, Any]] = {}
    for name in candidates:
        if name in FIXED or selection is None:
            strength = FIXED.get(name, CURRENT)
        else:
            allowed = {CURRENT, *CANDIDATES[name]}
            rows = [r for r in selection.delay_table if r["intent_prior_strength"] in allowed]
            scores = np.array([r["holdout_spacing_rmspe"] for r in rows])
            best = int(np.argmin(scores))
            margin = MARGINS.get(name, cfg.selection.selection_margin)
            strength = rows[best if scores[best] < scores[0] * (1 - margin) else 0][
                "intent_prior_strength"
            ]
        par = intent(strength)
        err = idm_spacing_errors(parameter_rows([par]), [test], cfg.max_accel, cfg.max_decel)[0]
        out[name] = {"spacing_rmspe": float(err), "strength": float(strength)}
    return out


def episode_scores(ep: Episode, seed: int = 0) -> Row:
    """Inner-validation spacing RMSPE of each candidate's intent on one episode."""
    t0 = time.perf_counter()
    cal, _ = ep.split(CALIBRATION_FRACTION)  # the validation part is never touched
    first, rest = cal.split(CALIBRATION_FRACTION)
    row: Row = {"episode": ep.name, "driver": ep.driver, "n_calibration": len(cal)}
    row["candidates"] = intent_scores(first, rest, seed)
    row["seconds"] = time.perf_counter() - t0
    return row


def summarise(rows_by_file: dict[str, list[Row]]) -> dict[str, Any]:
    """Per-file medians of each candidate, the criterion, and the recommendation."""
    keys = list(CANDIDATES)
    reference = "prior 0.3"
    files, criterion = compare(
        rows_by_file,
        keys,
        reference,
        lambda row, k: float(row["candidates"][k]["spacing_rmspe"]),
        label="prior_0_3",
    )
    for name, rows in rows_by_file.items():
        files[name]["prior_left"] = {
            k: int(sum(r["candidates"][k]["strength"] != CURRENT for r in rows)) for k in keys
        }

    eligible, best = recommend(files, criterion, keys, reference)
    return {
        "criterion": "mean over files of median / median under the prior 0.3 (lower is "
        "better); only candidates below it on every file are eligible",
        "criterion_by_candidate": criterion,
        "eligible": eligible,
        "recommended": best,
        "files": files,
    }


run = experiment(
    "intent-choice",
    "calibration part (first 70 %) of every episode only: each candidate intent calibrated "
    "on its first 70 % (choices on that part's own 70/30 split), driven on the rest",
    ("candidates", list(CANDIDATES)),
    episode_scores,
    summarise,
    lambda row: ", ".join(
        f"{k} {v['spacing_rmspe']:.4f} ({v['strength']:g})" for k, v in row["candidates"].items()
    ),
)


def personas(
    models: Sequence[str] = ("IDM", "Krauss", "EIDM", "ACC", "W99"), seed: int = 0
) -> dict[str, Any]:
    """The candidates on SUMO's personas (5 min behind the bench's stop-and-go leader,
    scored behind a held-out one): a report, never a criterion."""
    from experiments.prior_form import persona_episodes

    per = {
        name: intent_scores(train, test, seed)
        for name, train, test in persona_episodes(models, seed)
    }
    not_idm = [n for n in per if n.split("-")[0] in {m.lower() for m in models} - {"idm"}]
    return {
        "per_persona": per,
        "median_not_idm": {
            k: float(np.median([per[n][k]["spacing_rmspe"] for n in not_idm])) for k in CANDIDATES
        },
        "median_all": {
            k: float(np.median([per[n][k]["spacing_rmspe"] for n in per])) for k in CANDIDATES
        },
    }
