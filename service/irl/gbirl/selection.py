"""Holdout selection: how far a GBIRL controller may leave its IDM intent, and the driver's
reaction time, chosen the way the evaluation will judge them (fit on the first part of each
calibration episode, drive the rest from its observed state)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np

from ..config import GBIRLConfig
from ..episode import Episode, delay_steps
from ..idm import idm_spacing_errors_by_delay, parameter_rows
from ..types import FitResult, ProgressEvent, ProgressFn, scaled
from .fit import fit_once
from .problem import fit_intents, with_intent_prior_strength
from .scoring import blend_policy, blended, policy_score


def prefer_simplest(scores: Sequence[float] | np.ndarray, margin: float) -> int:
    """Index of the lowest held-out score, or 0 (the simplest candidate) unless the lowest
    beats it by ``margin`` relative: held-out parts are a fifth of an episode, so small gains
    there are noisy (docs/irl.md records how the margin was chosen)."""
    scores = np.asarray(scores, float)
    best = int(np.argmin(scores))  # the first among ties: the simpler one
    return best if scores[best] < scores[0] * (1.0 - margin) else 0


IntentKey = tuple[float, float]  # (reaction time [s], the intent's textbook prior strength)
# Shortest first part a choice is fitted on, and shortest part it is judged on [steps].
MIN_FIT_STEPS, MIN_HELD_STEPS = 30, 10


def further_strengths(
    rests: Sequence[Episode], cfg: GBIRLConfig, last_whole: bool = False
) -> tuple[float, ...]:
    """The textbook prior's strengths tried besides the configured one. None on a whole
    held-out episode (``last_whole``) unless ``selection.intent_prior_on_whole_episode``:
    across a driver's runs the choice loses (docs/irl.md, "Across runs"). None when a prior of
    the config's own replaces the textbook one (a population's centre), since the textbook
    strength does not reach it. None when the held-out parts are shorter than
    ``selection.intent_prior_min_holdout_s`` together, because on a short held-out part a
    weaker prior wins by chance more often than it should (docs/irl.md)."""
    sel = cfg.selection
    if last_whole and not sel.intent_prior_on_whole_episode:
        return ()
    given = cfg.reward.intent_prior
    if given is not None and given.combine == "replace":
        return ()
    if seconds_of(rests) < sel.intent_prior_min_holdout_s:
        return ()
    return sel.intent_prior_strengths


def delay_table(
    firsts: Sequence[Episode],
    rests: Sequence[Episode],
    cfg: GBIRLConfig,
    progress: ProgressFn | None = None,
    last_whole: bool = False,
) -> tuple[list[dict[str, float]], dict[IntentKey, dict[str, float]]]:
    """For each candidate intent: the IDM calibrated on the first parts with each candidate
    reaction time (no delay first) under the configured prior, then without a delay under
    each further prior strength (``selection.intent_prior_strengths``), and its held-out
    spacing RMSPE on the rests. The first row is the simplest candidate."""
    dt = float(firsts[0].dt)
    # whole steps of the data, in seconds rounded so that JSON shows 0.6, not 0.5999999999999659
    delays = cfg.selection.reaction_delays_s
    candidates = sorted({round(delay_steps(d, dt) * dt, 6) for d in delays} | {0.0})
    base = cfg.reward.intent_prior_strength
    further = [s for s in dict.fromkeys(further_strengths(rests, cfg, last_whole)) if s != base]
    found = fit_intents(firsts, cfg, candidates, progress, further)
    keys: list[IntentKey] = [(d, base) for d in candidates] + [(0.0, s) for s in further]
    intents = dict(zip(keys, found, strict=True))
    held = idm_spacing_errors_by_delay(
        [parameter_rows([intents[k]]) for k in keys],
        [d for d, _ in keys],
        rests,
        cfg.max_accel,
        cfg.max_decel,
    )
    table = [
        {
            "reaction_delay_s": d,
            "intent_prior_strength": strength,
            "holdout_spacing_rmspe": float(err[0]),
        }
        for (d, strength), err in zip(keys, held, strict=True)
    ]
    return table, intents


def holdout_split(
    episodes: Sequence[Episode], cfg: GBIRLConfig
) -> tuple[list[Episode], list[Episode], bool] | None:
    """What the selection fits on and what it judges on, and whether that is a whole episode:
    all of ``episodes`` but the last, judged on the last whole
    (``selection.holdout_last_episode``, several episodes), else ``episodes`` split in time;
    None when they are too short. A whole later run asks what the evaluation across runs asks,
    and gives the choice more held-out data than the end of each episode (docs/irl.md,
    "Across runs")."""
    if cfg.selection.holdout_last_episode and len(episodes) > 1:
        firsts = [ep for ep in episodes[:-1] if len(ep) > MIN_FIT_STEPS]
        if firsts and len(episodes[-1]) > MIN_HELD_STEPS:
            return firsts, [episodes[-1]], True
    pairs = [ep.split(1 - cfg.selection.holdout_fraction) for ep in episodes]
    pairs = [(a, b) for a, b in pairs if len(a) > MIN_FIT_STEPS and len(b) > MIN_HELD_STEPS]
    if not pairs:
        return None
    return [a for a, _ in pairs], [b for _, b in pairs], False


def seconds_of(episodes: Sequence[Episode]) -> float:
    """How long ``episodes`` last together [s]."""
    return sum(len(ep) for ep in episodes) * float(episodes[0].dt) if episodes else 0.0


class HoldoutSelection:
    """The held-out scores GBIRL's two choices are made from.

    The first parts are fitted on, the rests held out (:meth:`of`: the last of several
    episodes whole, else the end of each episode). The reaction time is chosen first, from IDM
    intents calibrated with each candidate delay on the first parts; the policy weight then
    from one GBIRL fit on the first parts with that delay.
    """

    def __init__(
        self,
        firsts: Sequence[Episode],
        rests: Sequence[Episode],
        cfg: GBIRLConfig,
        progress: ProgressFn | None = None,
        last_whole: bool = False,
    ) -> None:
        self.firsts, self.rests, self.cfg = list(firsts), list(rests), cfg
        self.last_whole = last_whole  # the rests are one whole episode, not ends of each
        self.dt = float(firsts[0].dt)
        # the intent (w = 0) first
        self.weights = np.sort(np.asarray(cfg.selection.shrinkage_weights, float))
        self.delay_table, self.intents = delay_table(
            self.firsts, self.rests, cfg, progress, last_whole
        )

    @classmethod
    def of(
        cls, episodes: Sequence[Episode], cfg: GBIRLConfig, progress: ProgressFn | None = None
    ) -> Self | None:
        """The selection on :func:`holdout_split`'s parts; None when they are too short."""
        split = holdout_split(episodes, cfg)
        return None if split is None else cls(*split[:2], cfg, progress, last_whole=split[2])

    @property
    def margin(self) -> float:
        """How much better a richer candidate must be on the held-out part:
        ``selection.whole_episode_margin`` when that part is a whole episode, else
        ``selection.selection_margin``."""
        sel = self.cfg.selection
        if self.last_whole and sel.whole_episode_margin is not None:
            return sel.whole_episode_margin
        return sel.selection_margin

    def intent_for(self, margin: float) -> IntentKey:
        """The reaction time [s] and the intent's prior strength: either is left at its
        simplest (no delay, the configured prior) unless another beats it by ``margin``, so a
        driver whose data do not clearly show a delay keeps the classic, memoryless intent,
        and one whose data do not clearly ask for another prior keeps the configured one."""
        scores = [r["holdout_spacing_rmspe"] for r in self.delay_table]
        row = self.delay_table[prefer_simplest(scores, margin)]
        return row["reaction_delay_s"], row["intent_prior_strength"]

    def delay_for(self, margin: float) -> float:
        """The reaction time [s] of :meth:`intent_for`."""
        return self.intent_for(margin)[0]

    def weight_scores(
        self,
        delay_s: float,
        progress: ProgressFn | None = None,
        strength: float | None = None,
    ) -> np.ndarray:
        """Held-out spacing RMSPE of each policy weight, for GBIRL fitted with ``delay_s``
        and the intent's prior at ``strength`` (None: the configured one)."""
        if strength is None:
            strength = self.cfg.reward.intent_prior_strength
        inner = fit_once(
            self.firsts,
            with_intent_prior_strength(self.cfg, strength),
            progress,
            None,
            delay_s=delay_s,
            intent=self.intents[(delay_s, strength)],
        )
        return policy_score(
            blend_policy(inner.controller, self.weights),
            len(self.weights),
            self.rests,
            self.cfg,
            tail_fraction=0.0,
            selection_restarts=0,
            delay=delay_steps(delay_s, self.dt),
        )


