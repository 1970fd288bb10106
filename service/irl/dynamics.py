"""Next-state models x_{k+1} = f(x_k, u_k) for the inner ADHDP loop.

* :class:`VanDerPol` - thesis Eq. 33-35 with the control added to the velocity equation, Euler.
* :class:`CarKinematics` - the exact longitudinal kinematics of the ego that the closed-loop
  evaluation (and SUMO's ballistic update) uses: state (gap, speed, leader_speed, prev_accel),
  control = commanded acceleration, clipped to the vehicle limits and to speed >= 0. The
  leader's next speed is not part of the state, so it is held over the step.
* :class:`LearnedDynamics` - the thesis's supervised next-state network: a small torch MLP fitted
  on recorded transitions, predicting the state increment.

All ``step`` methods accept numpy arrays or torch tensors of shape (N, n_x) and (N, n_u).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

CAR_STATES = ("gap", "speed", "leader_speed", "prev_accel")
CAR_STATE_UNITS = ("m", "m/s", "m/s", "m/s^2")


def _is_torch(a: Any) -> bool:
    return type(a).__module__.startswith("torch")


def _clip(a: Any, lo: float, hi: float) -> Any:
    if _is_torch(a):
        import torch

        return torch.clamp(a, min=lo, max=hi)
    return np.clip(a, lo, hi)


def _stack(cols: list[Any]) -> Any:
    if _is_torch(cols[0]):
        import torch

        return torch.stack(cols, dim=-1)
    return np.stack(cols, axis=-1)


@dataclass(frozen=True)
class VanDerPol:
    """dx1/dt = x2, dx2/dt = mu (1 - x1^2) x2 - x1 + u, explicit Euler with step dt.

    The thesis does not state mu or where u enters; mu = 1 and u as a force on the velocity
    equation is the standard controlled oscillator.
    """

    mu: float = 1.0
    dt: float = 0.01
    n_x: int = 2
    n_u: int = 1

    def step(self, x: Any, u: Any) -> Any:
        x1, x2 = x[..., 0], x[..., 1]
        dx2 = self.mu * (1 - x1 * x1) * x2 - x1 + u[..., 0]
        return _stack([x1 + self.dt * x2, x2 + self.dt * dx2])

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "vdp", "mu": self.mu, "dt": self.dt}


@dataclass(frozen=True)
class CarKinematics:
    """Ego longitudinal kinematics behind a leader assumed to keep its speed over one step.

    v' = max(0, v + clip(u, -max_decel, max_accel) dt); gap' = gap + (vl - (v + v')/2) dt;
    vl' = vl; prev_accel' = the acceleration actually realised, (v' - v)/dt (what a jerk
    cost must see when the speed floor binds).
    """

    dt: float = 0.1
    max_accel: float = 3.0
    max_decel: float = 9.0
    n_x: int = 4
    n_u: int = 1

    def step(self, x: Any, u: Any) -> Any:
        s, v, vl = x[..., 0], x[..., 1], x[..., 2]
        a = _clip(u[..., 0], -self.max_decel, self.max_accel)
        vn = v + a * self.dt
        vn = _clip(vn, 0.0, 1e9)
        a_eff = (vn - v) / self.dt
        sn = s + (vl - 0.5 * (v + vn)) * self.dt
        return _stack([sn, vn, vl, a_eff])

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "kinematics",
            "dt": self.dt,
            "max_accel": self.max_accel,
            "max_decel": self.max_decel,
        }


class LearnedDynamics:
    """Supervised next-state model (thesis Sec. 4.3): MLP on standardized (x, u) -> x' - x.

    Used when the plant is not known in closed form (e.g. a SUMO vehicle type with unknown
    actuator lag). The kinematic identities that are exact anyway (leader speed held,
    prev_accel = u) are not learned for the car, only the speed and gap increments.
    """

    def __init__(self, n_x: int, n_u: int, hidden: int = 32, seed: int = 0) -> None:
        import torch

        torch.manual_seed(seed)
        self.n_x, self.n_u = n_x, n_u
        self.net = torch.nn.Sequential(
            torch.nn.Linear(n_x + n_u, hidden),
            torch.nn.Tanh(),
            torch.nn.Linear(hidden, hidden),
            torch.nn.Tanh(),
            torch.nn.Linear(hidden, n_x),
        ).double()
        self.in_mean = np.zeros(n_x + n_u)
        self.in_scale = np.ones(n_x + n_u)
        self.out_scale = np.ones(n_x)

    def fit(
        self,
        x: np.ndarray,
        u: np.ndarray,
        x_next: np.ndarray,
        *,
        epochs: int = 300,
        lr: float = 1e-2,
    ) -> float:
        import torch

        inp = np.concatenate([x, u], axis=1)
        self.in_mean = inp.mean(0)
        self.in_scale = inp.std(0) + 1e-6
        d = x_next - x
        self.out_scale = d.std(0) + 1e-6
        X = torch.as_tensor((inp - self.in_mean) / self.in_scale)
        Y = torch.as_tensor(d / self.out_scale)
        opt = torch.optim.Adam(self.net.parameters(), lr=lr)
        loss = torch.tensor(0.0)
        for _ in range(epochs):
            opt.zero_grad()
            loss = ((self.net(X) - Y) ** 2).mean()
            loss.backward()
            opt.step()
        return float(loss.detach())

    def step(self, x: Any, u: Any) -> Any:
        import torch

        torch_in = _is_torch(x)
        xt = x if torch_in else torch.as_tensor(np.asarray(x, float))
        ut = u if torch_in else torch.as_tensor(np.asarray(u, float))
        inp = (torch.cat([xt, ut], dim=-1) - torch.as_tensor(self.in_mean)) / torch.as_tensor(
            self.in_scale
        )
        out = xt + self.net(inp) * torch.as_tensor(self.out_scale)
        return out if torch_in else out.detach().numpy()

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "learned", "n_x": self.n_x, "n_u": self.n_u}


class LearnedCarDynamics(LearnedDynamics):
    """Learned speed/gap increments; leader speed held and prev_accel = clipped command."""

    def __init__(
        self,
        dt: float,
        hidden: int = 32,
        seed: int = 0,
        max_accel: float = 3.0,
        max_decel: float = 9.0,
    ) -> None:
        super().__init__(4, 1, hidden=hidden, seed=seed)
        self.kin = CarKinematics(dt=dt, max_accel=max_accel, max_decel=max_decel)

    def step(self, x: Any, u: Any) -> Any:
        base = super().step(x, u)
        s, v = base[..., 0], _clip(base[..., 1], 0.0, 1e9)
        a = (v - x[..., 1]) / self.kin.dt
        return _stack([s, v, x[..., 2], a])

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "learned", "dt": self.kin.dt}


def make_car_dynamics(
    kind: str,
    dt: float,
    *,
    max_accel: float = 3.0,
    max_decel: float = 9.0,
    transitions: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    seed: int = 0,
) -> Any:
    """Config-selectable dynamics: "kinematics" (exact) or "learned" (needs transitions)."""
    if kind == "kinematics":
        return CarKinematics(dt=dt, max_accel=max_accel, max_decel=max_decel)
    if kind == "learned":
        if transitions is None:
            raise ValueError("learned dynamics need recorded transitions (x, u, x_next)")
        model = LearnedCarDynamics(dt, seed=seed, max_accel=max_accel, max_decel=max_decel)
        model.fit(*transitions)
        return model
    raise ValueError(f"unknown dynamics {kind!r}; use 'kinematics' or 'learned'")
