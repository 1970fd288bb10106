"""The intent's family: GBIRL's controller becomes SUMO's Krauss model where a driver's data
say overwhelmingly that they drive as Krauss does rather than as IDM does.

Why a switch on overwhelming evidence and not a choice: on the two real files Krauss
calibrated as the intent is forecasts drivers no better than IDM, and the family with the lower
calibration error drives the later data worse as often as better; but SUMO's Krauss personas
are fitted by Krauss about ten times better than by any IDM, and there the IRL on an IDM
intent cannot catch up. The ratio of the two calibration errors separates the two where the
data are long enough to be evidence: on 60 s or more of a real drive Krauss never came below
0.30 of the intent's error, on SUMO's Krauss persona it is a tenth (docs/benchmarks.md, "Krauss
on overwhelming evidence"); on 10 s it fell to 0.16 and drove the rest worse.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..config import GBIRLConfig
from ..episode import Episode, data_seconds
from ..idm import idm_spacing_errors, parameter_rows
from ..krauss import calibrate_krauss, krauss_controller
from ..types import FitResult
from .problem import intent_idm_config


def with_intent_family(res: FitResult, episodes: Sequence[Episode], cfg: GBIRLConfig) -> FitResult:
    """``res``, or a Krauss controller where Krauss's calibration error is below
    ``cfg.reward.intent_family_switch_ratio`` times the IDM intent's (unpenalised, at the
    controller's reaction time, in the loop the intent is calibrated in), on demonstrations of
    at least ``cfg.reward.intent_family_min_s`` seconds. The metrics say what
    was compared either way; the Krauss controller's meta names the controller it replaced."""
    ratio = cfg.reward.intent_family_switch_ratio
    intent = res.controller.meta.get("reward", {}).get("intent")
    if not ratio or intent is None or data_seconds(episodes) < cfg.reward.intent_family_min_s:
        return res
    icfg = intent_idm_config(cfg)
    (intent_err,) = idm_spacing_errors(
        parameter_rows([intent]),
        episodes,
        icfg.max_accel,
        icfg.max_decel,
        icfg.restarts,
        icfg.restart_min_s,
        delay_s=float(res.metrics.get("reaction_delay_s", 0.0)),
        leader_motion=icfg.leader_motion,
    )
    params, krauss_err = calibrate_krauss(episodes, icfg)
    if not (np.isfinite(intent_err) and intent_err > 0 and np.isfinite(krauss_err)):
        return res  # nothing to compare: a broken-down fit is no evidence either way
    to_intent = krauss_err / intent_err
    switched = bool(to_intent < ratio)
    res.metrics.update(
        {
            "intent_calibration_spacing_rmspe": float(intent_err),
            "krauss_calibration_spacing_rmspe": float(krauss_err),
            "krauss_to_intent": float(to_intent),
            "intent_family_krauss": float(switched),
        }
    )
    if not switched:
        return res
    replaced = res.controller
    controller = krauss_controller(
        params,
        float(episodes[0].dt),
        replaced.limits,
        meta={
            "intent_family": {
                "family": "krauss",
                "switch_ratio": float(ratio),
                "krauss_to_intent": float(to_intent),
                "replaced": {"kind": replaced.kind, "intent": intent},
            },
            "config": replaced.meta.get("config", cfg.model_dump()),
        },
    )
    res.metrics["calibration_spacing_rmspe"] = float(krauss_err)
    res.metrics["reaction_delay_s"] = 0.0  # Krauss's own T is its reaction
    return FitResult(controller=controller, metrics=res.metrics, history=res.history)
