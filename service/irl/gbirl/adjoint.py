"""The closed-loop spacing loss and its gradient in W, with the reverse pass written out.

The outer loss rolls the argmin policy through 250-step windows. Under autograd that is a
graph of about sixty operations a step on tensors of a few dozen lanes, and a fit spent most
of its time in their per-operation overhead, forward and backward, not in arithmetic. Here the
same arithmetic runs in numpy and the adjoint of the recurrence (the reaction-delay buffer
included) is accumulated step by step backwards. :func:`~.rollout.torch_rollout` stays the
reference: the tests check loss and gradient against it on every branch (clips, the concave
parabola's bound, the collision filter), and ties follow torch's conventions (a clamp passes
the gradient at its bounds, ``minimum``/``maximum`` split it).

Covered: one control and the three state transforms; anything else takes the torch path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import torch

from ..basis import CURVATURE_FLOOR, BasisTables, Standardizer, selected_sums
from ..idm import compiled_loop_failed, compiled_loops_failed, compiled_loops_loaded
from .policy_loop import basis_numbers


def covers(tables: BasisTables, std: Standardizer) -> bool:
    return int(tables.ex_u.shape[1]) == 1 and std.transform in (
        "identity",
        "car_inv_gap",
        "car_idm_intent",
    )


def _min_grads(x: np.ndarray, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Shares of the gradient of ``minimum(x, y)`` for x and y (torch: halves at a tie)."""
    gx = (x < y) + 0.5 * (x == y)
    return gx, 1.0 - gx


