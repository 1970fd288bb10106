"""Outer loop: gradient-based IRL (thesis Eq. 19-32) around the ADHDP inner loop.

For reward parameters theta the inner loop returns the fixed point W*(theta); the policy is
h(x) = argmin_u W*(theta) . phi(x, u). The outer loss compares that policy with the driver:

* closed-loop spacing loss -- the policy is unrolled in torch through the exact kinematics
  behind the recorded leader on multiple-shooting windows (each restarted from the observed
  state, so one early mistake does not dominate and gradients stay bounded), scored with the
  protocol's squared spacing RMSPE;
* open-loop policy error e = u* - u_expert at the expert states (MSE or MAE, Eq. 19), the
  thesis's loss, kept as a regulariser.

dL/dtheta flows through the inner fixed point by implicit differentiation
(:meth:`ValueIteration.implicit_vjp`), never through unrolled value iterations. The inner loop
is warm-started from the previous W between outer steps. Several random thetas are screened and
the best are refined; the winner is picked on the calibration data alone.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .adhdp import DTYPE, ValueIteration
from .artifact import Controller, idm_accel
from .basis import BasisSpec, BasisTables, Standardizer, argmin_u
from .config import GBIRLConfig, IDMConfig
from .dynamics import CAR_STATES, make_car_dynamics
from .episode import (
    Episode,
    delay_steps,
    restart_points,
    safety_cap,
    simulate,
    spacing_rmspe,
)
from .rewards import CarTrackingReward, Reward

# Weak prior (mean, std) on the references; typical human values (Treiber & Kesting).
PRIOR = {"s0": (2.0, 2.0), "T": (1.4, 0.8)}
CAR_FEATURES_INV = ("gap", "inv_gap", "speed", "rel_speed", "prev_accel")
CAR_FEATURES_INTENT = ("idm_accel", "speed", "rel_speed", "prev_accel")
# Weights of the learned terms that leave the intent alone: the screening always tries the
# intended policy itself, so the selection can only improve on the calibrated intent.
PURE_INTENT = {"w_gap": 1e-5, "w_dv": 1e-4, "w_v": 1e-6, "w_jerk": 1e-3}


@dataclass
class ProgressEvent:
    phase: str
    fraction: float
    iteration: int
    loss: float | None
    message: str = ""


@dataclass
class FitResult:
    controller: Controller
    metrics: dict[str, float]
    history: dict[str, list[Any]] = field(default_factory=dict)


ProgressFn = Callable[[ProgressEvent], None]


class _Throttle:
    """Calls progress at most ``rate`` times per second (plus the final event)."""

    def __init__(self, fn: ProgressFn | None, rate: float = 4.0) -> None:
        self.fn, self.min_gap, self.last = fn, 1.0 / rate, 0.0

    def __call__(self, ev: ProgressEvent, force: bool = False) -> None:
        if self.fn is None:
            return
        now = time.monotonic()
        if force or now - self.last >= self.min_gap:
            self.last = now
            self.fn(ev)


OPTIMIZERS: dict[str, Callable[[list[torch.Tensor], float], torch.optim.Optimizer]] = {
    # Eq. 23-32 of the thesis: plain gradient descent, momentum, Nesterov, Adagrad, RMSprop, Adam.
    "sgd": lambda p, lr: torch.optim.SGD(p, lr=lr),
    "momentum": lambda p, lr: torch.optim.SGD(p, lr=lr, momentum=0.9),
    "nesterov": lambda p, lr: torch.optim.SGD(p, lr=lr, momentum=0.9, nesterov=True),
    "adagrad": lambda p, lr: torch.optim.Adagrad(p, lr=lr),
    "rmsprop": lambda p, lr: torch.optim.RMSprop(p, lr=lr),
    "adam": lambda p, lr: torch.optim.Adam(p, lr=lr),
}


def implicit_grad(
    vi: ValueIteration,
    reward_cost: Callable[[torch.Tensor], torch.Tensor],
    raw: torch.Tensor,
    W_star: torch.Tensor,
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
) -> tuple[float, torch.Tensor]:
    """Loss and dL/draw through the fixed point W*(raw) (implicit function theorem)."""
    W = W_star.detach().clone().requires_grad_(True)
    r = raw.detach().clone().requires_grad_(True)
    loss = loss_fn(W, r)
    gW, gr_direct = torch.autograd.grad(loss, (W, r), allow_unused=True)
    r2 = raw.detach().clone().requires_grad_(True)
    c = reward_cost(r2)
    w = vi.implicit_vjp(W_star, c.detach(), gW)
    (gr,) = torch.autograd.grad(c, r2, grad_outputs=w)
    if gr_direct is not None:
        gr = gr + gr_direct
    return float(loss.detach()), gr


# ---------------------------------------------------------------------------- car helpers
def expert_arrays(episodes: Sequence[Episode]) -> tuple[np.ndarray, np.ndarray]:
    """States (gap, speed, leader_speed, prev_accel) and kinematic accelerations, stacked."""
    xs, us = [], []
    for ep in episodes:
        xs.append(np.stack([ep.gap, ep.speed, ep.leader_speed, ep.prev_accel()], axis=1))
        us.append(ep.kinematic_accel()[:, None])
    return np.concatenate(xs), np.concatenate(us)


def delayed_pairs(episodes: Sequence[Episode], delay: int) -> tuple[np.ndarray, np.ndarray]:
    """What the driver perceived and what they did ``delay`` steps later, stacked: the pairs
    a policy with that reaction time is judged on (``expert_arrays`` for delay 0)."""
    if delay == 0:
        return expert_arrays(episodes)
    xs, us = [], []
    for ep in episodes:
        if len(ep) > delay + 1:
            x, u = expert_arrays([ep])
            xs.append(x[:-delay])
            us.append(u[delay:])
    if not xs:
        return expert_arrays(episodes)
    return np.concatenate(xs), np.concatenate(us)


def sample_patterns(
    X: np.ndarray,
    U: np.ndarray,
    n: int,
    rng: np.random.Generator,
    *,
    noise: float,
    uniform_fraction: float,
    max_accel: float,
    max_decel: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Patterns around the states the demonstration visits (not a uniform box).

    A uniform box over (gap, speed, leader speed, accel) would spend most patterns on states a
    follower never reaches (40 m gaps at standstill), where the polynomial Q need not be right.
    """
    idx = rng.integers(0, len(X), size=n)
    sd = X.std(0) + np.array([0.5, 0.2, 0.2, 0.1])
    x = X[idx].copy()
    x[:, 0] = np.maximum(x[:, 0] * np.exp(0.3 * noise * rng.standard_normal(n)), 0.5)
    x[:, 1] = np.maximum(x[:, 1] + noise * sd[1] * rng.standard_normal(n), 0.0)
    x[:, 2] = np.maximum(x[:, 2] + noise * sd[2] * rng.standard_normal(n), 0.0)
    x[:, 3] = np.clip(x[:, 3] + noise * sd[3] * rng.standard_normal(n), -max_decel, max_accel)
    usd = U.std() + 0.1
    u = U[idx, 0] + usd * rng.standard_normal(n)
    uni = rng.random(n) < uniform_fraction
    u[uni] = rng.uniform(-min(max_decel, 4.0), max_accel, size=int(uni.sum()))
    u = np.clip(u, -max_decel, max_accel)
    return x, u[:, None]


