"""Behavioural cloning: a small tanh MLP regressing the expert's acceleration from the state.

Trained with torch, exported as plain weight arrays so inference is a few numpy matmuls.
The target is the kinematic acceleration (v[k+1]-v[k])/dt, the control that replays the data
under the same Euler closed loop the controllers are scored in.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch

from ..artifact import Controller
from ..config import BCConfig
from ..episode import Episode, expert_arrays
from ..types import FitResult, ProgressEvent, ProgressFn


def fit_bc(
    episodes: Sequence[Episode],
    cfg: BCConfig | None = None,
    *,
    progress: ProgressFn | None = None,
) -> FitResult:
    """A tanh MLP regressing the expert's kinematic acceleration on the state (full batch)."""
    cfg = cfg or BCConfig()
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    X, U = expert_arrays(episodes)
    in_mean = X.mean(0)
    in_scale = X.std(0) + np.array([0.5, 0.2, 0.2, 0.1])
    out_scale = float(U.std() + 1e-3)
    Xt = torch.as_tensor((X - in_mean) / in_scale, dtype=torch.float64)
    Yt = torch.as_tensor(U[:, 0] / out_scale, dtype=torch.float64)
    dims = [4] + [cfg.hidden] * cfg.layers + [1]
    mods: list[torch.nn.Module] = []
    for i in range(len(dims) - 1):
        mods.append(torch.nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            mods.append(torch.nn.Tanh())
    net = torch.nn.Sequential(*mods).double()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    hist: list[float] = []
    for ep in range(cfg.epochs):
        opt.zero_grad()
        loss = ((net(Xt)[:, 0] - Yt) ** 2).mean()
        loss.backward()
        opt.step()
        if ep % 10 == 0:
            hist.append(float(loss.detach()))
            if progress is not None and ep % 100 == 0:
                progress(ProgressEvent("train", (ep + 1) / cfg.epochs, ep, hist[-1]))
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    arrays: dict[str, np.ndarray] = {"in_mean": in_mean, "in_scale": in_scale}
    for i, lin in enumerate(linears):
        arrays[f"w{i}"] = lin.weight.detach().numpy().T.copy()
        arrays[f"b{i}"] = lin.bias.detach().numpy().copy()
    T = float(np.median(np.clip((X[:, 0] - 2.0) / np.maximum(X[:, 1], 1.0), 0.3, 4.0)))
    ctrl = Controller(
        algorithm="bc",
        kind="mlp",
        parameters={
            "hidden": {"value": float(cfg.hidden), "unit": "1"},
            "layers": {"value": float(cfg.layers), "unit": "1"},
        },
        arrays=arrays,
        meta={
            "layers": len(linears),
            "out_scale": out_scale,
            "free_road": {"s0": 2.0, "T": T, "v_free": float(X[:, 1].max())},
            "config": cfg.model_dump(),
        },
        limits={"max_accel": cfg.max_accel, "max_decel": cfg.max_decel},
    )
    return FitResult(
        controller=ctrl,
        metrics={
            "train_mse": hist[-1] * out_scale**2 if hist else float("nan"),
            "seconds": time.perf_counter() - t0,
        },
        history={"loss": hist},
    )