def fit_shrunk(
    episodes: Sequence[Episode], cfg: GBIRLConfig, progress: ProgressFn | None
) -> FitResult:
    """GBIRL, shrunk towards its IDM intent by as much as held-out data ask for.

    What the IRL adds to the intent lowers the calibration score but, on real drivers, often
    does not carry over to later data (docs/irl.md). So the reaction time and the policy
    weight w of u = w*u_GBIRL + (1-w)*u_intent are chosen on held-out data
    (:class:`HoldoutSelection`), and the controller is fitted on all of ``episodes``.
    """
    split = holdout_split(episodes, cfg)
    held_s = 0.0 if split is None else seconds_of(split[1])
    if held_s < cfg.selection.min_holdout_s:
        return fit_intent_alone(episodes, cfg, progress, held_s)
    if split is None:  # only with the gate off: too short to hold anything out
        res = fit_once(episodes, cfg, progress, None)
        res.metrics.update({"policy_weight": 1.0, "reaction_delay_s": 0.0})
        return res
    if progress is not None:  # the selection starts with the IDM searches per delay
        progress(ProgressEvent("intent", 0.0, 0, None, "choosing the reaction time"))
    # Shares of the time: the intents per delay, the held-out fit, the full fit.
    firsts, rests, last_whole = split
    selection = HoldoutSelection(firsts, rests, cfg, scaled(progress, 0.0, 0.25), last_whole)
    margin = selection.margin
    delay_s, strength = selection.intent_for(margin)
    held = selection.weight_scores(delay_s, scaled(progress, 0.25, 0.55), strength)
    best = prefer_simplest(held, margin)  # w = 0 is the first: the intent
    cfg = with_intent_prior_strength(cfg, strength)
    full = fit_once(episodes, cfg, scaled(progress, 0.55, 1.0), None, delay_s=delay_s)
    weights = selection.weights
    w = float(weights[best])
    score = float(
        policy_score(
            blend_policy(full.controller, weights[best : best + 1]),
            1,
            episodes,
            cfg,
            delay=delay_steps(delay_s, selection.dt),
        )[0]
    )
    full.metrics.update(
        {
            "reaction_delay_s": delay_s,
            "intent_prior_strength": strength,
            "policy_weight": w,
            "holdout_spacing_rmspe": float(held[best]),
            # 1: the last of several episodes was held out whole; 0: the end of each
            "holdout_last_episode": float(selection.last_whole),
            "selection_margin": margin,
            "unshrunk_calibration_spacing_rmspe": full.metrics["calibration_spacing_rmspe"],
            "calibration_spacing_rmspe": score,
        }
    )
    full.history["reaction_delay"] = selection.delay_table
    full.history["shrinkage"] = [
        {"policy_weight": float(wi), "holdout_spacing_rmspe": float(h)}
        for wi, h in zip(weights, held, strict=True)
    ]
    if progress is not None:
        progress(ProgressEvent("done", 1.0, 0, score, f"finished (policy weight {w:g})"))
    ctrl = blended(full.controller, w)
    return FitResult(controller=ctrl, metrics=full.metrics, history=full.history)


def fit_intent_alone(
    episodes: Sequence[Episode], cfg: GBIRLConfig, progress: ProgressFn | None, held_s: float
) -> FitResult:
    """GBIRL's controller at policy weight 0 and no reaction delay: its IDM intent. Where
    less than ``selection.min_holdout_s`` could be held out, the holdout choices would be made
    on a few seconds of one drive, and a wrong one can drive far off; with 10 s of data
    (3 s held out) the intent alone was better on both shared files, with and without a
    population (docs/irl.md, "The intent alone on very short data")."""
    res = fit_once(episodes, cfg, progress, None)
    score = float(policy_score(blend_policy(res.controller, np.zeros(1)), 1, episodes, cfg)[0])
    res.metrics.update(
        {
            "policy_weight": 0.0,
            "reaction_delay_s": 0.0,
            "holdout_seconds": round(held_s, 6),
            "unshrunk_calibration_spacing_rmspe": res.metrics["calibration_spacing_rmspe"],
            "calibration_spacing_rmspe": score,
        }
    )
    if progress is not None:
        progress(ProgressEvent("done", 1.0, 0, score, "finished (the intent: too little held out)"))
    return FitResult(
        controller=blended(res.controller, 0.0), metrics=res.metrics, history=res.history
    )