def make_windows(
    episodes: Sequence[Episode], length: int, stride: int, max_windows: int
) -> dict[str, np.ndarray]:
    """Multiple-shooting windows (B, L): initial state and the leader/observed gap sequences."""
    rows: dict[str, list[Any]] = {k: [] for k in ("s0", "v0", "a0", "vl", "obs")}
    for ep in episodes:
        n = len(ep)
        L = min(length, n - 1)
        pa = ep.prev_accel()
        for a in range(0, max(n - L, 0) + 1, max(stride, 1)):
            rows["s0"].append(ep.gap[a])
            rows["v0"].append(ep.speed[a])
            rows["a0"].append(pa[a])
            rows["vl"].append(ep.leader_speed[a : a + L])
            rows["obs"].append(ep.gap[a : a + L])
    L = min(len(v) for v in rows["vl"])
    out = {
        "s0": np.array(rows["s0"]),
        "v0": np.array(rows["v0"]),
        "a0": np.array(rows["a0"]),
        "vl": np.stack([v[:L] for v in rows["vl"]]),
        "obs": np.stack([v[:L] for v in rows["obs"]]),
    }
    if len(out["s0"]) > max_windows:
        keep = np.linspace(0, len(out["s0"]) - 1, max_windows).round().astype(int)
        out = {k: v[keep] for k, v in out.items()}
    return out


