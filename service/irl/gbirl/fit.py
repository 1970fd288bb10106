"""One GBIRL fit: prepare the problem, screen random reward parameters, refine the best by
Adam through the inner fixed point, and finalise the winner as a converged controller."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from ..artifact import Controller
from ..config import GBIRLConfig
from ..episode import Episode
from ..rewards import Reward
from ..types import FitResult, ProgressEvent, ProgressFn, Throttle, scaled
from .adam import Adam
from .data import PURE_INTENT, draw_raw
from .problem import Problem, prepare
from .rollout import implicit_grad

# Value iterations after a warm start from the previous outer step's W.
WARM_ITERATIONS = 60
Candidate = tuple[torch.Tensor, torch.Tensor]  # (raw reward parameters, W)


def fit_once(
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
    # An intent calibrated here takes about the first third of the fit's time.
    share = 0.3 if intent is None and cfg.reward.intent == "idm" and reward is None else 0.0
    notify = Throttle(scaled(progress, share, 1.0, last=True))
    problem = prepare(episodes, cfg, notify, reward, delay_s, intent, scaled(progress, 0.0, share))
    history: dict[str, list[Any]] = {"loss": [], "theta": [], "W": [], "screen": []}
    candidates, scores = screen(problem, notify)
    history["screen"] = [float(s) for s in scores]
    best, steps = refine(problem, candidates, scores, notify, history)
    return finalise(problem, best, steps, notify, history, t_start)


def screen(problem: Problem, notify: Throttle) -> tuple[list[Candidate], np.ndarray]:
    """One full inner solve per initial theta: the reward's defaults, the intent alone (with
    an intent), then random draws; each scored on the calibration data."""
    cfg, reward = problem.cfg, problem.reward
    candidates: list[Candidate] = []
    for i in range(cfg.outer.restarts):
        if i == 0:
            raw0 = reward.raw_from_values()
        elif i == 1 and problem.intent is not None:
            names = {p.name for p in reward.params}
            raw0 = reward.raw_from_values({k: v for k, v in PURE_INTENT.items() if k in names})
        else:
            raw0 = draw_raw(reward, problem.rng, problem.vmax)
        res = problem.vi.solve(
            problem.cost(raw0),
            iterations=cfg.inner.inner_iterations,
            tol=cfg.inner.inner_tol,
            relative_tol=True,
        )
        candidates.append((raw0, res.W))
        fraction = 0.3 * (i + 1) / cfg.outer.restarts
        notify(ProgressEvent("screen", fraction, i, None, "screening thetas"))
    return candidates, problem.score(candidates)


def refine(
    problem: Problem,
    candidates: list[Candidate],
    scores: np.ndarray,
    notify: Throttle,
    history: dict[str, list[Any]],
) -> tuple[tuple[float, torch.Tensor, torch.Tensor], int]:
    """Adam from the ``refine`` best screened candidates; every iterate is scored and the
    best (score, raw, W) over all of them and the screening is kept."""
    cfg = problem.cfg
    order = np.argsort(scores)[: cfg.outer.refine]
    best = (float(scores[order[0]]), candidates[order[0]][0], candidates[order[0]][1])
    total_steps = max(cfg.outer.refine * cfg.outer.outer_steps, 1)
    step_no = 0

    def on_step(loss: float) -> None:
        nonlocal step_no
        step_no += 1
        fraction = 0.3 + 0.7 * step_no / total_steps
        notify(ProgressEvent("refine", fraction, step_no, loss, "Adam on theta"))

    # The Adam paths do not depend on the scores: every iterate of every path is scored in
    # one call (one closed loop), then compared path by path as if scored after each.
    paths = _descend_together(problem, [candidates[ci] for ci in order], history, on_step)
    scores_all = problem.score([it for path in paths for it in path])
    first = 0
    for iterates in paths:
        sc = scores_all[first : first + len(iterates)]
        first += len(iterates)
        j = int(np.argmin(sc))
        if sc[j] < best[0]:
            best = (float(sc[j]), iterates[j][0], iterates[j][1])
    return best, step_no


def _descend_together(
    problem: Problem,
    starts: list[Candidate],
    history: dict[str, list[Any]],
    on_step: Callable[[float], None],
) -> list[list[Candidate]]:
    """:class:`_Descent` from each start, the paths stepping together so that each step's
    closed-loop losses of all paths are one loop (:meth:`RolloutSpacing.precompute`); each
    path's numbers are those of its own descent. The history lists the paths one after the
    other, as descending them one by one would."""
    paths = [_Descent(problem, start) for start in starts]
    for _ in range(problem.cfg.outer.outer_steps):
        active = [path for path in paths if not path.stopped]
        if not active:
            break
        if problem.spacing is not None and len(active) > 1:
            problem.spacing.precompute([path.W.numpy() for path in active])
        for path in active:
            path.step(problem, on_step)
    if problem.spacing is not None:
        problem.spacing.precompute([])  # nothing kept beyond the paths
    for key in ("loss", "theta", "W"):
        for path in paths:
            history[key].extend(path.log[key])
    return [path.iterates for path in paths]


class _Descent:
    """Adam steps on theta from a start, each followed by a warm-started inner solve; stops
    at a non-finite loss, gradient or W. ``iterates``: the start and every iterate."""

    def __init__(self, problem: Problem, start: Candidate) -> None:
        self.raw = start[0].clone()
        self.W = start[1]
        self.opt = Adam(self.raw, lr=problem.cfg.outer.lr)
        self.iterates = [(self.raw.detach().clone(), self.W.clone())]
        self.log: dict[str, list[Any]] = {"loss": [], "theta": [], "W": []}
        self.stopped = False

    def step(self, problem: Problem, on_step: Callable[[float], None]) -> None:
        cfg, vi, raw = problem.cfg, problem.vi, self.raw
        loss, g = implicit_grad(vi, problem.cost, raw.detach(), self.W, problem.loss)
        if not np.isfinite(loss) or not torch.isfinite(g).all():
            self.stopped = True
            return
        self.log["loss"].append(loss)
        self.log["theta"].append({k: v["value"] for k, v in problem.reward.named(raw).items()})
        self.log["W"].append(self.W.numpy().tolist())
        self.opt.step(g)
        with torch.no_grad():
            raw.clamp_(-12.0, 12.0)
        res = vi.solve(
            problem.cost(raw.detach()),
            self.W,
            iterations=WARM_ITERATIONS,
            tol=cfg.inner.inner_tol,
            relative_tol=True,
        )
        if not torch.isfinite(res.W).all():
            self.stopped = True
            return
        self.W = res.W
        self.iterates.append((raw.detach().clone(), self.W.clone()))
        on_step(loss)


def finalise(
    problem: Problem,
    best: tuple[float, torch.Tensor, torch.Tensor],
    steps: int,
    notify: Throttle,
    history: dict[str, list[Any]],
    t_start: float,
) -> FitResult:
    """A converged inner solve for the chosen theta, so the artifact is a true fixed point
    (kept only if it scores no worse than the iterate it started from), as a controller."""
    cfg = problem.cfg
    score, raw_best, W_best = best
    final = problem.vi.solve(
        problem.cost(raw_best),
        W_best,
        iterations=cfg.inner.inner_iterations,
        tol=cfg.inner.inner_tol,
        relative_tol=True,
    )
    W_fin = final.W if torch.isfinite(final.W).all() else W_best
    sc_fin = float(problem.score([(raw_best, W_fin)])[0])
    if sc_fin > score:
        W_fin = W_best
        sc_fin = score
    ctrl = _controller(problem, raw_best, W_fin)
    notify(ProgressEvent("done", 1.0, steps, sc_fin, "finished"), force=True)
    metrics = {
        "calibration_spacing_rmspe": sc_fin,
        "inner_iterations": float(final.iterations),
        "inner_converged": float(final.converged),
        "lsq_condition_number": float(problem.vi.condition_number),
        "seconds": time.perf_counter() - t_start,
    }
    return FitResult(controller=ctrl, metrics=metrics, history=history)


def _controller(problem: Problem, raw: torch.Tensor, W: torch.Tensor) -> Controller:
    """The artifact: W with everything needed to evaluate its policy with numpy alone."""
    cfg, reward = problem.cfg, problem.reward
    named = reward.named(raw)
    if problem.delay:
        named["reaction_delay"] = {"value": problem.delay_s, "unit": "s", "fixed": True}
    free = {
        "s0": named.get("s0", {}).get("value", 2.0),
        "T": named.get("T", {}).get("value", 1.5),
        "v_free": named.get("v_free", {}).get("value", 1.3 * problem.vmax),
    }
    return Controller(
        algorithm="gbirl",
        kind="qpolicy",
        parameters=named,
        arrays={"W": W.numpy().copy()},
        meta={
            "basis": problem.spec.to_dict(),
            "standardization": problem.std.to_dict(),
            "dynamics": problem.dynamics.to_dict(),
            "reward": {
                "kind": "car_tracking",
                "gap_form": getattr(reward, "gap_form", ""),
                "intent": problem.intent,
            },
            "gamma": problem.gamma,
            "plan_dt": problem.dt,
            "free_road": free,
            "policy_box": {"min_accel": -cfg.max_decel, "max_accel": cfg.max_accel},
            "safety": problem.safety,
            "config": cfg.model_dump(),
            **({"reaction_delay_s": problem.delay_s} if problem.delay else {}),
        },
        limits={"max_accel": cfg.max_accel, "max_decel": cfg.max_decel},
    )
