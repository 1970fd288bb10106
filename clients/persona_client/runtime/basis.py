"""Monomial bases phi(x, u) for the linear-in-parameter Q-function Q(x, u) = W . phi(x, u).

A :class:`BasisSpec` is declarative (degrees and which state monomials carry controls) and
JSON-serialisable; the term list is derived deterministically from it, so a stored spec always
rebuilds the same basis. Controls appear at most quadratically, hence

    Q(x, u) = c(x) + g(x) . u + 1/2 u' H(x) u

and argmin_u Q is one linear solve H u = -g for all controls jointly (the thesis's "control
interdependence" problem disappears because cross terms u_i u_j are simply part of H).

Every function here accepts numpy arrays or torch tensors (the inner loop differentiates through
them with torch; a deployed controller evaluates them with numpy alone).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Re-exported: the standardization was defined here before it got its own module.
from .standardize import IDM_INTENT_KEYS, TRANSFORMS, Standardizer, state_transform

__all__ = [
    "BOX_MODES",
    "CURVATURE_FLOOR",
    "IDM_INTENT_KEYS",
    "TRANSFORMS",
    "BasisSpec",
    "BasisTables",
    "Standardizer",
    "argmin_one_control",
    "argmin_u",
    "control_monomials",
    "features",
    "grad_u",
    "q_coefficients",
    "selected_sums",
    "state_monomials",
    "state_transform",
]

BOX_MODES = ("clip", "projected")
# The least curvature a control's parabola is taken to have (a flat or concave one is floored
# to it, so the vertex stays defined): argmin_u's default, which a controller acts with.
CURVATURE_FLOOR = 1e-6


def _monomials(n: int, max_degree: int, min_degree: int = 0) -> list[tuple[int, ...]]:
    out: list[tuple[int, ...]] = []
    for deg in range(min_degree, max_degree + 1):
        for combo in itertools.combinations_with_replacement(range(n), deg):
            ex = [0] * n
            for i in combo:
                ex[i] += 1
            out.append(tuple(ex))
    return out


@dataclass(frozen=True)
class BasisSpec:
    """Declarative monomial basis over standardized states z (n_x) and controls v (n_u).

    Terms are: every state monomial of degree 0..state_degree (no control); every state monomial
    of degree 0..u_linear_degree times each control v_j; every state monomial of degree
    0..u_quadratic_degree times each product v_i v_j (i <= j). u_linear_min_degree > 0 drops
    the low-degree control terms (e.g. the lone v for a system symmetric about the origin).
    With the defaults (2, 1, 0) this is the complete quadratic in (z, v): exact for LQ problems.
    """

    n_x: int
    n_u: int = 1
    state_degree: int = 2
    u_linear_degree: int = 1
    u_quadratic_degree: int = 0
    include_constant: bool = False
    u_linear_min_degree: int = 0
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    _terms: tuple[tuple[tuple[int, ...], tuple[int, ...]], ...] = field(
        default=(), repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if self.n_x < 1 or self.n_u < 1:
            raise ValueError("BasisSpec needs n_x >= 1 and n_u >= 1")
        for name in ("state_degree", "u_linear_degree", "u_quadratic_degree"):
            if not 0 <= getattr(self, name) <= 6:
                raise ValueError(f"BasisSpec.{name} must be in 0..6")
        if self.state_names and len(self.state_names) != self.n_x:
            raise ValueError("state_names must have n_x entries")
        if self.control_names and len(self.control_names) != self.n_u:
            raise ValueError("control_names must have n_u entries")
        terms: list[tuple[tuple[int, ...], tuple[int, ...]]] = []
        zero_u = (0,) * self.n_u
        for ex in _monomials(self.n_x, self.state_degree, 0 if self.include_constant else 1):
            terms.append((ex, zero_u))
        for j in range(self.n_u):
            eu = tuple(1 if k == j else 0 for k in range(self.n_u))
            for ex in _monomials(self.n_x, self.u_linear_degree, self.u_linear_min_degree):
                terms.append((ex, eu))
        for i in range(self.n_u):
            for j in range(i, self.n_u):
                eu_l = [0] * self.n_u
                eu_l[i] += 1
                eu_l[j] += 1
                for ex in _monomials(self.n_x, self.u_quadratic_degree):
                    terms.append((ex, tuple(eu_l)))
        object.__setattr__(self, "_terms", tuple(terms))

    @property
    def terms(self) -> tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]:
        return self._terms

    @property
    def size(self) -> int:
        return len(self._terms)

    def term_names(self) -> list[str]:
        xs = self.state_names or tuple(f"x{i}" for i in range(self.n_x))
        us = self.control_names or tuple(f"u{i}" for i in range(self.n_u))
        names = []
        for ex, eu in self._terms:
            parts = [f"{n}^{e}" if e > 1 else n for n, e in zip(xs, ex, strict=True) if e]
            parts += [f"{n}^{e}" if e > 1 else n for n, e in zip(us, eu, strict=True) if e]
            names.append("*".join(parts) or "1")
        return names

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_x": self.n_x,
            "n_u": self.n_u,
            "state_degree": self.state_degree,
            "u_linear_degree": self.u_linear_degree,
            "u_quadratic_degree": self.u_quadratic_degree,
            "include_constant": self.include_constant,
            "u_linear_min_degree": self.u_linear_min_degree,
            "state_names": list(self.state_names),
            "control_names": list(self.control_names),
            "terms": [[list(ex), list(eu)] for ex, eu in self._terms],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BasisSpec:
        known = {
            "n_x",
            "n_u",
            "state_degree",
            "u_linear_degree",
            "u_quadratic_degree",
            "include_constant",
            "u_linear_min_degree",
            "state_names",
            "control_names",
            "terms",
        }
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown basis spec keys: {sorted(unknown)}")
        spec = cls(
            n_x=int(d["n_x"]),
            n_u=int(d.get("n_u", 1)),
            state_degree=int(d.get("state_degree", 2)),
            u_linear_degree=int(d.get("u_linear_degree", 1)),
            u_quadratic_degree=int(d.get("u_quadratic_degree", 0)),
            include_constant=bool(d.get("include_constant", False)),
            u_linear_min_degree=int(d.get("u_linear_min_degree", 0)),
            state_names=tuple(d.get("state_names", ())),
            control_names=tuple(d.get("control_names", ())),
        )
        if "terms" in d:
            stored = [(tuple(a), tuple(b)) for a, b in d["terms"]]
            if stored != list(spec.terms):
                raise ValueError("basis spec terms do not match its degrees (corrupt artifact?)")
        return spec

    # ------------------------------------------------------------------ tables
    def tables(self) -> BasisTables:
        return BasisTables.build(self)


@dataclass(frozen=True)
class BasisTables:
    """Precomputed exponent arrays and selection matrices for fast evaluation."""

    ex_x: np.ndarray  # (p, n_x)
    ex_u: np.ndarray  # (p, n_u)
    sel_g: np.ndarray  # (p, n_u): terms linear in v_j
    sel_h: np.ndarray  # (p, n_u, n_u): contribution of a term to the Hessian H (symmetric)
    max_x_degree: int
    idx_x: np.ndarray  # (p, D) factor indices into [1, z]
    idx_u: np.ndarray

    @classmethod
    def build(cls, spec: BasisSpec) -> BasisTables:
        ex_x = np.array([t[0] for t in spec.terms], dtype=np.int64)
        ex_u = np.array([t[1] for t in spec.terms], dtype=np.int64)
        p, nu = ex_u.shape
        sel_g = np.zeros((p, nu))
        sel_h = np.zeros((p, nu, nu))
        for k in range(p):
            deg = int(ex_u[k].sum())
            if deg == 1:
                sel_g[k, int(np.argmax(ex_u[k]))] = 1.0
            elif deg == 2:
                idx = np.nonzero(ex_u[k])[0]
                if len(idx) == 1:
                    sel_h[k, idx[0], idx[0]] = 2.0  # d2(v^2)/dv2
                else:
                    sel_h[k, idx[0], idx[1]] = 1.0
                    sel_h[k, idx[1], idx[0]] = 1.0
        return cls(
            ex_x,
            ex_u,
            sel_g,
            sel_h,
            int(ex_x.sum(1).max(initial=0)),
            _factor_index(ex_x),
            _factor_index(ex_u),
        )


def _is_torch(a: Any) -> bool:
    return type(a).__module__.startswith("torch")


def _factor_index(ex: np.ndarray) -> np.ndarray:
    """Each monomial as a product of D factors taken from [1, z_0, ..., z_{n-1}]: (p, D)."""
    D = max(int(ex.sum(1).max(initial=0)), 1)
    idx = np.zeros((len(ex), D), dtype=np.int64)
    for t, row in enumerate(ex):
        f = [i + 1 for i, e in enumerate(row) for _ in range(int(e))]
        idx[t, : len(f)] = f
    return idx


def _gather_monomial(z: Any, ex: np.ndarray, idx: np.ndarray | None = None) -> Any:
    """prod_i z[:, i] ** ex[t, i] for every term t -> (N, p).

    One gather and one product over a (N, p, D) factor tensor: integer powers by
    multiplication, exact, vectorised, and autograd-safe in torch.
    """
    idx = _factor_index(ex) if idx is None else idx
    za: Any
    if _is_torch(z):
        import torch

        za = torch.cat([torch.ones_like(z[..., :1]), z], dim=-1)
        return za[..., torch.as_tensor(idx)].prod(-1)
    za = np.concatenate([np.ones_like(z[..., :1]), z], axis=-1)
    return za[..., idx].prod(-1)


def state_monomials(tables: BasisTables, z: Any) -> Any:
    """State part of each term, (N, p): the coefficient multiplying its control monomial."""
    return _gather_monomial(z, tables.ex_x, tables.idx_x)


def control_monomials(tables: BasisTables, v: Any) -> Any:
    return _gather_monomial(v, tables.ex_u, tables.idx_u)


def features(tables: BasisTables, z: Any, v: Any) -> Any:
    """phi(z, v): (N, p)."""
    return state_monomials(tables, z) * control_monomials(tables, v)


def grad_u(tables: BasisTables, z: Any, v: Any) -> Any:
    """Closed-form d phi / d v: (N, p, n_u)."""
    m = state_monomials(tables, z)
    nu = tables.ex_u.shape[1]
    cols = []
    for j in range(nu):
        ex = tables.ex_u.copy()
        coef = ex[:, j].astype(float)
        ex[:, j] = np.maximum(ex[:, j] - 1, 0)
        cu = _gather_monomial(v, ex)
        if _is_torch(v):
            import torch

            coef_t = torch.as_tensor(coef, dtype=v.dtype)
            cols.append(m * cu * coef_t)
        else:
            cols.append(m * cu * coef)
    if _is_torch(v):
        import torch

        return torch.stack(cols, dim=-1)
    return np.stack(cols, axis=-1)


def q_coefficients(tables: BasisTables, W: Any, z: Any, m: Any = None) -> tuple[Any, Any]:
    """g(z) (N, n_u) and H(z) (N, n_u, n_u) of Q = c + g.v + 1/2 v'Hv.

    ``m`` may pass precomputed state monomials (the inner loop's next states never change).
    """
    mw = (state_monomials(tables, z) if m is None else m) * W
    nu = tables.sel_g.shape[1]
    if _is_torch(mw):
        import torch

        sg = torch.as_tensor(tables.sel_g, dtype=mw.dtype)
        sh = torch.as_tensor(tables.sel_h.reshape(len(tables.sel_h), -1), dtype=mw.dtype)
        H = mw @ sh
        return mw @ sg, H.reshape(*H.shape[:-1], nu, nu)
    H = selected_sums(mw, tables.sel_h.reshape(len(tables.sel_h), -1))
    return selected_sums(mw, tables.sel_g), H.reshape(*H.shape[:-1], nu, nu)


def selected_sums(mw: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """``mw @ sel`` for a selection matrix, summed term by term in the terms' order (each
    column: the first selected term, plus the next, ...).

    A BLAS product sums a row in an order that depends on the rows around it (a kernel's
    blocks of four rows, the rows left over and a lone row each have their own), so a lane's
    action would change in its last digits with the lanes it is batched with; in this order it
    is the same alone or in any batch, on any machine, and a compiled closed loop
    (``service.irl.loop_kernel``) computes it digit for digit. Terms not selected (most of
    them: Q's state-only terms) are skipped, not multiplied by zero.
    """
    cols = []
    for c in range(sel.shape[1]):
        acc: np.ndarray | None = None
        for j in np.flatnonzero(sel[:, c]):
            term = mw[..., j] * sel[j, c]
            acc = term if acc is None else acc + term
        cols.append(np.zeros(mw.shape[:-1]) if acc is None else acc)
    return np.stack(cols, axis=-1)


def argmin_u(
    tables: BasisTables,
    W: Any,
    z: Any,
    lo: Sequence[float] | np.ndarray,
    hi: Sequence[float] | np.ndarray,
    *,
    box: str = "clip",
    curvature_floor: float = CURVATURE_FLOOR,
    m: Any = None,
) -> Any:
    """Minimiser of Q(z, .) over the box [lo, hi] (standardized control units), jointly.

    box="clip": solve H v = -g and clip. Exact for one control (convex parabola) and cheap;
    for several coupled controls it can be suboptimal on the box boundary.
    box="projected": the exact box-constrained minimiser of the (convex) quadratic, by
    enumerating the 3^n_u active sets; for coupled controls it can differ from the clip.
    A non-convex H (possible mid-training) is floored to curvature_floor so the solve stays
    defined; the resulting u is then driven to a bound by the clip.
    """
    if box not in BOX_MODES:
        raise ValueError(f"box must be one of {BOX_MODES}")
    g, H = q_coefficients(tables, W, z, m)
    lo_a: Any
    hi_a: Any
    if _is_torch(g):
        import torch

        lo_a = torch.as_tensor(np.asarray(lo, dtype=float), dtype=g.dtype)
        hi_a = torch.as_tensor(np.asarray(hi, dtype=float), dtype=g.dtype)
    else:
        lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    if g.shape[-1] == 1:
        return argmin_one_control(g, H, lo_a, hi_a, curvature_floor)
    Hs, v = _convexified_solve(g, H, curvature_floor)
    if box == "clip":
        if _is_torch(g):
            return torch.minimum(torch.maximum(v, lo_a), hi_a)
        return np.clip(v, lo_a, hi_a)
    return _argmin_active_sets(g, Hs, lo_a, hi_a)


def argmin_one_control(g: Any, H: Any, lo: Any, hi: Any, curvature_floor: float) -> Any:
    """One control: the parabola's vertex clipped to the box. A concave or flat parabola
    (possible while W is far from converged) has its minimum on the box boundary: take
    whichever bound has the lower Q."""
    a0, g0 = H[..., 0, 0], g[..., 0]
    if _is_torch(g):
        import torch

        lo_t, hi_t = lo[0], hi[0]
        a = torch.clamp(a0, min=curvature_floor)
        v = torch.minimum(torch.maximum(-g0 / a, lo_t), hi_t)
        q_lo = g0 * lo_t + 0.5 * a0 * lo_t**2
        q_hi = g0 * hi_t + 0.5 * a0 * hi_t**2
        edge = torch.where(q_lo <= q_hi, lo_t.expand_as(v), hi_t.expand_as(v))
        return torch.where(a0 >= -curvature_floor, v, edge)[..., None]
    lo0, hi0 = float(lo[0]), float(hi[0])
    a = np.maximum(a0, curvature_floor)
    v = np.clip(-g0 / a, lo0, hi0)
    q_lo = g0 * lo0 + 0.5 * a0 * lo0**2
    q_hi = g0 * hi0 + 0.5 * a0 * hi0**2
    return np.where(a0 >= -curvature_floor, v, np.where(q_lo <= q_hi, lo0, hi0))[..., None]


def _convexified_solve(g: Any, H: Any, curvature_floor: float) -> tuple[Any, Any]:
    """The symmetrised H with its eigenvalues floored at ``curvature_floor``, and the
    unconstrained minimiser of the quadratic with it."""
    nu = g.shape[-1]
    if _is_torch(g):
        import torch

        Hs = 0.5 * (H + H.transpose(-1, -2))
        evals = torch.linalg.eigvalsh(Hs)
        shift = torch.clamp(curvature_floor - evals[..., :1], min=0.0)
        Hs = Hs + shift[..., None] * torch.eye(nu, dtype=g.dtype)
        return Hs, torch.linalg.solve(Hs, -g[..., None])[..., 0]
    Hn = 0.5 * (H + np.swapaxes(H, -1, -2))
    floor = np.maximum(curvature_floor - np.linalg.eigvalsh(Hn)[..., :1], 0.0)
    Hn = Hn + floor[..., None] * np.eye(nu)
    return Hn, np.linalg.solve(Hn, -g[..., None])[..., 0]


def _argmin_active_sets(g: Any, Hs: Any, lo_a: Any, hi_a: Any) -> Any:
    """Exact box-constrained minimiser of the convex quadratic: enumerate the 3^n_u active sets
    (each control free, at its lower or at its upper bound), solve the reduced system, keep
    the feasible candidate of lowest Q. Cheap for the few controls a vehicle has."""
    torch_mode = _is_torch(g)
    xp: Any = np
    if torch_mode:
        import torch

        xp = torch
    best_q: Any = None
    best_v: Any = None
    for combo in itertools.product((0, 1, 2), repeat=g.shape[-1]):
        free = np.array([c == 0 for c in combo])
        bvals = [0.0 if c == 0 else (lo_a[i] if c == 1 else hi_a[i]) for i, c in enumerate(combo)]
        cand, q = (_active_set_torch if torch_mode else _active_set_numpy)(
            g, Hs, lo_a, hi_a, free, bvals
        )
        if best_q is None:
            best_q, best_v = q, cand
        else:
            better = q < best_q
            best_v = xp.where(better[..., None], cand, best_v)
            best_q = xp.where(better, q, best_q)
    return xp.minimum(xp.maximum(best_v, lo_a), hi_a)


def _active_set_torch(
    g: Any, Hs: Any, lo_a: Any, hi_a: Any, free: np.ndarray, bvals: list[Any]
) -> tuple[Any, Any]:
    """Candidate and its Q for one active set (inf where it leaves the box), torch."""
    import torch

    bfull = torch.stack([torch.as_tensor(b, dtype=g.dtype) for b in bvals])
    fr = torch.as_tensor(free)
    mask2 = fr[:, None] & fr[None, :]
    Hm = torch.where(mask2, Hs, 0.0) + torch.diag((~fr).to(g.dtype))
    rhs = torch.where(fr, -(g + Hs @ bfull), bfull)
    cand = torch.linalg.solve(Hm, rhs[..., None])[..., 0]
    ok = ((cand >= lo_a - 1e-9) & (cand <= hi_a + 1e-9)).all(-1)
    q = (g * cand).sum(-1) + 0.5 * torch.einsum("ni,nij,nj->n", cand, Hs, cand)
    return cand, torch.where(ok, q, torch.full_like(q, float("inf")))


def _active_set_numpy(
    g: Any, Hs: Any, lo_a: Any, hi_a: Any, free: np.ndarray, bvals: list[Any]
) -> tuple[Any, Any]:
    """Candidate and its Q for one active set (inf where it leaves the box), numpy."""
    bfull = np.array(bvals)
    mask2 = free[:, None] & free[None, :]
    Hm = np.where(mask2, Hs, 0.0) + np.diag((~free).astype(float))
    rhs = np.where(free, -(g + Hs @ bfull), bfull)
    cand = np.linalg.solve(Hm, rhs[..., None])[..., 0]
    ok = ((cand >= lo_a - 1e-9) & (cand <= hi_a + 1e-9)).all(-1)
    q = (g * cand).sum(-1) + 0.5 * np.einsum("ni,nij,nj->n", cand, Hs, cand)
    q = np.where(ok, q, np.inf)
    return cand, q
