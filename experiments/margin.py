"""GBIRL's selection margin, chosen on calibration data only.

    python -m experiments margin --data A.csv --data B.csv [--limit N] [--workers K] [--json]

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
from collections.abc import Sequence
from typing import Any

from experiments.nested import CALIBRATION_FRACTION, Row, compare, experiment
from service.irl import Episode, closed_loop, spacing_rmspe
from service.irl.artifact import Controller
from service.irl.config import GBIRLConfig
from service.irl.gbirl import HoldoutSelection, blended, fit_once, prefer_simplest

MARGINS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1)
INTENT = "intent"  # the reference: never leave the simplest candidate


class CachedSelection(HoldoutSelection):
    """GBIRL's holdout selection with its per-delay fits kept, so that several margins are
    compared at the cost of one fit per distinct delay they choose."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._held: dict[tuple[float, float | None], Any] = {}

    def weight_scores(
        self, delay_s: float, progress: Any = None, strength: float | None = None
    ) -> Any:
        if (delay_s, strength) not in self._held:
            self._held[(delay_s, strength)] = super().weight_scores(delay_s, progress, strength)
        return self._held[(delay_s, strength)]

    def choose(self, margin: float) -> tuple[float, float]:
        """(reaction time [s], policy weight) GBIRL chooses with ``margin``."""
        delay_s = self.delay_for(margin)
        scores = self.weight_scores(delay_s)
        return delay_s, float(self.weights[prefer_simplest(scores, margin)])


def fit_with_delay(episodes: Sequence[Episode], cfg: GBIRLConfig, delay_s: float) -> Controller:
    """The unblended controller GBIRL fits on all of ``episodes`` for the reaction time
    ``delay_s``; :func:`blended` with the chosen policy weight, it is what a fit ships."""
    return fit_once(episodes, cfg, None, None, delay_s=delay_s).controller


def spacing_of(controller: Controller, ep: Episode) -> float:
    """Closed-loop spacing RMSPE of ``controller`` behind ``ep``'s leader, from its start."""
    sim = closed_loop(controller, ep.leader_speed, v0=ep.speed[0], s0=ep.gap[0], dt=ep.dt)
    return spacing_rmspe(sim["gap"], ep.gap)


def episode_scores(
    ep: Episode, margins: Sequence[float] = MARGINS, config: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Inner-validation spacing RMSPE of GBIRL's choice with each margin on one episode."""
    t0 = time.perf_counter()
    # the margin's choices under one prior: the prior's own choice is intent_choice.py's
    cfg = GBIRLConfig.model_validate({"seed": 0, "intent_prior_strengths": (), **(config or {})})
    cal, _ = ep.split(CALIBRATION_FRACTION)  # the validation part is never touched
    first, rest = cal.split(1 - cfg.selection.holdout_fraction)
    row: dict[str, Any] = {"episode": ep.name, "driver": ep.driver, "n_calibration": len(cal)}
    selection = CachedSelection.of([first], cfg)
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
    files, criterion = compare(rows_by_file, keys, INTENT, _score, label=INTENT, group="margins")
    by_margin = {f"{m:g}": criterion[f"{m:g}"] for m in margins}
    # lowest criterion; among equal ones the larger (more conservative) margin
    best = min(margins, key=lambda m: (round(by_margin[f"{m:g}"], 9), -m))
    return {
        "criterion": "mean over files of median / median of the intent alone (lower is better)",
        "criterion_by_margin": by_margin,
        "recommended_margin": best,
        "files": files,
    }


def _score(row: Row, key: str) -> float:
    return float(row["choices"][key]["spacing_rmspe"])


def _describe(row: Row) -> str:
    ch = row.get("choices", {})
    return ", ".join(f"{k} {v['spacing_rmspe']:.4f}" for k, v in ch.items()) or row.get(
        "skipped", ""
    )


run = experiment(
    "margin",
    "calibration part (first 70 %) of every episode only: GBIRL's choices made on its "
    "first 70 % for each margin, the chosen controller driven on the rest",
    ("margins", MARGINS),
    episode_scores,
    summarise,
    _describe,
)
