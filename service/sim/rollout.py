"""Closed-loop evaluation of a controller against a recorded leader, in SUMO.

:func:`closed_loop_leader_replay` replays a leader's speed profile in the ``leader_replay``
scenario and lets ``act_fn`` drive the ego from the same initial condition as the recording, so a
learned controller's gaps and speeds can be compared with the human's ("closed_loop": "sumo").

Kinematics (exact, see :mod:`service.sim.simulation`): with applied acceleration a[k] and
dt, ``v[k+1] = v[k] + a[k]*dt`` and positions advance by ``(v[k] + v[k+1])/2 * dt`` (ballistic),
so ``gap[k+1] = gap[k] + dt*((vl[k] + vl[k+1]) - (v[k] + v[k+1]))/2``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from service.errors import InvalidInput
from service.sim.control import Pilot
from service.sim.worker import SessionProcess

__all__ = ["closed_loop_leader_replay", "ActAdapter", "LinearFollower"]


class LinearFollower:
    """A simple picklable baseline: ``a = k_gap*(gap - (s0 + T*v)) + k_rel*(vl - v)``.

    Useful as a smoke-test controller and as a reference for learned ones.
    """

    def __init__(
        self, k_gap: float = 0.3, k_rel: float = 0.8, s0: float = 2.0, T: float = 1.2
    ) -> None:
        self.k_gap, self.k_rel, self.s0, self.T = k_gap, k_rel, s0, T

    def act(self, gap: float, speed: float, leader_speed: float, prev_accel: float) -> float:
        if not math.isfinite(gap):
            return 0.0
        return self.k_gap * (gap - (self.s0 + self.T * speed)) + self.k_rel * (leader_speed - speed)


class ActAdapter:
    """Turns ``act_fn(gap, speed, leader_speed, prev_accel)`` (or an object with ``.act``) into
    the ``act_fn(obs)`` that :meth:`Simulation.step_controlled` calls. Picklable if the wrapped
    callable is, so it travels to the worker process."""

    def __init__(self, act_fn: Any) -> None:
        self.act_fn = act_fn

    def __call__(self, obs: dict[str, Any]) -> float:
        fn = getattr(self.act_fn, "act", self.act_fn)
        gap = obs["gap"] if obs["gap"] is not None else math.nan
        lv = obs["leader_speed"] if obs["leader_speed"] is not None else math.nan
        return float(fn(gap, obs["speed"], lv, obs["accel"]))


def closed_loop_leader_replay(
    act_fn: Callable[[float, float, float, float], float] | Any,
    leader_speed: Sequence[float],
    *,
    v0: float,
    s0: float,
    dt: float,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Drive the ego with ``act_fn`` behind a leader that replays ``leader_speed``.

    ``leader_speed[k]`` is the leader speed at step k (k = 0 is the initial state); the ego starts
    at speed ``v0`` with bumper-to-bumper gap ``s0``. Returns arrays of length
    ``len(leader_speed)``: ``speed``, ``gap``, ``accel`` (applied from k to k+1, clipped to the
    vehicle limits), plus ``leader_speed``, ``t`` and ``collision``. A NaN from ``act_fn`` lets
    SUMO's car-following model drive that step (counted in ``interventions``, a 0-d array).
    """
    profile = [float(v) for v in leader_speed]
    if len(profile) < 2:
        raise InvalidInput("leader_speed needs at least two samples")
    if not (dt > 0 and math.isfinite(v0) and math.isfinite(s0) and v0 >= 0):
        raise InvalidInput("need dt > 0, v0 >= 0 and a finite s0")
    from service.irl.artifact import Controller  # noqa: PLC0415 - numpy only, when used

    # A controller drives with its reaction delay, if it has one, as in a session.
    policy = Pilot(act_fn, dt) if isinstance(act_fn, Controller) else ActAdapter(act_fn)
    with SessionProcess.start(
        "leader_replay",
        seed=seed,
        step_length=dt,
        ego={"depart_speed": float(v0), "gap": float(s0)},
        leader_profile=profile,
    ) as session:
        obs = session.call("step_controlled", act_fn=policy, steps=len(profile))
        rec = session.recording()
    n = len(profile)

    def col(name: str) -> np.ndarray:
        vals = rec[name][:n]
        return np.array([math.nan if v is None else v for v in vals], dtype=float)

    return {
        "t": col("t") - rec["t"][0],
        "speed": col("speed"),
        "gap": col("gap"),
        "accel": col("accel"),
        "leader_speed": col("leader_speed"),
        "collision": np.array(rec["collision"][:n], dtype=bool),
        "interventions": np.array(obs.get("interventions", 0)),
    }