def torch_rollout(
    tables: BasisTables,
    std: Standardizer,
    W: torch.Tensor,
    win: dict[str, torch.Tensor],
    dt: float,
    max_accel: float,
    max_decel: float,
    safety: dict[str, float] | None = None,
    delay: int = 0,
) -> torch.Tensor:
    """Differentiable closed loop (the same update as the numpy one), gaps (B, L).

    With ``delay`` > 0 the policy acts on the state of ``delay`` steps before, the window's
    first state until then (as :class:`~service.irl.episode.ObservationDelay`).
    """
    v_lo = np.array([-max_decel]) / std.u_scale
    v_hi = np.array([max_accel]) / std.u_scale
    s, v, ap = win["s0"], win["v0"], win["a0"]
    vl_all = win["vl"]
    # the leader moves ballistically too, as in simulate()
    vl_step = 0.5 * (vl_all + torch.cat([vl_all[:, 1:], vl_all[:, -1:]], dim=1))
    out = []
    seen: list[torch.Tensor] = []
    for k in range(vl_all.shape[1]):
        out.append(s)
        vl = vl_all[:, k]
        seen.append(torch.stack([s, v, vl, ap], dim=-1))
        x = seen[max(k - delay, 0)]
        z = std.z(x)
        u = std.u(argmin_u(tables, W, z, v_lo, v_hi))[:, 0]
        if safety:
            u = safety_cap(x[:, 0], x[:, 1], x[:, 2], u, **safety)
        u = torch.clamp(u, min=-max_decel, max=max_accel)
        vn = torch.clamp(v + u * dt, min=0.0)
        acc = (vn - v) / dt
        s = s + (vl_step[:, k] - 0.5 * (v + vn)) * dt
        v, ap = vn, acc
    return torch.stack(out, dim=1)


