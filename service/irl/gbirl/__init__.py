"""Gradient-based IRL (thesis Eq. 19-32) around the ADHDP inner loop.

For reward parameters theta the inner loop returns the fixed point W*(theta); the policy is
h(x) = argmin_u W*(theta) . phi(x, u). The outer loss compares that policy with the driver:

* closed-loop spacing loss -- the policy is unrolled in torch through the exact kinematics
  behind the recorded leader on multiple-shooting windows (each restarted from the observed
  state, so one early mistake does not dominate and gradients stay bounded), scored with the
  protocol's squared spacing RMSPE;
* open-loop policy error e = u* - u_expert at the expert states (Eq. 19), the thesis's loss,
  kept as a regulariser.

dL/dtheta flows through the inner fixed point by implicit differentiation
(:meth:`ValueIteration.implicit_vjp`), never through unrolled value iterations.

The modules follow a fit: ``data`` (pairs, patterns, windows), ``problem`` (the prepared fit),
``rollout`` (the differentiable closed loop and gradient), ``scoring`` (calibration scores and
the blend with the intent), ``fit`` (prepare -> screen -> refine -> finalise) and
``selection`` (the held-out choice of reaction time and blend weight).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..config import GBIRLConfig
from ..episode import Episode, expert_arrays
from ..rewards import Reward
from ..types import FitResult, ProgressEvent, ProgressFn
from .data import PRIOR, delayed_pairs, make_windows, sample_patterns
from .family import with_intent_family
from .fit import fit_once
from .problem import intent_bags, with_intent_bagging_for
from .rollout import implicit_grad, torch_rollout
from .scoring import blend_policy, blended, calibration_score, policy_score, qpolicy_batch
from .selection import HoldoutSelection, fit_shrunk, prefer_simplest


def fit_gbirl(
    episodes: Sequence[Episode],
    cfg: GBIRLConfig | None = None,
    *,
    progress: ProgressFn | None = None,
    reward: Reward | None = None,
) -> FitResult:
    """Fit a personal car-following controller by GBIRL on the given (calibration) episodes."""
    cfg = with_intent_bagging_for(cfg or GBIRLConfig(), episodes)
    # The tensors are small (thousands x dozens): intra-op threading only adds overhead, and
    # workers run one fit per core anyway.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if cfg.selection.shrinkage == "none" or cfg.reward.intent != "idm" or reward is not None:
            res = fit_once(episodes, cfg, progress, reward)
        else:
            res = fit_shrunk(episodes, cfg, progress)
        if cfg.reward.intent == "idm" and reward is None:
            # how many calibrations the intent is the mean of (1: one on all of the data)
            res.metrics["intent_bags"] = float(len(intent_bags(episodes, cfg.reward.intent_bags)))
            res = with_intent_family(res, episodes, cfg)
        return res
    finally:
        torch.set_num_threads(threads)


__all__ = [
    "PRIOR",
    "FitResult",
    "HoldoutSelection",
    "ProgressEvent",
    "blend_policy",
    "blended",
    "calibration_score",
    "delayed_pairs",
    "expert_arrays",
    "fit_gbirl",
    "fit_once",
    "implicit_grad",
    "make_windows",
    "policy_score",
    "prefer_simplest",
    "qpolicy_batch",
    "sample_patterns",
    "torch_rollout",
]