@dataclass
class RolloutSpacing:
    """Sum over windows and steps of (simulated gap - observed gap)^2 / obs_sq."""

    tables: BasisTables
    std: Standardizer
    windows: dict[str, np.ndarray]
    dt: float
    max_accel: float
    max_decel: float
    safety: dict[str, float] | None
    delay: int
    obs_sq: float
    # results of :meth:`precompute`, by W's bytes, until asked for
    _ready: dict[bytes, tuple[float, np.ndarray]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.idx = np.asarray(self.tables.idx_x)
        p, D = self.idx.shape
        # Sums each factor's adjoint into its coordinate of [1, z]: (p * D, 1 + n_x).
        self.scatter = np.zeros((p * D, len(self.std.x_mean) + 1))
        self.scatter[np.arange(p * D), self.idx.reshape(-1)] = 1.0
        self.sel_g = np.asarray(self.tables.sel_g)[:, 0]
        self.sel_h = np.asarray(self.tables.sel_h)[:, 0, 0]
        self.lo = -self.max_decel / float(self.std.u_scale[0])
        self.hi = self.max_accel / float(self.std.u_scale[0])
        vl = self.windows["vl"]
        self.vl_step = 0.5 * (vl + np.concatenate([vl[:, 1:], vl[:, -1:]], axis=1))

    # ---------------------------------------------------------------- the state transform
    def _features(self, xs: np.ndarray, xv: np.ndarray, xvl: np.ndarray, xap: np.ndarray) -> Any:
        name, p = self.std.transform, self.std.transform_params
        if name == "identity":
            return np.stack([xs, xv, xvl, xap], -1), None
        if name == "car_inv_gap":
            return np.stack([xs, 1.0 / np.maximum(xs, 1.5), xv, xvl - xv, xap], -1), None
        c = 2 * math.sqrt(p["a"] * p["b"])
        s_in = xv * p["T"] + xv * (xv - xvl) / c
        sstar = p["s0"] + np.maximum(s_in, 0.0)
        sc = np.maximum(xs, 0.1)
        raw = p["a"] * (1 - (xv / p["v0"]) ** 4 - (sstar / sc) ** 2)
        a_idm = np.minimum(np.maximum(raw, -p["max_decel"]), p["a"])
        return np.stack([a_idm, xv, xvl - xv, xap], -1), (s_in, sstar, sc, raw)

    def _features_back(
        self, fb: np.ndarray, xs: np.ndarray, xv: np.ndarray, xvl: np.ndarray, saved: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Adjoints of (gap, speed, previous acceleration) from those of the features."""
        name, p = self.std.transform, self.std.transform_params
        if name == "identity":
            return fb[:, 0], fb[:, 1], fb[:, 3]
        if name == "car_inv_gap":
            m = np.maximum(xs, 1.5)
            sb = fb[:, 0] - fb[:, 1] / m**2 * (xs >= 1.5)
            return sb, fb[:, 2] - fb[:, 3], fb[:, 4]
        s_in, sstar, sc, raw = saved
        a, c = p["a"], 2 * math.sqrt(p["a"] * p["b"])
        rawb = fb[:, 0] * ((raw >= -p["max_decel"]) & (raw <= a))
        vb = rawb * a * (-4.0 * (xv / p["v0"]) ** 3 / p["v0"])
        ratio = sstar / sc
        sstarb = rawb * a * (-2.0 * ratio / sc)
        scb = rawb * a * (2.0 * ratio**2 / sc)
        sb = scb * (xs >= 0.1)
        s_inb = sstarb * (s_in >= 0.0)
        vb = vb + s_inb * (p["T"] + (2 * xv - xvl) / c)
        return sb, vb + fb[:, 1] - fb[:, 2], fb[:, 3]

    # ---------------------------------------------------------------- forward and reverse
    def precompute(self, Ws: Sequence[np.ndarray]) -> None:
        """Loss and gradient at each of ``Ws`` in one loop (the loop's cost is per step, not
        per lane), kept for the next :meth:`loss_and_grad` call at each of them: the outer
        loop's paths step together, each then asks for its own W."""
        results = self.loss_and_grad_many(Ws) if len(Ws) else []
        self._ready = dict(zip((W.tobytes() for W in Ws), results, strict=True))

    def loss_and_grad(self, W: np.ndarray) -> tuple[float, np.ndarray]:
        ready = self._ready.pop(np.asarray(W).tobytes(), None)
        return ready if ready is not None else self.loss_and_grad_many([W])[0]

    def loss_and_grad_many(self, Ws: Sequence[np.ndarray]) -> list[tuple[float, np.ndarray]]:
        """Loss and gradient at each W, the windows of every W lanes of one loop. A lane's
        arithmetic is the same as alone (Q's coefficients and the factors' adjoints are summed
        term by term, ``selected_sums``); the sums that mix lanes (the loss's, the gradient's
        over windows) are taken per W."""
        compiled = self._compiled(Ws)
        if compiled is not None:
            return compiled
        win, dt, delay = self.windows, self.dt, self.delay
        K = len(Ws)
        B, L = win["vl"].shape
        lanes = K * B
        blocks = [slice(i * B, (i + 1) * B) for i in range(K)]  # each W's lanes
        W_lane = None
        vl_lane = np.tile(win["vl"], (K, 1))
        vl_step = np.tile(self.vl_step, (K, 1))
        S, V, A = np.empty((L + 1, lanes)), np.empty((L + 1, lanes)), np.empty((L + 1, lanes))
        S[0], V[0], A[0] = (np.tile(win[k], K) for k in ("s0", "v0", "a0"))
        mean, scale, u_scale = self.std.x_mean, self.std.x_scale, float(self.std.u_scale[0])
        tape: list[tuple[Any, ...]] = []
        for k in range(L):
            j = max(k - delay, 0)
            xs, xv, xvl, xap = S[j], V[j], vl_lane[:, j], A[j]
            f, saved = self._features(xs, xv, xvl, xap)
            z = (f - mean) / scale
            F = np.concatenate([np.ones((lanes, 1)), z], axis=1)[:, self.idx]  # (lanes, p, D)
            M = F.prod(-1)
            if W_lane is None:  # laid out as M, as W broadcast to M's shape would be
                W_lane = np.empty_like(M)
                W_lane[...] = np.repeat(np.stack(Ws), B, axis=0)
            mw = M * W_lane
            # summed term by term, as the policy's own coefficients are (the same digits)
            g0 = selected_sums(mw, self.tables.sel_g)[:, 0]
            a0 = selected_sums(mw, self.tables.sel_h[:, 0, :])[:, 0]
            a = np.maximum(a0, CURVATURE_FLOOR)
            r = -g0 / a
            clipped = np.minimum(np.maximum(r, self.lo), self.hi)
            q_lo = g0 * self.lo + 0.5 * a0 * self.lo**2
            q_hi = g0 * self.hi + 0.5 * a0 * self.hi**2
            convex = a0 >= -CURVATURE_FLOOR
            v_star = np.where(convex, clipped, np.where(q_lo <= q_hi, self.lo, self.hi))
            u_c = v_star * u_scale
            u_s, cap = u_c, None
            if self.safety:
                closing = np.maximum(xv - xvl, 0.0)
                room = np.maximum(xs - self.safety["min_gap"], 0.05)
                need = closing**2 / (2 * room)
                urgent = need > self.safety["urgent_decel"]
                capped = np.where(urgent, np.minimum(u_c, -need), u_c)
                inside = xs < self.safety["min_gap"]
                u_s = np.where(inside, np.minimum(capped, -closing / 0.5), capped)
                cap = (closing, room, need, urgent, capped, inside)
            u = np.minimum(np.maximum(u_s, -self.max_decel), self.max_accel)
            t = V[k] + u * dt
            vn = np.maximum(t, 0.0)
            A[k + 1] = (vn - V[k]) / dt
            S[k + 1] = S[k] + (vl_step[:, k] - 0.5 * (V[k] + vn)) * dt
            V[k + 1] = vn
            tape.append((j, xs, xv, xvl, saved, F, M, g0, a0, a, r, convex, u_c, u_s, cap, t))
        out, errs = self._losses(S, K)
        assert W_lane is not None
        grads = self._reverse(W_lane, tape, errs, u_scale, blocks, L)
        return list(zip(out, grads, strict=True))

    def _losses(self, S: np.ndarray, K: int) -> tuple[list[float], list[np.ndarray]]:
        """Each W's loss and its windows' gap errors (B, L), from the gaps S (L + 1, K * B)."""
        B, L = self.windows["vl"].shape
        out, errs = [], []
        for i in range(K):
            # each W's gaps as one contiguous (L + 1, B) block, so the loss sums as alone
            err = np.ascontiguousarray(S[:, i * B : (i + 1) * B])[:L].T - self.windows["obs"]
            out.append(float((err**2).sum() / self.obs_sq))
            errs.append(err)
        return out, errs

    def _adjoints_at_start(
        self, errs: list[np.ndarray], lanes: int, L: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reverse pass's adjoints of gap, speed and acceleration before it runs: the
        loss's gradient in each gap, zero in the rest."""
        Sb, Vb, Ab = np.zeros((L + 1, lanes)), np.zeros((L + 1, lanes)), np.zeros((L + 1, lanes))
        Sb[:L] = np.concatenate([2.0 * err.T / self.obs_sq for err in errs], axis=1)
        return Sb, Vb, Ab

    # ---------------------------------------------------------------- compiled
    @cached_property
    def _kernel_numbers(self) -> dict[str, Any] | None:
        """The compiled passes' arguments that do not change with W, worked out once (None
        where the kernels do not cover this basis)."""
        numbers = basis_numbers(
            self.tables, self.std, self.lo, self.hi, CURVATURE_FLOOR, self.safety
        )
        if numbers is None:
            return None
        slots = self.scatter.T  # (1 + features, p * D): each coordinate's factor slots
        reverse = {
            "sel_g": np.asarray(self.sel_g, float),
            "sel_h": np.asarray(self.sel_h, float),
            "col_start": np.concatenate([[0], np.cumsum((slots != 0).sum(1))]).astype(np.int64),
            "col_slot": np.concatenate([np.flatnonzero(row) for row in slots]).astype(np.int64),
        }
        return {"both": numbers, "reverse": reverse}

    def _compiled(self, Ws: Sequence[np.ndarray]) -> list[tuple[float, np.ndarray]] | None:
        """:meth:`loss_and_grad_many` by ``loop_kernel.spacing_forward`` and
        ``spacing_reverse``, digit for digit; None where numpy's passes serve: the compiled
        loops not loaded in this process (a fit of short data never imports numba for these
        few-lane loops alone), failed, or not covering the basis."""
        numbers = self._kernel_numbers
        if numbers is None or not compiled_loops_loaded() or compiled_loops_failed():
            return None
        try:
            from ..loop_kernel import spacing_forward, spacing_reverse

            win, K = self.windows, len(Ws)
            B, L = win["vl"].shape
            lanes = K * B
            W_lane = np.ascontiguousarray(np.repeat(np.stack(Ws), B, axis=0), dtype=float)
            vl_lane = np.ascontiguousarray(np.tile(win["vl"], (K, 1)), dtype=float)
            S, V, A = (np.empty((L + 1, lanes)) for _ in range(3))
            S[0], V[0], A[0] = (np.tile(win[k], K) for k in ("s0", "v0", "a0"))
            loop = {
                "dt": float(self.dt),
                "max_accel": float(self.max_accel),
                "max_decel": float(self.max_decel),
                "delay": int(self.delay),
            }
            vl_step = np.ascontiguousarray(np.tile(self.vl_step, (K, 1)), dtype=float)
            spacing_forward(S, V, A, vl_lane, vl_step, W_lane, **numbers["both"], **loop)
            out, errs = self._losses(S, K)
            Sb, Vb, Ab = self._adjoints_at_start(errs, lanes, L)
            gW = np.zeros((K, W_lane.shape[1]))
            spacing_reverse(
                gW, B, Sb, Vb, Ab, S, V, A, vl_lane, W_lane,
                **numbers["both"], **numbers["reverse"], **loop,
            )  # fmt: skip
            return [(out[i], gW[i].copy()) for i in range(K)]
        except Exception as exc:  # noqa: BLE001 - any failure of the compiler or its cache
            compiled_loop_failed("outer loss", exc)
            return None

    def _reverse(
        self,
        W: np.ndarray,
        tape: list[tuple[Any, ...]],
        errs: list[np.ndarray],
        u_scale: float,
        blocks: list[slice],
        L: int,
    ) -> list[np.ndarray]:
        dt, scale = self.dt, self.std.x_scale
        lanes = len(W)
        Sb, Vb, Ab = self._adjoints_at_start(errs, lanes, L)
        gW = [np.zeros(W.shape[1]) for _ in blocks]
        D = self.idx.shape[1]
        for k in range(L - 1, -1, -1):
            j, xs, xv, xvl, saved, F, M, g0, a0, a, r, convex, u_c, u_s, cap, t = tape[k]
            # s' = s + (vl_step - (v + vn) / 2) dt, v' = vn, a' = (vn - v) / dt
            sb1, vb1, ab1 = Sb[k + 1], Vb[k + 1], Ab[k + 1]
            Sb[k] += sb1
            vnb = -0.5 * dt * sb1 + vb1 + ab1 / dt
            tb = vnb * (t >= 0.0)
            Vb[k] += -0.5 * dt * sb1 - ab1 / dt + tb
            usb = tb * dt * ((u_s >= -self.max_decel) & (u_s <= self.max_accel))
            xsb = np.zeros(lanes)
            xvb = np.zeros(lanes)
            if cap is not None:
                closing, room, need, urgent, capped, inside = cap
                to_capped, to_bound = _min_grads(capped, -closing / 0.5)
                cappedb = usb * np.where(inside, to_capped, 1.0)
                closingb = -(usb * inside * to_bound) / 0.5
                to_u, to_need = _min_grads(u_c, -need)
                ucb = cappedb * np.where(urgent, to_u, 1.0)
                needb = -cappedb * urgent * to_need
                closingb = closingb + needb * closing / room
                roomb = -needb * closing**2 / (2 * room**2)
                xsb += roomb * (xs - self.safety["min_gap"] >= 0.05)  # type: ignore[index]
                xvb += closingb * (xv - xvl >= 0.0)
            else:
                ucb = usb
            # v* = clip(-g0 / max(a0, floor)) where the parabola is convex, else a bound
            lo_share = _min_grads(r, self.lo)[1]  # maximum(r, lo): the other side of a minimum
            hi_share = _min_grads(np.maximum(r, self.lo), self.hi)[0]
            rb = ucb * u_scale * convex * lo_share * hi_share
            g0b = -rb / a
            a0b = rb * g0 / a**2 * (a0 >= CURVATURE_FLOOR)
            mwb = g0b[:, None] * self.sel_g + a0b[:, None] * self.sel_h
            for i, b in enumerate(blocks):
                gW[i] += (mwb[b] * M[b]).sum(0)
            Mb = mwb * W
            # M = prod over the D factors: each factor's share is the product of the others
            Fb = np.empty_like(F)
            if D == 2:  # the other factor itself (a product of one factor is that factor)
                Fb[..., 0] = Mb * F[..., 1]
                Fb[..., 1] = Mb * F[..., 0]
            else:
                for d in range(D):
                    others = np.prod(np.delete(F, d, axis=-1), axis=-1) if D > 1 else 1.0
                    Fb[..., d] = Mb * others
            flat = Fb.reshape(lanes, -1)
            fb = selected_sums(flat, self.scatter)[:, 1:] / scale
            sb, vb, apb = self._features_back(fb, xs, xv, xvl, saved)
            Sb[j] += sb + xsb
            Vb[j] += vb + xvb
            Ab[j] += apb
        return gW


class SpacingLoss(torch.autograd.Function):
    """:class:`RolloutSpacing` as a differentiable function of W for the outer loss."""

    @staticmethod
    def forward(ctx: Any, W: torch.Tensor, rollout: RolloutSpacing) -> torch.Tensor:
        loss, grad = rollout.loss_and_grad(W.detach().numpy())
        ctx.save_for_backward(torch.as_tensor(grad, dtype=W.dtype))
        return torch.as_tensor(loss, dtype=W.dtype)

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor, None]:
        (grad,) = ctx.saved_tensors
        return grad_out * grad, None
