"""The differentiable parts of the outer loop: the torch closed loop the spacing loss unrolls,
and the gradient through the inner fixed point (implicit function theorem)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from ..adhdp import ValueIteration
from ..basis import BasisTables, Standardizer, argmin_u
from ..episode import safety_cap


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
