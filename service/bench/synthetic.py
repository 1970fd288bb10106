"""Synthetic demonstrations: IDM drivers behind made-up leaders, the one generator the
benchmarks and the test suites share.

Every follower here is driven by the IRL library's own closed loop
(:func:`service.irl.episode.simulate`) with its one IDM (:func:`service.irl.idm.idm_accel`),
so synthetic drivers follow the formula controllers are trained, scored and served with.
"""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np

from service.irl.episode import PolicyFn, delay_steps, simulate
from service.irl.idm import equilibrium_gap, idm_accel

PERSONAS: dict[str, dict[str, float]] = {
    "aggressive": {"v0": 30.0, "T": 0.8, "s0": 2.0, "a": 2.5, "b": 1.5},
    "normal": {"v0": 30.0, "T": 1.5, "s0": 2.0, "a": 1.0, "b": 1.5},
    "cautious": {"v0": 30.0, "T": 2.2, "s0": 2.0, "a": 1.0, "b": 1.0},
}
# The follower of the small demonstration files uploaded by the job suites and benchmarks.
DEMO_IDM = {"v0": 30.0, "T": 1.4, "s0": 2.0, "a": 1.2, "b": 2.0}


def _idm_policy(params: Mapping[str, float], max_decel: float = 9.0) -> PolicyFn:
    p = {k: np.array([float(v)]) for k, v in params.items()}
    return lambda s, v, vl, _previous: idm_accel(s, v, vl, p, max_decel)


def stop_and_go(duration_s: float, dt: float, seed: int, v_max: float = 16.0) -> np.ndarray:
    """Leader speed: random cruise levels (incl. full stops) joined by bounded accelerations."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s / dt))
    v = np.empty(n)
    cur, target, hold = 8.0, 8.0, 0.0
    for k in range(n):
        if hold <= 0:
            target = 0.0 if rng.random() < 0.25 else rng.uniform(3.0, v_max)
            hold = rng.uniform(8.0, 25.0)
        acc = np.clip(target - cur, -1.8 * dt, 1.2 * dt)
        cur = max(cur + acc, 0.0)
        v[k] = cur
        hold -= dt
    return v


def idm_record(
    params: Mapping[str, float],
    leader_speed: np.ndarray,
    dt: float,
    seed: int,
    reaction_delay_s: float = 0.0,
) -> dict[str, np.ndarray]:
    """Numpy IDM follower behind ``leader_speed`` from its equilibrium gap (default recorder),
    acting on what it perceived ``reaction_delay_s`` before (0: the classic IDM).

    Both vehicles move ballistically, as in SUMO. ``seed`` is unused (the numpy recorder is
    deterministic); it keeps the signature of the SUMO recorder.
    """
    v0 = float(leader_speed[0])
    sim = simulate(
        _idm_policy(params),
        leader_speed,
        v0=v0,
        s0=equilibrium_gap(v0, params),
        dt=dt,
        delay=delay_steps(reaction_delay_s, dt),
    )
    n = len(leader_speed)
    return {
        "t": np.arange(n) * dt,
        "speed": sim["speed"][0],
        "gap": sim["gap"][0],
        "leader_speed": leader_speed,
        "accel": sim["accel"][0],
    }


def idm_follower_trace(
    leader_speed: np.ndarray,
    dt: float,
    params: Mapping[str, float],
    *,
    speed0: float,
    gap0: float,
    max_decel: float = 9.0,
) -> dict[str, np.ndarray]:
    """Speed, gap and acceleration of an IDM follower (``params``: v0, T, s0, a, b) that
    starts at ``speed0`` and ``gap0`` behind ``leader_speed`` (one sample per ``dt``).

    The leader is held at its sample over each step, as the reference protocol's script
    integrates; the acceleration is the one the follower realised over the step.
    """
    sim = simulate(
        _idm_policy(params, max_decel),
        leader_speed,
        v0=speed0,
        s0=gap0,
        dt=dt,
        max_decel=max_decel,
        leader_motion="held",
    )
    return {key: sim[key][0] for key in ("speed", "gap", "accel")}


def sinusoid_leader(
    seconds: float, dt: float, *, mean: float, amplitude: float, period_s: float
) -> np.ndarray:
    """A leader swinging smoothly around ``mean`` m/s."""
    t = np.arange(int(round(seconds / dt))) * dt
    return mean + amplitude * np.sin(2 * np.pi * t / period_s)


def demo_csv(seconds: float = 60.0, *, dt: float = 0.1, noise_seed: int | None = None) -> bytes:
    """A small demonstration file (t,speed,gap,leader_speed; 4 decimals): :data:`DEMO_IDM`
    behind a leader at 15 +- 4 m/s (25 s period), with speed noise from ``noise_seed``."""
    leader = sinusoid_leader(seconds, dt, mean=15.0, amplitude=4.0, period_s=25.0)
    if noise_seed is not None:
        leader = np.clip(
            leader + np.random.default_rng(noise_seed).normal(0, 0.05, len(leader)), 0.0, None
        )
    trace = idm_follower_trace(leader, dt, DEMO_IDM, speed0=15.0, gap0=25.0)
    t = np.arange(len(leader)) * dt
    out = io.StringIO()
    out.write("t,speed,gap,leader_speed\n")
    for row in zip(t, trace["speed"], trace["gap"], leader, strict=True):
        out.write(",".join(f"{x:.4f}" for x in row) + "\n")
    return out.getvalue().encode()