def qpolicy_batch(
    tables: BasisTables,
    std: Standardizer,
    Ws: np.ndarray,
    max_accel: float,
    max_decel: float,
    safety: dict[str, float] | None = None,
) -> Callable[..., np.ndarray]:
    """numpy policy for a population of weight vectors Ws (P, p), one per closed-loop lane."""
    v_lo = np.array([-max_decel]) / std.u_scale
    v_hi = np.array([max_accel]) / std.u_scale

    def pol(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        z = std.z(np.stack([s, v, vl, ap], axis=-1))
        u = std.u(argmin_u(tables, Ws, z, v_lo, v_hi))[:, 0]
        return u if not safety else safety_cap(s, v, vl, u, **safety)

    return pol


def calibration_score(
    tables: BasisTables,
    std: Standardizer,
    Ws: np.ndarray,
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    box: tuple[float, float] | None = None,
    safety: dict[str, float] | None = None,
    delay: int = 0,
) -> np.ndarray:
    """Mean closed-loop spacing RMSPE per candidate W over runs from observed states.

    Each episode is run from its start and restarted from the observed state at
    1 - tail_fraction of it (rehearsing the evaluation protocol inside the calibration data:
    it prefers candidates that recover from a fresh start over ones that only fit the single
    long run), and at the ``selection_restarts`` points the IDM baseline's objective uses.
    """
    b_lo, b_hi = box or (-cfg.max_decel, cfg.max_accel)
    Ws = np.atleast_2d(Ws)
    pol = qpolicy_batch(tables, std, Ws, b_hi, -b_lo, safety)
    return policy_score(pol, len(Ws), episodes, cfg, delay=delay)


def policy_score(
    pol: Callable[..., np.ndarray],
    population: int,
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    *,
    tail_fraction: float | None = None,
    selection_restarts: int | None = None,
    delay: int = 0,
) -> np.ndarray:
    """:func:`calibration_score` for any batched policy of ``population`` candidates
    (``delay``: its reaction time in steps)."""
    tail = cfg.tail_fraction if tail_fraction is None else tail_fraction
    extra = cfg.selection_restarts if selection_restarts is None else selection_restarts
    tot = np.zeros(population)
    runs = 0
    with np.errstate(all="ignore"):
        for ep in episodes:
            starts = set(restart_points(len(ep), ep.dt, extra, 60.0))
            m = int((1 - tail) * len(ep))
            if tail > 0 and len(ep) - m > 10:
                starts.add(m)
            pa = ep.prev_accel()
            for q in sorted(starts):
                sim = simulate(
                    pol,
                    ep.leader_speed[q:],
                    v0=np.full(population, ep.speed[q]),
                    s0=ep.gap[q],
                    dt=ep.dt,
                    a0=pa[q],
                    max_accel=cfg.max_accel,
                    max_decel=cfg.max_decel,
                    delay=delay,
                )["gap"]
                obs = ep.gap[q:]
                err = np.sqrt(((sim - obs) ** 2).sum(1) / (obs**2).sum())
                tot += np.where(np.isfinite(err), err, 1e3)
                runs += 1
    return tot / max(runs, 1)


def blended(controller: Controller, policy_weight: float) -> Controller:
    """The same GBIRL controller with its output blended with its reward's IDM intent."""
    intent = controller.meta["reward"]["intent"]
    meta = {
        **controller.meta,
        "blend": {
            "policy_weight": float(policy_weight),
            "intent": {k: float(intent[k]) for k in ("v0", "T", "s0", "a", "b")},
        },
    }
    return Controller(
        algorithm=controller.algorithm,
        kind=controller.kind,
        parameters=controller.parameters,
        arrays=controller.arrays,
        meta=meta,
        limits=controller.limits,
    )


def _blend_policy(controller: Controller, weights: np.ndarray) -> Callable[..., np.ndarray]:
    """Batched policy: candidate i blends the (unblended) ``controller``'s output with its
    intent at weight ``weights[i]``. The artifact (:func:`blended`) blends before its collision
    filter, this after it: the two differ only where the filter acts."""
    intent = controller.meta["reward"]["intent"]
    max_decel = controller.limits["max_decel"]

    def pol(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        u = controller.act_batch(s, v, vl, ap)
        return weights * u + (1.0 - weights) * idm_accel(s, v, vl, intent, max_decel)

    return pol


def comfort_box(u: np.ndarray, cfg: GBIRLConfig) -> tuple[float, float]:
    """Box for argmin_u: the vehicle limits, or the driver's own observed acceleration range.

    A human rarely uses the car's 3 m/s^2 / 9 m/s^2; IDM encodes that as its a and b
    parameters. A quadratic-Q policy is affine in the state inside the box, so this box is
    what bounds its response to a large gap error (a leader pulling away, a cut-in).
    """
    lo, hi = -cfg.max_decel, cfg.max_accel
    if cfg.comfort_limits == "data" and len(u) > 10:
        q = cfg.comfort_quantile
        hi = float(np.clip(np.quantile(u, q) * cfg.comfort_margin, 0.3, cfg.max_accel))
        lo = float(np.clip(np.quantile(u, 1 - q) * cfg.comfort_margin, -cfg.max_decel, -0.3))
    return lo, hi


def _draw_raw(reward: Reward, rng: np.random.Generator, vmax: float) -> torch.Tensor:
    if not isinstance(reward, CarTrackingReward):
        base = reward.raw_from_values()
        return base + torch.as_tensor(rng.normal(0.0, 1.5, size=len(base)), dtype=DTYPE)
    vals = {
        "s0": rng.uniform(0.5, 5.0),
        "T": rng.uniform(0.4, 2.5),
        "v_free": vmax * rng.uniform(1.0, 1.6) + 1.0,
        "w_gap": float(np.exp(rng.uniform(np.log(1e-3), np.log(1.0)))),
        "w_dv": float(np.exp(rng.uniform(np.log(1e-2), np.log(10.0)))),
        "w_v": float(np.exp(rng.uniform(np.log(1e-4), np.log(1e-1)))),
        "w_jerk": float(np.exp(rng.uniform(np.log(1e-2), np.log(30.0)))),
    }
    names = {p.name for p in reward.params}
    vals = {k: v for k, v in vals.items() if k in names}
    return reward.raw_from_values(vals)


def _fit_intent(
    episodes: Sequence[Episode], cfg: GBIRLConfig, delay_s: float = 0.0
) -> dict[str, float]:
    """IDM parameters of the intended acceleration: the calibrated baseline's own search,
    with the driver's reaction time ``delay_s`` and a prior towards the textbook parameters
    (``intent_prior_strength``), neither of which the baseline has."""
    from .baselines.idm import fit_idm  # the baselines import this module's FitResult

    res = fit_idm(
        episodes,
        IDMConfig(
            seed=cfg.seed,
            max_accel=cfg.max_accel,
            max_decel=cfg.max_decel,
            reaction_delay_s=delay_s,
            prior_strength=cfg.intent_prior_strength,
        ),
    )
    par = {k: float(v["value"]) for k, v in res.controller.parameters.items()}
    return {**par, "max_decel": float(cfg.max_decel)}


def fit_gbirl(
    episodes: Sequence[Episode],
    cfg: GBIRLConfig | None = None,
    *,
    progress: ProgressFn | None = None,
    reward: Reward | None = None,
) -> FitResult:
    """Fit a personal car-following controller by GBIRL on the given (calibration) episodes."""
    cfg = cfg or GBIRLConfig()
    # The tensors are small (thousands x dozens): intra-op threading only adds overhead, and
    # workers run one fit per core anyway.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if cfg.shrinkage == "none" or cfg.intent != "idm" or reward is not None:
            return _fit_gbirl(episodes, cfg, progress, reward)
        return _fit_shrunk(episodes, cfg, progress)
    finally:
        torch.set_num_threads(threads)


def _scaled(progress: ProgressFn | None, lo: float, hi: float) -> ProgressFn | None:
    if progress is None:
        return None

    def report(ev: ProgressEvent) -> None:
        if ev.phase == "done":
            return  # only the last fit ends the job's progress
        progress(
            ProgressEvent(ev.phase, lo + (hi - lo) * ev.fraction, ev.iteration, ev.loss, ev.message)
        )

    return report


def _fit_shrunk(
    episodes: Sequence[Episode], cfg: GBIRLConfig, progress: ProgressFn | None
) -> FitResult:
    """GBIRL, shrunk towards its IDM intent by as much as held-out data ask for.

    What the IRL adds to the intent lowers the calibration score but, on real drivers, often
    does not carry over to later data (docs/irl.md). So the reaction time and the policy
    weight w of u = w*u_GBIRL + (1-w)*u_intent are chosen the way the evaluation will judge
    them: fit on the first part of each episode, drive the rest from its observed state, keep
    the best (:class:`HoldoutSelection`).
    """
    if progress is not None:  # the selection starts with the IDM searches per delay
        progress(ProgressEvent("intent", 0.0, 0, None, "choosing the reaction time"))
    selection = HoldoutSelection.of(episodes, cfg)
    if selection is None:
        res = _fit_gbirl(episodes, cfg, progress, None)
        res.metrics.update({"policy_weight": 1.0, "reaction_delay_s": 0.0})
        return res
    delay_s = selection.delay_for(cfg.selection_margin)
    held = selection.weight_scores(delay_s, _scaled(progress, 0.05, 0.4))
    best = prefer_simplest(held, cfg.selection_margin)  # w = 0 is the first: the intent
    full = _fit_gbirl(episodes, cfg, _scaled(progress, 0.4, 1.0), None, delay_s=delay_s)
    weights = selection.weights
    w = float(weights[best])
    ctrl = blended(full.controller, w)
    score = float(
        policy_score(
            _blend_policy(full.controller, weights[best : best + 1]),
            1,
            episodes,
            cfg,
            delay=delay_steps(delay_s, selection.dt),
        )[0]
    )
    full.metrics.update(
        {
            "reaction_delay_s": delay_s,
            "policy_weight": w,
            "holdout_spacing_rmspe": float(held[best]),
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
    return FitResult(controller=ctrl, metrics=full.metrics, history=full.history)


class HoldoutSelection:
    """The held-out scores GBIRL's two choices are made from, for any selection margin.

    Each calibration episode is split in time (``holdout_fraction`` held out). The reaction
    time is chosen first, from IDM intents calibrated with each candidate delay on the first
    parts; the policy weight then from one GBIRL fit on the first parts with that delay. The
    GBIRL fits are cached per delay, so several margins can be compared (``persona bench
    margin``) at the cost of one fit per distinct delay they choose.
    """

    def __init__(
        self, firsts: Sequence[Episode], rests: Sequence[Episode], cfg: GBIRLConfig
    ) -> None:
        self.firsts, self.rests, self.cfg = list(firsts), list(rests), cfg
        self.dt = float(firsts[0].dt)
        self.weights = np.sort(np.asarray(cfg.shrinkage_weights, float))  # the intent first
        self.delay_table, self._intents = _delay_table(self.firsts, self.rests, cfg)
        self._held: dict[float, np.ndarray] = {}

    @classmethod
    def of(cls, episodes: Sequence[Episode], cfg: GBIRLConfig) -> HoldoutSelection | None:
        """The selection on ``episodes`` split in time, or None when they are too short."""
        pairs = [ep.split(1 - cfg.holdout_fraction) for ep in episodes]
        pairs = [(a, b) for a, b in pairs if len(a) > 30 and len(b) > 10]
        if not pairs:
            return None
        return cls([a for a, _ in pairs], [b for _, b in pairs], cfg)

    def delay_for(self, margin: float) -> float:
        """The reaction time [s]: a delay is kept only if it beats none by ``margin``, so a
        driver whose data do not clearly show one keeps the classic, memoryless intent."""
        scores = [r["holdout_spacing_rmspe"] for r in self.delay_table]
        return self.delay_table[prefer_simplest(scores, margin)]["reaction_delay_s"]

    def weight_scores(self, delay_s: float, progress: ProgressFn | None = None) -> np.ndarray:
        """Held-out spacing RMSPE of each policy weight, for GBIRL fitted with ``delay_s``."""
        if delay_s not in self._held:
            inner = _fit_gbirl(
                self.firsts,
                self.cfg,
                progress,
                None,
                delay_s=delay_s,
                intent=self._intents[delay_s],
            )
            self._held[delay_s] = policy_score(
                _blend_policy(inner.controller, self.weights),
                len(self.weights),
                self.rests,
                self.cfg,
                tail_fraction=0.0,
                selection_restarts=0,
                delay=delay_steps(delay_s, self.dt),
            )
        return self._held[delay_s]

    def choose(self, margin: float) -> tuple[float, float]:
        """(reaction time [s], policy weight) chosen with ``margin``."""
        delay_s = self.delay_for(margin)
        return delay_s, float(self.weights[prefer_simplest(self.weight_scores(delay_s), margin)])


def prefer_simplest(scores: Sequence[float] | np.ndarray, margin: float) -> int:
    """Index of the lowest held-out score, or 0 (the simplest candidate) unless the lowest
    beats it by ``margin`` relative. Held-out parts are a fifth of an episode, so small gains
    there are noisy; ``persona bench margin`` chooses the margin on calibration data."""
    scores = np.asarray(scores, float)
    best = int(np.argmin(scores))  # the first among ties: the simpler one
    return best if scores[best] < scores[0] * (1.0 - margin) else 0


def _delay_table(
    firsts: Sequence[Episode], rests: Sequence[Episode], cfg: GBIRLConfig
) -> tuple[list[dict[str, float]], dict[float, dict[str, float]]]:
    """For each candidate reaction time (no delay first): the IDM intent calibrated with it
    on the first parts, and its held-out spacing RMSPE on the rests."""
    from .baselines.idm import NAMES, idm_spacing_errors

    dt = float(firsts[0].dt)
    # whole steps of the data, in seconds rounded so that JSON shows 0.6, not 0.5999999999999659
    candidates = sorted({round(delay_steps(d, dt) * dt, 6) for d in cfg.reaction_delays_s} | {0.0})
    table, intents = [], {}
    for d in candidates:
        intents[d] = _fit_intent(firsts, cfg, d)
        p = np.array([[intents[d][k] for k in NAMES]])
        err = idm_spacing_errors(p, rests, cfg.max_accel, cfg.max_decel, delay_s=d)[0]
        table.append({"reaction_delay_s": d, "holdout_spacing_rmspe": float(err)})
    return table, intents


def fit_with_delay(episodes: Sequence[Episode], cfg: GBIRLConfig, delay_s: float) -> Controller:
    """The unblended controller GBIRL fits on all of ``episodes`` for the reaction time
    ``delay_s``; :func:`blended` with the chosen policy weight, it is what a fit ships."""
    return _fit_gbirl(episodes, cfg, None, None, delay_s=delay_s).controller


def _fit_gbirl(
    episodes: Sequence[Episode],
    cfg: GBIRLConfig,
    progress: ProgressFn | None,
    reward: Reward | None,
    *,
    delay_s: float = 0.0,
    intent: dict[str, float] | None = None,
) -> FitResult:
    """One GBIRL fit; ``delay_s`` is the driver's reaction time (the policy acts on what was
    perceived that long ago), ``intent`` IDM parameters already fitted with it."""
    t_start = time.perf_counter()
    notify = _Throttle(progress)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    dt = float(episodes[0].dt)
    plan_dt = cfg.plan_dt or dt
    X, U = expert_arrays(episodes)
    vmax = float(max(X[:, 1].max(), X[:, 2].max(), 1.0))
    # The intent belongs to the built-in tracking reward; a caller's own reward keeps its form.
    if intent is None and cfg.intent == "idm" and reward is None:
        notify(ProgressEvent("intent", 0.0, 0, None, "calibrating the IDM intent"), force=True)
        intent = _fit_intent(episodes, cfg, delay_s)
    delay = delay_steps(delay_s, dt)
    delay_s = round(delay * dt, 6)  # whole steps; rounded so JSON shows 0.6, not 0.59999...
    gamma = cfg.gamma if cfg.gamma is not None else (0.8 if intent is not None else 0.95)
    reward = reward or CarTrackingReward(
        gap_form=cfg.gap_form,
        v_free_default=1.3 * vmax,
        free_speed=cfg.free_speed_term,
        intent=intent,
    )

    feat_names: tuple[str, ...]
    if intent is not None:
        feat_names, transform = CAR_FEATURES_INTENT, "car_idm_intent"
    elif cfg.state_features == "raw":
        feat_names, transform = CAR_STATES, "identity"
    else:
        feat_names, transform = CAR_FEATURES_INV, "car_inv_gap"
    spec = BasisSpec(
        n_x=len(feat_names),
        n_u=1,
        state_degree=cfg.state_degree,
        u_linear_degree=cfg.u_linear_degree,
        u_quadratic_degree=cfg.u_quadratic_degree,
        state_names=feat_names,
        control_names=("accel",),
    )
    tables = spec.tables()
    std = Standardizer.fit(X, np.array([1.0]), transform, intent)
    xp, up = sample_patterns(
        X,
        U,
        cfg.n_patterns,
        rng,
        noise=cfg.pattern_noise,
        uniform_fraction=cfg.pattern_uniform_fraction,
        max_accel=cfg.max_accel,
        max_decel=cfg.max_decel,
    )
    transitions = None
    if cfg.dynamics == "learned":
        ex = [ep for ep in episodes]
        xs = np.concatenate(
            [np.stack([e.gap, e.speed, e.leader_speed, e.prev_accel()], 1)[:-1] for e in ex]
        )
        us = np.concatenate([e.kinematic_accel()[:-1, None] for e in ex])
        xn = np.concatenate(
            [np.stack([e.gap, e.speed, e.leader_speed, e.prev_accel()], 1)[1:] for e in ex]
        )
        transitions = (xs, us, xn)
    dyn = make_car_dynamics(
        cfg.dynamics,
        plan_dt,
        max_accel=cfg.max_accel,
        max_decel=cfg.max_decel,
        transitions=transitions,
        seed=cfg.seed,
    )
    xn = np.asarray(dyn.step(xp, up))
    box = comfort_box(U[:, 0], cfg)
    safety = (
        {
            "min_gap": float(np.clip(0.5 * X[:, 0].min(), 0.3, 2.0)),
            "urgent_decel": cfg.safety_urgent_decel,
        }
        if cfg.safety_filter
        else None
    )
    vi = ValueIteration(
        tables,
        std,
        xp,
        up,
        xn,
        u_lo=np.array([box[0]]),
        u_hi=np.array([box[1]]),
        gamma=gamma,
        ridge=cfg.ridge,
    )
    xp_t = torch.as_tensor(xp, dtype=DTYPE)
    up_t = torch.as_tensor(up, dtype=DTYPE)

    def cost(raw: torch.Tensor) -> torch.Tensor:
        # Normalised so Q-values stay O(1..100) whatever the driver's speed range.
        return reward.cost(xp_t, up_t, raw)

    L = max(int(round(cfg.window_s / dt)), 5)
    win_np = make_windows(
        episodes, L, max(int(round(cfg.window_stride_s / dt)), 1), cfg.max_windows
    )
    win = {k: torch.as_tensor(v, dtype=DTYPE) for k, v in win_np.items()}
    obs_sq = float((win_np["obs"] ** 2).sum())
    Xe, Ue = delayed_pairs(episodes, delay)
    xe_t = torch.as_tensor(Xe, dtype=DTYPE)
    ue_t = torch.as_tensor(Ue[:, 0], dtype=DTYPE)
    u_var = float(U.var()) + 1e-3
    v_lo = np.array([box[0]]) / std.u_scale
    v_hi = np.array([box[1]]) / std.u_scale

    prior_idx = [i for i, p in enumerate(reward.params) if p.name in PRIOR]

    def prior(raw: torch.Tensor) -> torch.Tensor:
        vals = reward.values(raw)
        out = torch.zeros((), dtype=DTYPE)
        for i in prior_idx:
            mu, sd = PRIOR[reward.params[i].name]
            out = out + ((vals[i] - mu) / sd) ** 2
        return out

    def prior_np(raw: torch.Tensor) -> float:
        return cfg.prior_weight * float(prior(raw.detach()))

    def loss_fn(W: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        # squared-RMSPE scale of the loss is ~0.01, hence the prior's smaller weight here
        total = 0.1 * cfg.prior_weight * prior(raw)
        if cfg.loss in ("closed_loop", "both"):
            sim = torch_rollout(tables, std, W, win, dt, box[1], -box[0], safety, delay)
            total = total + ((sim - win["obs"]) ** 2).sum() / obs_sq
        if cfg.loss in ("policy", "both"):
            u = std.u(argmin_u(tables, W, std.z(xe_t), v_lo, v_hi))[:, 0]
            e = u - ue_t
            pe = (e**2).mean() / u_var if cfg.policy_loss == "mse" else e.abs().mean() / u_var**0.5
            total = total + (cfg.policy_weight if cfg.loss == "both" else 1.0) * pe
        return total

    # ---- screening of random restarts (one full inner solve each)
    cands: list[tuple[torch.Tensor, torch.Tensor]] = []
    history: dict[str, list[Any]] = {"loss": [], "theta": [], "W": [], "screen": []}
    for i in range(cfg.restarts):
        if i == 0:
            raw0 = reward.raw_from_values()
        elif i == 1 and intent is not None:
            names = {p.name for p in reward.params}
            raw0 = reward.raw_from_values({k: v for k, v in PURE_INTENT.items() if k in names})
        else:
            raw0 = _draw_raw(reward, rng, vmax)
        res = vi.solve(
            cost(raw0), iterations=cfg.inner_iterations, tol=cfg.inner_tol, relative_tol=True
        )
        cands.append((raw0, res.W))
        notify(ProgressEvent("screen", 0.3 * (i + 1) / cfg.restarts, i, None, "screening thetas"))
    Ws = np.stack([w.numpy() for _, w in cands])
    scores = calibration_score(tables, std, Ws, episodes, cfg, box, safety, delay)
    scores = scores + np.array([prior_np(r) for r, _ in cands])
    history["screen"] = [float(s) for s in scores]
    order = np.argsort(scores)[: cfg.refine]

    # ---- gradient refinement (Adam by default) through the inner fixed point
    best = (float(scores[order[0]]), cands[order[0]][0], cands[order[0]][1])
    total_steps = max(cfg.refine * cfg.outer_steps, 1)
    step_no = 0
    for ci in order:
        raw = cands[ci][0].clone().requires_grad_(True)
        W = cands[ci][1]
        opt = OPTIMIZERS[cfg.optimizer]([raw], cfg.lr)
        iterates = [(raw.detach().clone(), W.clone())]
        for _ in range(cfg.outer_steps):
            loss, g = implicit_grad(vi, cost, raw.detach(), W, loss_fn)
            if not np.isfinite(loss) or not torch.isfinite(g).all():
                break
            history["loss"].append(loss)
            history["theta"].append({k: v["value"] for k, v in reward.named(raw).items()})
            history["W"].append(W.numpy().tolist())
            opt.zero_grad()
            raw.grad = g
            opt.step()
            with torch.no_grad():
                raw.clamp_(-12.0, 12.0)
            res = vi.solve(
                cost(raw.detach()),
                W,
                iterations=cfg.warm_iterations,
                tol=cfg.inner_tol,
                relative_tol=True,
            )
            if not torch.isfinite(res.W).all():
                break
            W = res.W
            iterates.append((raw.detach().clone(), W.clone()))
            step_no += 1
            notify(
                ProgressEvent(
                    "refine", 0.3 + 0.7 * step_no / total_steps, step_no, loss, "Adam on theta"
                )
            )
        sc = calibration_score(
            tables,
            std,
            np.stack([w.numpy() for _, w in iterates]),
            episodes,
            cfg,
            box,
            safety,
            delay,
        ) + np.array([prior_np(r) for r, _ in iterates])
        j = int(np.argmin(sc))
        if sc[j] < best[0]:
            best = (float(sc[j]), iterates[j][0], iterates[j][1])

    score, raw_best, W_best = best
    # Final converged inner solve for the chosen theta, so the artifact is a true fixed point.
    final = vi.solve(
        cost(raw_best),
        W_best,
        iterations=cfg.inner_iterations,
        tol=cfg.inner_tol,
        relative_tol=True,
    )
    W_fin = final.W if torch.isfinite(final.W).all() else W_best
    sc_fin = float(
        calibration_score(tables, std, W_fin.numpy()[None], episodes, cfg, box, safety, delay)[0]
    )
    sc_fin += prior_np(raw_best)
    if sc_fin > score:
        W_fin = W_best
        sc_fin = score
    named = reward.named(raw_best)
    if delay:
        named["reaction_delay"] = {"value": delay_s, "unit": "s", "fixed": True}
    free = {
        "s0": named.get("s0", {}).get("value", 2.0),
        "T": named.get("T", {}).get("value", 1.5),
        "v_free": named.get("v_free", {}).get("value", 1.3 * vmax),
    }
    ctrl = Controller(
        algorithm="gbirl",
        kind="qpolicy",
        parameters=named,
        arrays={"W": W_fin.numpy().copy()},
        meta={
            "basis": spec.to_dict(),
            "standardization": std.to_dict(),
            "dynamics": dyn.to_dict(),
            "reward": {
                "kind": "car_tracking",
                "gap_form": getattr(reward, "gap_form", ""),
                "intent": intent,
            },
            "gamma": gamma,
            "plan_dt": plan_dt,
            "free_road": free,
            "policy_box": {"min_accel": box[0], "max_accel": box[1]},
            "safety": safety,
            "config": cfg.model_dump(),
            **({"reaction_delay_s": delay_s} if delay else {}),
        },
        limits={"max_accel": cfg.max_accel, "max_decel": cfg.max_decel},
    )
    notify(ProgressEvent("done", 1.0, step_no, sc_fin, "finished"), force=True)
    metrics = {
        "calibration_spacing_rmspe": sc_fin,
        "inner_iterations": float(final.iterations),
        "inner_converged": float(final.converged),
        "lsq_condition_number": float(vi.condition_number),
        "seconds": time.perf_counter() - t_start,
    }
    return FitResult(controller=ctrl, metrics=metrics, history=history)


def spacing_of(controller: Controller, ep: Episode) -> float:
    from .episode import closed_loop

    sim = closed_loop(controller, ep.leader_speed, v0=ep.speed[0], s0=ep.gap[0], dt=ep.dt)
    return spacing_rmspe(sim["gap"], ep.gap)
