"""A GBIRL fit's problem, prepared once from the episodes and the config: the reward, the
basis, the inner loop's value iteration on its patterns, the outer loss and the score."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..adhdp import DTYPE, ValueIteration
from ..baselines.idm import calibrate_searches, config_prior, textbook_prior
from ..basis import BasisSpec, BasisTables, Standardizer, argmin_u
from ..config import GBIRLConfig, IDMConfig
from ..dynamics import make_car_dynamics
from ..episode import Episode, data_seconds, delay_steps, expert_arrays, without_block
from ..idm import NAMES, IDMPrior
from ..rewards import CarTrackingReward, Reward
from ..types import ProgressEvent, ProgressFn, Throttle
from .adjoint import RolloutSpacing, SpacingLoss, covers
from .data import (
    CAR_FEATURES_INTENT,
    CAR_FEATURES_INV,
    PRIOR,
    delayed_pairs,
    make_windows,
    sample_patterns,
)
from .rollout import torch_rollout
from .scoring import calibration_score


def fit_intent(
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    delay_s: float = 0.0,
    progress: ProgressFn | None = None,
) -> dict[str, float]:
    """IDM parameters of the intended acceleration: the calibrated baseline's own search,
    with the driver's reaction time ``delay_s`` and a prior towards the textbook parameters
    (``intent_prior_strength``), neither of which the baseline has."""
    return fit_intents(episodes, cfg, [delay_s], progress)[0]


def fit_intents(
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    delays_s: Sequence[float],
    progress: ProgressFn | None = None,
    strengths: Sequence[float] = (),
) -> list[dict[str, float]]:
    """:func:`fit_intent` for each reaction time, then without a delay under each of the
    textbook prior's further ``strengths`` (the caller passes each once, the config's own not
    among them); every search exactly as alone, all in lockstep (one closed loop: a search on
    its own is mostly the loop's fixed cost per step)."""
    configs = [cfg] * len(delays_s) + [with_intent_prior_strength(cfg, s) for s in strengths]
    delays = [*delays_s, *[0.0] * len(strengths)]
    bags = intent_bags(episodes, cfg.reward.intent_bags)
    datasets = [d for _ in configs for d in bags]
    found = calibrate_searches(
        datasets,
        intent_idm_config(cfg),  # its prior aside, the same search for every strength
        [d for d in delays for _ in bags],
        [own_or_config_prior(c, d) for c in configs for d in bags],
        progress,
    )
    params = [par for par, _, _ in found]
    if len(bags) > 1:  # each candidate's intent: the geometric mean of its bag's fits
        params = [
            {k: float(np.exp(np.mean([np.log(p[k]) for p in group]))) for k in NAMES}
            for group in (params[i : i + len(bags)] for i in range(0, len(params), len(bags)))
        ]
    return [{**par, "max_decel": float(cfg.max_decel)} for par in params]


def with_intent_bagging_for(cfg: GBIRLConfig, episodes: Sequence[Episode]) -> GBIRLConfig:
    """``cfg`` for a fit on ``episodes``: bagging of the intent off where the demonstrations
    last less or more than ``intent_bag_seconds`` together. The whole fit's data decide once,
    so the holdout choices and the final intent are bagged alike."""
    lo, hi = cfg.reward.intent_bag_seconds
    if cfg.reward.intent_bags < 2 or lo <= data_seconds(episodes) <= hi:
        return cfg
    return cfg.model_copy(update={"reward": cfg.reward.model_copy(update={"intent_bags": 0})})


def intent_bags(episodes: Sequence[Episode], bags: int) -> list[list[Episode]]:
    """The data each of an intent's calibrations sees: all of ``episodes`` (``bags`` < 2), or
    each of ``bags`` leave-one-block-out bags of them (all of them where a bag would be empty:
    too short a demonstration to cut)."""
    if bags < 2:
        return [list(episodes)]
    out = [without_block(episodes, j, bags) for j in range(bags)]
    return out if all(out) else [list(episodes)]


def with_intent_prior_strength(cfg: GBIRLConfig, strength: float) -> GBIRLConfig:
    """``cfg`` with the intent's textbook prior at ``strength``."""
    if strength == cfg.reward.intent_prior_strength:
        return cfg
    reward = cfg.reward.model_copy(update={"intent_prior_strength": float(strength)})
    return cfg.model_copy(update={"reward": reward})


def intent_idm_config(cfg: GBIRLConfig) -> IDMConfig:
    """The calibration GBIRL's intent gets: GBIRL's own choices, not the baseline's defaults.
    The intent is calibrated in the loop the controller is scored and driven in (the leader
    moving ballistically, as in SUMO), with GBIRL's acceleration limit."""
    return IDMConfig(
        seed=cfg.seed,
        max_accel=cfg.max_accel,
        max_decel=cfg.max_decel,
        prior_strength=cfg.reward.intent_prior_strength,
        prior_form=cfg.reward.intent_prior_form,
        prior_per_s=cfg.reward.intent_prior_per_s,
        restarts=2,
        leader_motion="ballistic",
    )


def own_or_config_prior(cfg: GBIRLConfig, episodes: Sequence[Episode]) -> IDMPrior | None:
    """The prior the intent's search runs under: :func:`intent_prior`, else the textbook prior
    at the config's strength (None: none)."""
    own = intent_prior(cfg, episodes)
    return own if own is not None else config_prior(intent_idm_config(cfg), episodes)


def intent_prior(cfg: GBIRLConfig, episodes: Sequence[Episode]) -> IDMPrior | None:
    """The config's own prior on the intent as the calibration applies it (None: the
    textbook prior at ``intent_prior_strength``). A prior given with ``combine="add"`` is
    added to the textbook prior (weighed by ``episodes``' length with
    ``intent_prior_per_s``); at strength 0 that is the textbook prior itself."""
    given = cfg.reward.intent_prior
    if given is None:
        return None
    own = IDMPrior(
        centre=np.log([given.centre[k] for k in NAMES]),
        scale=np.array([given.scale[k] for k in NAMES]),
        strength=given.strength,
    )
    if given.combine == "replace":
        return own
    reward = cfg.reward
    textbook = textbook_prior(reward.intent_prior_strength, reward.intent_prior_per_s, episodes)
    return textbook.combined(own)


@dataclass
class Problem:
    """Everything the screening, the refinement and the final solve share."""

    cfg: GBIRLConfig
    episodes: list[Episode]
    rng: np.random.Generator
    dt: float
    delay: int  # reaction time in steps
    delay_s: float  # the same in seconds, whole steps
    vmax: float
    intent: dict[str, float] | None
    gamma: float
    reward: Reward
    spec: BasisSpec
    tables: BasisTables
    std: Standardizer
    dynamics: Any  # CarKinematics or LearnedCarDynamics: step() and to_dict()
    safety: dict[str, float] | None
    vi: ValueIteration
    patterns: tuple[torch.Tensor, torch.Tensor]
    windows: dict[str, torch.Tensor]
    obs_sq: float
    expert: tuple[torch.Tensor, torch.Tensor]
    u_var: float
    # The closed-loop loss with its reverse pass by hand, where it covers the basis (None:
    # torch's autograd through torch_rollout).
    spacing: RolloutSpacing | None = None

    def cost(self, raw: torch.Tensor) -> torch.Tensor:
        """Stage cost of every pattern for the raw reward parameters."""
        return self.reward.cost(self.patterns[0], self.patterns[1], raw)

    def prior(self, raw: torch.Tensor) -> torch.Tensor:
        """The weak prior on the references s0 and T (squared standard scores)."""
        vals = self.reward.values(raw)
        out = torch.zeros((), dtype=DTYPE)
        for i, p in enumerate(self.reward.params):
            if p.name in PRIOR:
                mu, sd = PRIOR[p.name]
                out = out + ((vals[i] - mu) / sd) ** 2
        return out

    def prior_penalty(self, raw: torch.Tensor) -> float:
        """The prior as the selection score adds it."""
        return self.cfg.outer.prior_weight * float(self.prior(raw.detach()))

    def loss(self, W: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        """Outer loss: closed-loop spacing on the windows, the normalised open-loop policy
        error at the expert's states, and the prior."""
        cfg = self.cfg
        # squared-RMSPE scale of the loss is ~0.01, hence the prior's smaller weight here
        total = 0.1 * cfg.outer.prior_weight * self.prior(raw)
        if self.spacing is not None:
            total = total + SpacingLoss.apply(W, self.spacing)
        else:
            win = self.windows
            sim = torch_rollout(
                self.tables,
                self.std,
                W,
                win,
                self.dt,
                cfg.max_accel,
                cfg.max_decel,
                self.safety,
                self.delay,
            )
            total = total + ((sim - win["obs"]) ** 2).sum() / self.obs_sq
        v_lo = np.array([-cfg.max_decel]) / self.std.u_scale
        v_hi = np.array([cfg.max_accel]) / self.std.u_scale
        xe, ue = self.expert
        u = self.std.u(argmin_u(self.tables, W, self.std.z(xe), v_lo, v_hi))[:, 0]
        return total + cfg.outer.policy_weight * (((u - ue) ** 2).mean() / self.u_var)

    def score(self, candidates: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> np.ndarray:
        """Selection score of (raw, W) candidates, each as if scored alone: calibration closed
        loop plus the prior."""
        Ws = np.stack([w.numpy() for _, w in candidates])
        sc = calibration_score(
            self.tables, self.std, Ws, self.episodes, self.cfg, self.safety, self.delay
        )
        return sc + np.array([self.prior_penalty(r) for r, _ in candidates])


def prepare(
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    notify: Throttle,
    reward: Reward | None,
    delay_s: float,
    intent: dict[str, float] | None,
    intent_progress: ProgressFn | None = None,
) -> Problem:
    """The problem of one fit. The draws happen in a fixed order (the patterns, then the
    screening's restarts), so a seed gives the same fit."""
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    dt = float(episodes[0].dt)
    X, U = expert_arrays(episodes)
    vmax = float(max(X[:, 1].max(), X[:, 2].max(), 1.0))
    # The intent belongs to the built-in tracking reward; a caller's own reward keeps its form.
    if intent is None and cfg.reward.intent == "idm" and reward is None:
        notify(ProgressEvent("intent", 0.0, 0, None, "calibrating the IDM intent"), force=True)
        intent = fit_intent(episodes, cfg, delay_s, intent_progress)
    delay = delay_steps(delay_s, dt)
    gamma = cfg.inner.gamma
    if gamma is None:
        gamma = 0.8 if intent is not None else 0.95
    reward = reward or CarTrackingReward(
        gap_form=cfg.reward.gap_form,
        v_free_default=1.3 * vmax,
        free_speed=cfg.reward.free_speed_term,
        intent=intent,
    )
    spec, std = _basis(X, cfg, intent)
    tables = spec.tables()
    xp, up = sample_patterns(
        X, U, cfg.inner.n_patterns, rng, max_accel=cfg.max_accel, max_decel=cfg.max_decel
    )
    dyn = make_car_dynamics(
        cfg.inner.dynamics,
        dt,
        max_accel=cfg.max_accel,
        max_decel=cfg.max_decel,
        transitions=_transitions(episodes) if cfg.inner.dynamics == "learned" else None,
        seed=cfg.seed,
    )
    safety = _safety(X, cfg)
    vi = ValueIteration(
        tables,
        std,
        xp,
        up,
        np.asarray(dyn.step(xp, up)),
        u_lo=np.array([-cfg.max_decel]),
        u_hi=np.array([cfg.max_accel]),
        gamma=gamma,
        ridge=cfg.inner.ridge,
    )
    windows, obs_sq = _windows(episodes, cfg, dt)
    spacing = None
    if covers(tables, std):
        spacing = RolloutSpacing(
            tables,
            std,
            {k: v.numpy() for k, v in windows.items()},
            dt,
            cfg.max_accel,
            cfg.max_decel,
            safety,
            delay,
            obs_sq,
        )
    Xe, Ue = delayed_pairs(episodes, delay)
    return Problem(
        cfg=cfg,
        episodes=list(episodes),
        rng=rng,
        dt=dt,
        delay=delay,
        delay_s=round(delay * dt, 6),  # whole steps; rounded so JSON shows 0.6, not 0.59999
        vmax=vmax,
        intent=intent,
        gamma=gamma,
        reward=reward,
        spec=spec,
        tables=tables,
        std=std,
        dynamics=dyn,
        safety=safety,
        vi=vi,
        patterns=(torch.as_tensor(xp, dtype=DTYPE), torch.as_tensor(up, dtype=DTYPE)),
        windows=windows,
        obs_sq=obs_sq,
        expert=(torch.as_tensor(Xe, dtype=DTYPE), torch.as_tensor(Ue[:, 0], dtype=DTYPE)),
        u_var=float(U.var()) + 1e-3,
        spacing=spacing,
    )


def _windows(
    episodes: Sequence[Episode], cfg: GBIRLConfig, dt: float
) -> tuple[dict[str, torch.Tensor], float]:
    """The closed-loop loss's windows (overlapping by half) and the sum of their squared
    observed gaps, which normalises the loss."""
    length = max(int(round(cfg.outer.window_s / dt)), 5)
    stride = max(int(round(cfg.outer.window_s / 2 / dt)), 1)
    win_np = make_windows(episodes, length, stride, cfg.outer.max_windows)
    windows = {k: torch.as_tensor(v, dtype=DTYPE) for k, v in win_np.items()}
    return windows, float((win_np["obs"] ** 2).sum())


def _safety(X: np.ndarray, cfg: GBIRLConfig) -> dict[str, float] | None:
    """The collision filter's settings: its minimum gap from the closest the driver came."""
    if not cfg.safety_filter:
        return None
    return {
        "min_gap": float(np.clip(0.5 * X[:, 0].min(), 0.3, 2.0)),
        "urgent_decel": cfg.safety_urgent_decel,
    }


def _basis(
    X: np.ndarray, cfg: GBIRLConfig, intent: dict[str, float] | None
) -> tuple[BasisSpec, Standardizer]:
    """The Q-function's basis: on (a_IDM, v, vl - v, a_prev) with an intent, else on
    (gap, 1/gap, v, vl - v, a_prev)."""
    feat_names, transform = (
        (CAR_FEATURES_INTENT, "car_idm_intent")
        if intent is not None
        else (CAR_FEATURES_INV, "car_inv_gap")
    )
    spec = BasisSpec(
        n_x=len(feat_names),
        n_u=1,
        state_degree=cfg.inner.state_degree,
        u_linear_degree=cfg.inner.u_linear_degree,
        u_quadratic_degree=cfg.inner.u_quadratic_degree,
        state_names=feat_names,
        control_names=("accel",),
    )
    return spec, Standardizer.fit(X, np.array([1.0]), transform, intent)


def _transitions(episodes: Sequence[Episode]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recorded (x, u, x_next) for the learned dynamics."""
    states = [np.stack([e.gap, e.speed, e.leader_speed, e.prev_accel()], 1) for e in episodes]
    xs = np.concatenate([s[:-1] for s in states])
    us = np.concatenate([e.kinematic_accel()[:-1, None] for e in episodes])
    xn = np.concatenate([s[1:] for s in states])
    return xs, us, xn
