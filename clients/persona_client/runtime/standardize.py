"""The state features a Q-function's basis is built on, and their standardization.

A feature map (``state_transform``) turns car states into the coordinates the monomials are
taken of; :class:`Standardizer` centres and scales them. Both accept numpy arrays or torch
tensors, and both are stored with a controller so it rebuilds the same policy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .idm import idm_intent

__all__ = ["IDM_INTENT_KEYS", "TRANSFORMS", "Standardizer", "state_transform"]


def _is_torch(a: Any) -> bool:
    return type(a).__module__.startswith("torch")


TRANSFORMS = ("identity", "car_inv_gap", "car_idm_intent")
IDM_INTENT_KEYS = ("v0", "T", "s0", "a", "b", "max_decel")


def state_transform(name: str, x: Any, params: dict[str, float] | None = None) -> Any:
    """Feature map applied before standardizing.

    "car_inv_gap" maps car states (gap, speed, leader_speed, prev_accel) to
    (gap, 1/gap, speed, leader_speed - speed, prev_accel): with 1/gap in the basis the
    argmin policy can brake ever harder as the gap closes (the nonlinearity IDM gets from its
    (s*/s)^2 term), which a policy linear in the raw gap cannot.

    "car_idm_intent" maps them to (a_IDM(x), speed, leader_speed - speed, prev_accel): with
    IDM's acceleration for the given parameters as a coordinate, the argmin policy of a quadratic
    Q can be IDM itself, IDM smoothed by the driver's jerk aversion, or IDM bent by speed and
    relative-speed terms -- a policy class that contains the calibrated baseline instead of
    competing with it from a near-affine one. The gap enters only through a_IDM: with gap or
    1/gap monomials next to it the projected value iteration diverged on real ring-road data
    (next-state gap monomials leave the patterns' range where IDM is steep).
    """
    if name == "identity":
        return x
    s, v, vl, ap = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    torch_in = _is_torch(x)
    if torch_in:
        import torch
    if name == "car_inv_gap":
        if torch_in:
            return torch.stack([s, 1.0 / torch.clamp(s, min=1.5), v, vl - v, ap], dim=-1)
        return np.stack([s, 1.0 / np.maximum(s, 1.5), v, vl - v, ap], axis=-1)
    if name == "car_idm_intent":
        if not params or set(IDM_INTENT_KEYS) - set(params):
            raise ValueError(f"car_idm_intent needs parameters {IDM_INTENT_KEYS}")
        a = idm_intent(s, v, vl, params)
        if torch_in:
            return torch.stack([a, v, vl - v, ap], dim=-1)
        return np.stack([a, v, vl - v, ap], axis=-1)
    raise ValueError(f"unknown state transform {name!r}; expected one of {TRANSFORMS}")


@dataclass(frozen=True)
class Standardizer:
    """x -> (f(x) - x_mean) / x_scale and u -> u / u_scale, stored with the controller.

    Standardizing keeps monomials O(1) so the least-squares normal matrix is well conditioned
    (raw gaps of 30 m cubed next to accelerations of 0.1 would not be). ``transform`` names an
    optional feature map f applied first (see :func:`state_transform`).
    """

    x_mean: np.ndarray
    x_scale: np.ndarray
    u_scale: np.ndarray
    transform: str = "identity"
    transform_params: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "x_mean": [float(a) for a in self.x_mean],
            "x_scale": [float(a) for a in self.x_scale],
            "u_scale": [float(a) for a in self.u_scale],
            "transform": self.transform,
        }
        if self.transform_params:
            out["transform_params"] = {k: float(v) for k, v in self.transform_params.items()}
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Standardizer:
        tr = str(d.get("transform", "identity"))
        if tr not in TRANSFORMS:
            raise ValueError(f"unknown state transform {tr!r}")
        return cls(
            np.asarray(d["x_mean"], float),
            np.asarray(d["x_scale"], float),
            np.asarray(d["u_scale"], float),
            tr,
            {str(k): float(v) for k, v in d.get("transform_params", {}).items()},
        )

    @classmethod
    def identity(cls, n_x: int, n_u: int) -> Standardizer:
        return cls(np.zeros(n_x), np.ones(n_x), np.ones(n_u))

    @classmethod
    def fit(
        cls,
        x: np.ndarray,
        u_scale: np.ndarray,
        transform: str = "identity",
        transform_params: dict[str, float] | None = None,
    ) -> Standardizer:
        params = dict(transform_params or {})
        f = np.asarray(state_transform(transform, x, params))
        scale = f.std(0) + 0.05 * np.abs(f).mean(0) + 1e-3
        return cls(f.mean(0), scale, u_scale, transform, params)

    def z(self, x: Any) -> Any:
        f = state_transform(self.transform, x, self.transform_params)
        if _is_torch(f):
            import torch

            return (f - torch.as_tensor(self.x_mean, dtype=f.dtype)) / torch.as_tensor(
                self.x_scale, dtype=f.dtype
            )
        return (f - self.x_mean) / self.x_scale

    def v(self, u: Any) -> Any:
        if _is_torch(u):
            import torch

            return u / torch.as_tensor(self.u_scale, dtype=u.dtype)
        return u / self.u_scale

    def u(self, v: Any) -> Any:
        if _is_torch(v):
            import torch

            return v * torch.as_tensor(self.u_scale, dtype=v.dtype)
        return v * self.u_scale
