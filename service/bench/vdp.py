"""Van der Pol benchmark: thesis Table 4 ADHDP setup, then GBIRL from the expert's demonstration.

    persona bench vdp --json [--plots DIR]

RL: value iteration with 1000 random patterns in [-2, 2]^2 x [-10, 10], 17 monomials, 200
iterations, threshold 1e-4 (on ||dW|| / ||W||, because W scales with Q), Q = diag(5000, 2500),
R = 100, Euler dt 0.01; regulated trajectory from (1, 1) for 10 s.
IRL: theta = (q1, q2) with R fixed (the scale), started at q_init, Adam on the policy MSE at the
expert's states, gradient through the inner fixed point; scored by state and control RMSE of the
learned controller against the expert from (1, 1) and four other initial conditions, two of them
outside the training domain. The IRL inner loop draws its own patterns (another seed).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from service.bench.progress import BenchProgress
from service.irl.adhdp import DTYPE, ValueIteration
from service.irl.basis import BasisSpec, Standardizer, argmin_u
from service.irl.config import VDPConfig
from service.irl.dynamics import VanDerPol
from service.irl.gbirl import implicit_grad
from service.irl.rewards import RegulationCost

SPEC = BasisSpec(
    n_x=2,
    n_u=1,
    state_degree=4,
    u_linear_degree=1,
    u_linear_min_degree=1,
    state_names=("x1", "x2"),
    control_names=("u",),
)
INITIAL = [(1.0, 1.0), (-1.5, 0.5), (0.5, -1.8), (2.5, -1.0), (-2.5, 2.5)]
U_MAX = 10.0


def _problem(cfg: VDPConfig, seed: int) -> tuple[ValueIteration, torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, size=(cfg.n_patterns, 2))
    u = rng.uniform(-U_MAX, U_MAX, size=(cfg.n_patterns, 1))
    xn = VanDerPol(mu=cfg.mu, dt=cfg.dt).step(x, u)
    vi = ValueIteration(
        SPEC.tables(),
        Standardizer.identity(2, 1),
        x,
        u,
        xn,
        u_lo=np.array([-U_MAX]),
        u_hi=np.array([U_MAX]),
        gamma=cfg.gamma,
        ridge=0.0,
    )
    return vi, torch.as_tensor(x, dtype=DTYPE), torch.as_tensor(u, dtype=DTYPE)


def policy(W: np.ndarray, x: np.ndarray) -> np.ndarray:
    tab = SPEC.tables()
    return argmin_u(tab, W, np.atleast_2d(x), np.array([-U_MAX]), np.array([U_MAX]))[:, 0]


def rollout(
    W: np.ndarray, x0: tuple[float, float], cfg: VDPConfig
) -> tuple[np.ndarray, np.ndarray]:
    dyn = VanDerPol(mu=cfg.mu, dt=cfg.dt)
    n = int(round(cfg.horizon_s / cfg.dt))
    xs = np.empty((n + 1, 2))
    us = np.empty(n)
    xs[0] = x0
    for k in range(n):
        us[k] = policy(W, xs[k])[0]
        xs[k + 1] = dyn.step(xs[k][None], us[k : k + 1][None])[0]
    return xs, us


def run(**options: Any) -> dict[str, Any]:
    plots = options.pop("plots", None)
    report = BenchProgress("stage", 3) if options.pop("progress", False) else None
    cfg = VDPConfig(**options)
    t0 = time.perf_counter()
    # ---------------- RL (the expert)
    vi, xp, up = _problem(cfg, cfg.seed)
    expert_cost = RegulationCost(2, r=cfg.r)
    raw_true = expert_cost.raw_from_values({"q1": cfg.q[0], "q2": cfg.q[1]})
    rl = vi.solve(
        expert_cost.cost(xp, up, raw_true),
        iterations=cfg.iterations,
        tol=cfg.tol,
        keep_history=True,
        relative_tol=True,
    )
    W_exp = rl.W.numpy()
    xs_e, us_e = rollout(W_exp, INITIAL[0], cfg)
    t_rl = time.perf_counter() - t0
    if report is not None:
        report.step("the expert's Q-function (RL)")
    W_irl, loss_hist, theta_hist = _learn_cost(cfg, xs_e, us_e)
    if report is not None:
        report.step("the cost learned back (IRL)")
    cases = _cases(W_exp, W_irl, cfg)
    if report is not None:
        report.step("both regulated from every start")
    out = {
        "config": cfg.model_dump(),
        "basis_functions": SPEC.size,
        "rl": {
            "iterations": rl.iterations,
            "converged": rl.converged,
            "final_state_norm": float(np.linalg.norm(xs_e[-1])),
            "max_abs_u": float(np.abs(us_e).max()),
            "seconds": t_rl,
        },
        "irl": {
            "theta_init": {"q1": cfg.q_init[0], "q2": cfg.q_init[1], "r": cfg.r},
            "theta_learned": {"q1": theta_hist[-1][0], "q2": theta_hist[-1][1], "r": cfg.r},
            "theta_expert": {"q1": cfg.q[0], "q2": cfg.q[1], "r": cfg.r},
            "final_policy_loss": loss_hist[-1] if loss_hist else None,
            "state_rmse": max(float(c["state_rmse"]) for c in cases),
            "control_rmse": max(float(c["control_rmse"]) for c in cases),
            "cases": cases,
        },
        "seconds": time.perf_counter() - t0,
        "targets": {"final_state_norm": 1e-2, "state_rmse": 1e-2, "control_rmse": 0.1},
    }
    if plots:
        out["plots"] = _plots(plots, cfg, rl.history, xs_e, us_e, W_irl, loss_hist, theta_hist)
    return out


def _learn_cost(
    cfg: VDPConfig, xs_e: np.ndarray, us_e: np.ndarray
) -> tuple[np.ndarray, list[float], list[list[float]]]:
    """IRL from the expert's demonstration starting at (1, 1): the learned policy's weights,
    the policy loss and the cost parameters of every outer step."""
    vi2, xp2, up2 = _problem(cfg, cfg.seed + 1)
    irl_cost = RegulationCost(2, r=cfg.r)
    xd = torch.as_tensor(xs_e[:-1], dtype=DTYPE)
    ud = torch.as_tensor(us_e, dtype=DTYPE)
    tab = SPEC.tables()
    var_u = float(ud.var()) + 1e-9

    def cost(raw: torch.Tensor) -> torch.Tensor:
        return irl_cost.cost(xp2, up2, raw)

    def loss_fn(W: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        u = argmin_u(tab, W, xd, np.array([-U_MAX]), np.array([U_MAX]))[:, 0]
        return ((u - ud) ** 2).mean() / var_u

    raw = irl_cost.raw_from_values({"q1": cfg.q_init[0], "q2": cfg.q_init[1]}).requires_grad_(True)
    opt = torch.optim.Adam([raw], lr=cfg.irl_lr)
    W = vi2.solve(cost(raw.detach()), iterations=cfg.iterations, tol=cfg.tol, relative_tol=True).W
    loss_hist, theta_hist = [], []
    for _ in range(cfg.irl_steps):
        loss, g = implicit_grad(vi2, cost, raw.detach(), W, loss_fn)
        loss_hist.append(loss)
        theta_hist.append([float(v) for v in irl_cost.values(raw.detach())])
        opt.zero_grad()
        raw.grad = g
        opt.step()
        W = vi2.solve(
            cost(raw.detach()), W, iterations=cfg.iterations, tol=cfg.tol, relative_tol=True
        ).W
    W = vi2.solve(
        cost(raw.detach()), W, iterations=10 * cfg.iterations, tol=1e-10, relative_tol=True
    ).W
    W_irl = W.numpy()
    theta_hist.append([float(v) for v in irl_cost.values(raw.detach())])
    return W_irl, loss_hist, theta_hist


def _cases(W_exp: np.ndarray, W_irl: np.ndarray, cfg: VDPConfig) -> list[dict[str, Any]]:
    """Expert and learned policy from every initial state, compared."""
    cases = []
    for x0 in INITIAL:
        xe, ue = rollout(W_exp, x0, cfg)
        xl, ul = rollout(W_irl, x0, cfg)
        inside = bool(max(abs(x0[0]), abs(x0[1])) <= 2)
        cases.append(
            {
                "x0": list(x0),
                "inside_training_domain": inside,
                "state_rmse": float(np.sqrt(((xe - xl) ** 2).mean())),
                "control_rmse": float(np.sqrt(((ue - ul) ** 2).mean())),
                "expert_final_state_norm": float(np.linalg.norm(xe[-1])),
            }
        )
    return cases


def _plots(
    directory: str,
    cfg: VDPConfig,
    w_hist: list[np.ndarray],
    xs: np.ndarray,
    us: np.ndarray,
    W_irl: np.ndarray,
    loss_hist: list[float],
    theta_hist: list[list[float]],
) -> list[str]:
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(directory, exist_ok=True)
    t = np.arange(len(xs)) * cfg.dt
    xl, ul = rollout(W_irl, INITIAL[0], cfg)
    files = []

    def save(fig: Any, name: str) -> None:
        path = os.path.join(directory, name)
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)
        files.append(name)

    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(xs[:, 0], xs[:, 1])
    ax.set(xlabel="x1 [m]", ylabel="x2 [m/s]", title="Regulated phase portrait from (1, 1)")
    save(fig, "vdp_phase.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, xs[:, 0], label="x1")
    ax.plot(t, xs[:, 1], label="x2")
    ax.set(xlabel="t [s]", title="Regulated states")
    ax.legend()
    save(fig, "vdp_states.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t[:-1], us)
    ax.set(xlabel="t [s]", ylabel="u", title="Control")
    save(fig, "vdp_control.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.array(w_hist))
    ax.set(xlabel="value iteration j", ylabel="W", title="Weight convergence")
    save(fig, "vdp_weights.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, xs[:, 0], "k", label="expert x1")
    ax.plot(t, xs[:, 1], "k--", label="expert x2")
    ax.plot(t, xl[:, 0], "r:", label="IRL x1")
    ax.plot(t, xl[:, 1], "b:", label="IRL x2")
    ax.set(xlabel="t [s]", title="State replication")
    ax.legend()
    save(fig, "vdp_state_replication.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t[:-1], us, "k", label="expert")
    ax.plot(t[:-1], ul, "r:", label="IRL")
    ax.set(xlabel="t [s]", ylabel="u", title="Control replication")
    ax.legend()
    save(fig, "vdp_control_replication.png")
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    th = np.array(theta_hist)
    ax[0].semilogy(th[:, 0], label="q1")
    ax[0].semilogy(th[:, 1], label="q2")
    ax[0].axhline(cfg.q[0], color="C0", ls=":")
    ax[0].axhline(cfg.q[1], color="C1", ls=":")
    ax[0].set(xlabel="outer step", title="theta history")
    ax[0].legend()
    ax[1].semilogy(loss_hist)
    ax[1].set(xlabel="outer step", title="policy loss")
    save(fig, "vdp_theta_history.png")
    return files
