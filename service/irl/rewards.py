"""Reward (cost) models with named, positive parameters theta.

Parameters live in an unconstrained vector ``raw``; each named parameter maps through a
positive transform (softplus for references, exp for weights), so theta stays admissible for
any optimiser step -- the thesis instead pre-trained a network to emit positive values.

Q-learning is invariant to scaling the cost by a positive constant (the policy argmin is
unchanged), so one weight per model is fixed (R for Van der Pol, the acceleration weight for
cars). That makes fitted weights comparable across drivers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .idm import idm_intent

DTYPE = torch.float64
INTENT_UNITS = {"v0": "m/s", "T": "s", "s0": "m", "a": "m/s^2", "b": "m/s^2", "max_decel": "m/s^2"}


def softplus(x: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.softplus(x)


def inv_softplus(y: float) -> float:
    return float(y + math.log(-math.expm1(-y))) if y < 30 else float(y)


@dataclass(frozen=True)
class ParamSpec:
    name: str
    unit: str
    transform: str  # "exp" | "softplus"
    default: float
    description: str = ""

    def to_value(self, raw: torch.Tensor) -> torch.Tensor:
        return torch.exp(raw) if self.transform == "exp" else softplus(raw)

    def to_raw(self, value: float) -> float:
        return math.log(value) if self.transform == "exp" else inv_softplus(value)


class Reward:
    """Base: ``params`` names theta; ``cost(x, u, raw)`` gives the stage cost per pattern."""

    params: tuple[ParamSpec, ...] = ()
    fixed: dict[str, dict[str, Any]] = {}

    def raw_from_values(self, values: dict[str, float] | None = None) -> torch.Tensor:
        values = values or {}
        unknown = set(values) - {p.name for p in self.params}
        if unknown:
            raise ValueError(f"unknown reward parameters {sorted(unknown)}")
        return torch.tensor(
            [p.to_raw(float(values.get(p.name, p.default))) for p in self.params], dtype=DTYPE
        )

    def values(self, raw: torch.Tensor) -> torch.Tensor:
        return torch.stack([p.to_value(raw[i]) for i, p in enumerate(self.params)])

    def named(self, raw: torch.Tensor) -> dict[str, dict[str, Any]]:
        vals = self.values(raw.detach())
        out = {p.name: {"value": float(vals[i]), "unit": p.unit} for i, p in enumerate(self.params)}
        out.update(self.fixed)
        return out

    def cost(self, x: torch.Tensor, u: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


class RegulationCost(Reward):
    """Thesis cost 1/2 (x'Qx + u'Ru) with diagonal Q learned and R fixed (scale)."""

    def __init__(self, n_x: int = 2, r: float = 100.0, q_default: tuple[float, ...] = (1.0, 1.0)):
        self.params = tuple(
            ParamSpec(f"q{i + 1}", "1", "exp", q_default[i], f"state weight Q[{i},{i}]")
            for i in range(n_x)
        )
        self.r = float(r)
        self.fixed = {"r": {"value": self.r, "unit": "1", "fixed": True}}

    def cost(self, x: torch.Tensor, u: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        q = self.values(raw)
        return 0.5 * ((x * x) @ q + self.r * (u * u).sum(-1))


class CarTrackingReward(Reward):
    """Car-following tracking cost (per step, SI units), references learned per driver:

        c = w_gap e_gap^2 + w_dv (vl - v)^2 + w_v (v - v_free)^2 + u^2 + w_jerk (u - a_prev)^2

    with the desired gap s_des = s0 + T v and e_gap = s - s_des ("linear"), or
    e_gap = s_des (s_des / max(s, 0.5) - 1) ("ratio": equal to the linear error near the
    reference but growing steeply as the gap closes, as a human's unease does -- the
    asymmetry IDM encodes with its (s*/s)^2 term). The acceleration weight is fixed to 1.
    The thesis's regulation cost x'Qx has its minimum at standstill, which is why it drove
    the car's speed to zero; every term here is zero at a steady following state instead.
    """

    def __init__(
        self,
        gap_form: str = "linear",
        v_free_default: float = 20.0,
        free_speed: bool = True,
        intent: dict[str, float] | None = None,
    ) -> None:
        if gap_form not in ("linear", "ratio"):
            raise ValueError("gap_form must be 'linear' or 'ratio'")
        self.gap_form = gap_form
        self.free_speed = free_speed
        # With an intent the comfort term is (u - a_intent(x))^2 instead of u^2: the driver
        # means to accelerate as IDM with these parameters would, and the learned terms say
        # how they trade that against smoothness, speed matching and their own gap reference.
        self.intent = dict(intent) if intent else None
        self.params = (
            ParamSpec("s0", "m", "softplus", 2.0, "standstill gap"),
            ParamSpec("T", "s", "softplus", 1.2, "desired time headway"),
            ParamSpec("v_free", "m/s", "softplus", v_free_default, "desired free-road speed"),
            ParamSpec("w_gap", "1/s^4", "exp", 0.05, "weight of the gap error"),
            ParamSpec("w_dv", "1/s^2", "exp", 0.5, "weight of the relative speed"),
            ParamSpec("w_v", "1/s^2", "exp", 0.01, "weight of the free-speed error"),
            ParamSpec("w_jerk", "1", "exp", 1.0, "weight of the acceleration change per step"),
        )
        self.fixed = {"w_accel": {"value": 1.0, "unit": "1", "fixed": True}}
        if self.intent:
            self.fixed = {
                **self.fixed,
                **{
                    f"intent_{k}": {"value": float(v), "unit": INTENT_UNITS[k], "fixed": True}
                    for k, v in self.intent.items()
                },
            }
        if not free_speed:
            # Without a free-speed term nothing pulls a follower towards a set speed while it
            # is queued behind a slow or stopped leader (the term acts like a constant force
            # at low speed, and a linear policy then creeps into the leader).
            self.params = tuple(p for p in self.params if p.name not in ("v_free", "w_v"))
            self.fixed = {**self.fixed, "w_v": {"value": 0.0, "unit": "1/s^2", "fixed": True}}

    def cost(self, x: torch.Tensor, u: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        if self.free_speed:
            s0, T, vf, wg, wdv, wv, wj = self.values(raw)
        else:
            s0, T, wg, wdv, wj = self.values(raw)
            vf = wv = torch.zeros((), dtype=raw.dtype)
        s, v, vl, ap = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        a = u[..., 0]
        sdes = s0 + T * v
        if self.gap_form == "linear":
            eg = s - sdes
        else:
            eg = sdes * (sdes / torch.clamp(s, min=0.5) - 1.0)
        comfort = a if self.intent is None else a - idm_intent(s, v, vl, self.intent)
        return (
            wg * eg**2 + wdv * (vl - v) ** 2 + wv * (v - vf) ** 2 + comfort**2 + wj * (a - ap) ** 2
        )


class CarRegulationCost(Reward):
    """The thesis's car cost: regulate the states to the origin, c = q_v v^2 + q_a a_prev^2 + u^2.

    Kept to reproduce the thesis's failure: its minimum is standing still, so the learned
    policy brakes to zero speed whatever the driver did (tests/unit/irl/test_failure_mode.py).
    """

    def __init__(self) -> None:
        self.params = (
            ParamSpec("q_v", "1/s^2", "exp", 1.0, "weight of the speed"),
            ParamSpec("q_a", "1", "exp", 1.0, "weight of the previous acceleration"),
        )
        self.fixed = {"w_accel": {"value": 1.0, "unit": "1", "fixed": True}}

    def cost(self, x: torch.Tensor, u: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        qv, qa = self.values(raw)
        return qv * x[..., 1] ** 2 + qa * x[..., 3] ** 2 + u[..., 0] ** 2


def as_numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()
