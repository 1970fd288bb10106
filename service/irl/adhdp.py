"""Inner loop: ADHDP value iteration on Q(x, u) = W . phi(x, u) (thesis Eq. 16-18).

    W_{j+1} = argmin_W || Phi W - (c + gamma Phi'(W_j) W_j) ||^2 + ridge ||W||^2
    Phi = phi(x_k, u_k),  Phi'(W) = phi(x_{k+1}, h_W(x_{k+1})),  h_W = argmin_u W . phi

The patterns (x_k, u_k, x_{k+1}) are fixed for a run, so Phi is factorised once (QR of the
ridge-augmented matrix: better conditioned than the thesis's normal-equation inverse) and every
iteration costs one policy evaluation plus a triangular solve, vectorised over all patterns.

Differentiating the fixed point W* = G(W*, c(theta)) gives
    dW*/dtheta = (I - dG/dW)^-1 dG/dc dc/dtheta,
which :meth:`ValueIteration.implicit_vjp` applies in adjoint form so the outer loop never
unrolls the (up to hundreds of) inner iterations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .basis import BasisTables, Standardizer, argmin_u, control_monomials, features, state_monomials

DTYPE = torch.float64


@dataclass
class InnerResult:
    W: torch.Tensor
    iterations: int
    converged: bool
    delta: float
    history: list[np.ndarray] = field(default_factory=list)


class ValueIteration:
    """Vectorised value iteration over a fixed pattern set (x_k, u_k, x_{k+1})."""

    def __init__(
        self,
        tables: BasisTables,
        std: Standardizer,
        x: np.ndarray | torch.Tensor,
        u: np.ndarray | torch.Tensor,
        x_next: np.ndarray | torch.Tensor,
        *,
        u_lo: np.ndarray,
        u_hi: np.ndarray,
        gamma: float = 0.95,
        ridge: float = 1e-8,
        box: str = "clip",
    ) -> None:
        self.tables, self.std, self.gamma, self.box = tables, std, float(gamma), box
        xt = torch.as_tensor(np.asarray(x, float), dtype=DTYPE)
        ut = torch.as_tensor(np.asarray(u, float), dtype=DTYPE)
        xn = torch.as_tensor(np.asarray(x_next, float), dtype=DTYPE)
        self.n = xt.shape[0]
        self.Phi = features(tables, std.z(xt), std.v(ut))
        self.Zn = std.z(xn)
        # The next states never change within a run: their monomials are computed once.
        self.Mn = state_monomials(tables, self.Zn)
        # One control's monomials are 1, v and v^2: picked from those three columns, each the
        # product _gather_monomial forms (1 * 1, v * 1, v * v), so exactly its values without
        # its (N, p, D) gather and product on every iteration.
        self._u_power = (
            torch.as_tensor(tables.ex_u[:, 0])
            if tables.ex_u.shape[1] == 1 and int(tables.ex_u.max(initial=0)) <= 2
            else None
        )
        self.v_lo = np.asarray(u_lo, float) / std.u_scale
        self.v_hi = np.asarray(u_hi, float) / std.u_scale
        p = self.Phi.shape[1]
        # Ridge scaled by N so its meaning does not change with the number of patterns.
        aug = torch.cat([self.Phi, np.sqrt(max(ridge, 0.0) * self.n) * torch.eye(p, dtype=DTYPE)])
        Qm, R = torch.linalg.qr(aug)
        self._Qt = Qm[: self.n].T.contiguous()  # (p, N)
        self._R = R
        cond = torch.linalg.cond(R).item()
        self.condition_number = cond

    @property
    def p(self) -> int:
        return int(self.Phi.shape[1])

    def _lsq(self, y: torch.Tensor) -> torch.Tensor:
        return torch.linalg.solve_triangular(self._R, (self._Qt @ y)[:, None], upper=True)[:, 0]

    def policy_next(self, W: torch.Tensor) -> torch.Tensor:
        return argmin_u(self.tables, W, self.Zn, self.v_lo, self.v_hi, box=self.box, m=self.Mn)

    def control_monomials(self, v: torch.Tensor) -> torch.Tensor:
        """:func:`~.basis.control_monomials` of the controls ``v`` (N, n_u)."""
        if self._u_power is None:
            return control_monomials(self.tables, v)
        v0 = v[:, 0]
        return torch.stack([torch.ones_like(v0), v0, v0 * v0], dim=1)[:, self._u_power]

    def G(self, W: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """One value-iteration step (Eq. 16 + 18) for pattern costs c."""
        vn = self.policy_next(W)
        q_next = (self.Mn * self.control_monomials(vn)) @ W
        return self._lsq(c + self.gamma * q_next)

    def solve(
        self,
        c: torch.Tensor,
        W0: torch.Tensor | None = None,
        *,
        iterations: int = 200,
        tol: float = 1e-4,
        keep_history: bool = False,
        relative_tol: bool = False,
    ) -> InnerResult:
        """Iterate until ||W_{j+1} - W_j|| < tol (absolute, or relative to ||W||) or the cap."""
        c = c.detach()
        W = torch.zeros(self.p, dtype=DTYPE) if W0 is None else W0.detach().clone()
        hist = [W.numpy().copy()] if keep_history else []
        delta = float("inf")
        j = 0
        with torch.no_grad():
            for j in range(1, iterations + 1):
                Wn = self.G(W, c)
                if not torch.isfinite(Wn).all():
                    break
                delta = float(torch.linalg.norm(Wn - W))
                W = Wn
                if keep_history:
                    hist.append(W.numpy().copy())
                scale = float(torch.linalg.norm(W)) + 1e-12 if relative_tol else 1.0
                if delta < tol * scale:
                    return InnerResult(W, j, True, delta, hist)
        return InnerResult(W, j, False, delta, hist)

    def implicit_vjp(
        self, W_star: torch.Tensor, c: torch.Tensor, grad_W: torch.Tensor
    ) -> torch.Tensor:
        """Vector w (N,) with dL/dtheta = w . dc/dtheta, by the implicit function theorem.

        Solves (I - dG/dW)^T lam = dL/dW at the fixed point, then w = (dG/dc)^T lam.
        The Jacobian is p x p (a few dozen), so forming it explicitly is cheap and exact.
        """
        W0 = W_star.detach()
        A = torch.eye(self.p, dtype=DTYPE) - self.jacobian(W0, c.detach())
        lam = torch.linalg.solve(A.T, grad_W.detach())
        # G is affine in c with slope R^-1 Q^T, so (dG/dc)^T lam = Q R^-T lam.
        r_lam = torch.linalg.solve_triangular(self._R.T, lam[:, None], upper=False)[:, 0]
        return self._Qt.T @ r_lam

    def jacobian(self, W: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """dG/dW (p x p) at W.

        With one control the policy is the exact minimiser of Q over the box, so by the
        envelope theorem d/dW min_u W . phi(x', u) = phi(x', u*): the Jacobian is
        gamma R^-1 Q^T Phi'(W), one product. It equals autograd's up to rounding (1e-14 on a
        real fit) at a hundredth of its cost: autograd's took one backward pass through G per
        row, 84 % of a GBIRL fit's gradient. Several controls with ``box="clip"`` are not the
        exact minimiser (the clip of a coupled solve), so they keep autograd's.
        """
        if int(self.tables.ex_u.shape[1]) == 1:
            with torch.no_grad():
                phi_next = self.Mn * self.control_monomials(self.policy_next(W))
                return self.gamma * torch.linalg.solve_triangular(
                    self._R, self._Qt @ phi_next, upper=True
                )
        return torch.autograd.functional.jacobian(lambda w: self.G(w, c), W)

    def spectral_radius(self, W_star: torch.Tensor, c: torch.Tensor) -> float:
        JW = self.jacobian(W_star.detach(), c.detach())
        return float(torch.linalg.eigvals(JW).abs().max())


def as_tensor(a: Any) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, float), dtype=DTYPE)
