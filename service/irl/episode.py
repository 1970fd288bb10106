"""Car-following episodes, the numpy closed loop behind a recorded leader, and the metrics.

The closed loop is SUMO's ballistic update at the data rate: acceleration clipped to the
vehicle limits, speed floored at 0, both vehicles' displacements trapezoidal. The reference
protocol's script (tools/idm_reference.py) holds the leader's speed over each step instead;
``leader_motion="held"`` reproduces it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

# The delay line and the collision filter are part of a controller at drive time: they live in
# the client's controller runtime and are re-exported here for the library's closed loops.
from persona_client.runtime.delay import ObservationDelay, delay_steps
from persona_client.runtime.safety import safety_cap  # noqa: F401

MAX_ACCEL = 3.0
MAX_DECEL = 9.0


@dataclass(frozen=True, kw_only=True)
class Episode:
    """One car-following time series in SI units at a fixed step.

    Attributes (all 1-D float arrays of the same length n >= 3):
        t: time [s], strictly increasing.
        speed: ego speed [m/s]; small negative noise is clipped to 0.
        gap: bumper-to-bumper gap to the leader [m], > 0.
        leader_speed: leader speed [m/s].
        accel: ego acceleration [m/s^2].
        dt: sample step [s] (median of diff(t)).
    """

    t: np.ndarray
    speed: np.ndarray
    gap: np.ndarray
    leader_speed: np.ndarray
    accel: np.ndarray
    dt: float
    name: str = ""
    driver: str = ""
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        cols = {}
        for key in ("t", "speed", "gap", "leader_speed", "accel"):
            arr = np.asarray(getattr(self, key), dtype=float)
            if arr.ndim != 1:
                raise ValueError(f"Episode.{key} must be 1-D; got shape {arr.shape}")
            if not np.isfinite(arr).all():
                bad = int(np.argmin(np.isfinite(arr)))
                raise ValueError(
                    f"Episode.{key} has a non-finite value at row {bad}; "
                    "drop or interpolate missing samples before building an Episode"
                )
            cols[key] = arr
        n = len(cols["t"])
        for key, arr in cols.items():
            if len(arr) != n:
                raise ValueError(f"Episode.{key} has length {len(arr)} but t has {n}")
        if n < 3:
            raise ValueError("an Episode needs at least 3 samples")
        if np.any(np.diff(cols["t"]) <= 0):
            raise ValueError("Episode.t must be strictly increasing; sort by time first")
        if np.any(cols["gap"] <= 0):
            bad = int(np.argmax(cols["gap"] <= 0))
            raise ValueError(
                f"Episode.gap must be > 0 (row {bad} is {cols['gap'][bad]}); "
                "split the episode where the leader is lost"
            )
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError("Episode.dt must be a positive number of seconds")
        cols["speed"] = np.maximum(cols["speed"], 0.0)
        for key, arr in cols.items():
            arr.setflags(write=False)
            object.__setattr__(self, key, arr)
        object.__setattr__(self, "dt", float(self.dt))

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def from_columns(
        cls, columns: Mapping[str, Any], *, name: str = "", driver: str = ""
    ) -> Episode:
        """Build from columns t, speed, gap, leader_speed[, accel]; accel derived if absent."""
        missing = [k for k in ("t", "speed", "gap", "leader_speed") if k not in columns]
        if missing:
            raise ValueError(f"missing columns {missing}; need t, speed, gap, leader_speed")
        t = np.asarray(columns["t"], dtype=float)
        speed = np.maximum(np.asarray(columns["speed"], dtype=float), 0.0)
        if len(t) < 3:
            raise ValueError("an Episode needs at least 3 samples")
        dt = float(np.median(np.diff(t)))
        if "accel" in columns and columns["accel"] is not None:
            accel = np.asarray(columns["accel"], dtype=float)
        else:
            accel = np.gradient(speed, t)
        return cls(
            t=t,
            speed=speed,
            gap=np.asarray(columns["gap"], dtype=float),
            leader_speed=np.asarray(columns["leader_speed"], dtype=float),
            accel=accel,
            dt=dt,
            name=name,
            driver=driver,
        )

    def split(self, fraction: float = 0.7) -> tuple[Episode, Episode]:
        """First int(fraction n) samples and the rest (the protocol's 70/30 split)."""
        if not 0 < fraction < 1:
            raise ValueError("fraction must be in (0, 1)")
        m = int(fraction * len(self))
        if m < 3 or len(self) - m < 3:
            raise ValueError("episode too short to split")
        return self.slice(0, m, "calibration"), self.slice(m, len(self), "validation")

    def slice(self, a: int, b: int, tag: str = "") -> Episode:
        return Episode(
            t=self.t[a:b],
            speed=self.speed[a:b],
            gap=self.gap[a:b],
            leader_speed=self.leader_speed[a:b],
            accel=self.accel[a:b],
            dt=self.dt,
            name=f"{self.name}:{tag}" if tag else self.name,
            driver=self.driver,
        )

    def kinematic_accel(self) -> np.ndarray:
        """(v[k+1]-v[k])/dt: the control the Euler closed loop would need to replay the data."""
        a = np.diff(self.speed) / self.dt
        return np.append(a, a[-1])

    def prev_accel(self) -> np.ndarray:
        a = self.kinematic_accel()
        return np.concatenate([[a[0]], a[:-1]])


def expert_arrays(episodes: Sequence[Episode]) -> tuple[np.ndarray, np.ndarray]:
    """States (gap, speed, leader_speed, prev_accel) and kinematic accelerations, stacked."""
    xs, us = [], []
    for ep in episodes:
        xs.append(np.stack([ep.gap, ep.speed, ep.leader_speed, ep.prev_accel()], axis=1))
        us.append(ep.kinematic_accel()[:, None])
    return np.concatenate(xs), np.concatenate(us)


def restart_points(n: int, dt: float, restarts: int, min_s: float) -> list[int]:
    """Start indices of the closed-loop runs of a calibration objective: 0, then the observed
    states at 1/(restarts+1), 2/(restarts+1), ... of the n samples that leave ``min_s`` seconds."""
    inner = (n * j // (restarts + 1) for j in range(1, restarts + 1))
    return [0] + [q for q in inner if (n - q) * dt >= min_s]


def data_seconds(episodes: Sequence[Episode]) -> float:
    """Seconds of data in ``episodes``."""
    return float(sum(len(ep) * ep.dt for ep in episodes))


def without_block(
    episodes: Sequence[Episode], j: int, blocks: int, min_piece_s: float = 2.0
) -> list[Episode]:
    """``episodes`` without the ``j``-th of ``blocks`` contiguous blocks of each: the pieces
    before and after it, in order, each kept if at least ``min_piece_s`` long (a bag of
    leave-one-block-out bagging, which keeps the drive's order inside every piece)."""
    if not 0 <= j < blocks:
        raise ValueError(f"block {j} of {blocks}")
    pieces = []
    for ep in episodes:
        n = len(ep)
        lo, hi = (j * n) // blocks, ((j + 1) * n) // blocks
        for a, b, tag in ((0, lo, f"bag{j}a"), (hi, n, f"bag{j}b")):
            if b - a >= 3 and (b - a) * ep.dt >= min_piece_s:
                pieces.append(ep.slice(a, b, tag))
    return pieces


def spacing_rmspe(sim_gap: Any, obs_gap: Any) -> float:
    """sqrt(sum (s_sim - s_obs)^2 / sum s_obs^2): the calibration literature's spacing error."""
    s, o = np.asarray(sim_gap, float), np.asarray(obs_gap, float)
    return float(np.sqrt(((s - o) ** 2).sum() / (o**2).sum()))


def speed_rmse(sim_speed: Any, obs_speed: Any) -> float:
    s, o = np.asarray(sim_speed, float), np.asarray(obs_speed, float)
    return float(np.sqrt(((s - o) ** 2).mean()))


PolicyFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
LeaderMotion = Literal["ballistic", "held"]


def leader_step_speeds(leader_speed: Any, motion: LeaderMotion = "ballistic") -> np.ndarray:
    """The leader's mean speed over each step k -> k+1 of a recorded profile (last axis).

    "ballistic": (vl[k] + vl[k+1]) / 2, SUMO's update and the trapezoid that recorded gaps
    follow (the last step, which no output sees, holds the speed); "held": vl[k].
    """
    vl = np.asarray(leader_speed, float)
    if motion == "held":
        return vl
    if motion != "ballistic":
        raise ValueError(f"unknown leader motion {motion!r}; use 'ballistic' or 'held'")
    nxt = np.concatenate([vl[..., 1:], vl[..., -1:]], axis=-1)
    return 0.5 * (vl + nxt)


def simulate(
    policy: PolicyFn,
    leader_speed: np.ndarray,
    *,
    v0: Any,
    s0: Any,
    dt: float,
    a0: Any = 0.0,
    max_accel: float = MAX_ACCEL,
    max_decel: float = MAX_DECEL,
    delay: int = 0,
    leader_motion: LeaderMotion = "ballistic",
) -> dict[str, np.ndarray]:
    """Population closed loop: v0, s0, a0 broadcast to (P,); returns arrays (P, n).

    With ``delay`` > 0 the policy sees the state (gap, speed, leader speed, prev accel) of
    ``delay`` steps before (:class:`ObservationDelay`); the vehicle moves on the current one.
    Both vehicles move ballistically, as in SUMO (``--step-method.ballistic``, the service's
    closed loop) and as recorded gaps integrate: gap' = gap + ((vl + vl')/2 - (v + v')/2) dt.
    ``leader_motion="held"`` holds the leader at vl[k] over the step instead, as the reference
    protocol's script does; that puts the leader half a step behind SUMO's.
    """
    vl = np.asarray(leader_speed, float)
    v = np.atleast_1d(np.asarray(v0, float)).copy()
    s = np.broadcast_to(np.atleast_1d(np.asarray(s0, float)), v.shape).copy()
    ap = np.broadcast_to(np.atleast_1d(np.asarray(a0, float)), v.shape).copy()
    lanes = (len(vl), len(v))
    out = _lanes_loop(
        policy,
        np.broadcast_to(vl[:, None], lanes),
        np.broadcast_to(leader_step_speeds(vl, leader_motion)[:, None], lanes),
        (s, v, ap),
        dt,
        max_accel,
        max_decel,
        delay,
    )
    return {
        k: np.ascontiguousarray(x.T) for k, x in zip(("gap", "speed", "accel"), out, strict=True)
    }


@dataclass(frozen=True)
class RunStart:
    """A closed-loop run behind a recorded leader from an observed state (gap, speed and the
    acceleration just before)."""

    leader_speed: np.ndarray
    gap: float
    speed: float
    prev_accel: float


def simulate_runs(
    policy: PolicyFn,
    runs: Sequence[RunStart],
    population: int,
    *,
    dt: float,
    max_accel: float = MAX_ACCEL,
    max_decel: float = MAX_DECEL,
    delay: int = 0,
) -> list[np.ndarray]:
    """:func:`simulate` of every run with ``population`` lanes each, all in one loop: the gaps
    (population, len(run)) of each run.

    The loop's cost is per step, not per lane, so the runs are lanes of one loop (run-major:
    run r is lanes r * population ... (r + 1) * population - 1, so ``policy`` sees the
    population repeated once per run), padded to the longest; a lane's arithmetic is
    :func:`simulate`'s, and what a run computes after its end is never read.
    """
    longest = max(len(r.leader_speed) for r in runs)

    def per_lane(rows: Sequence[np.ndarray]) -> np.ndarray:
        padded = [np.concatenate([x, np.full(longest - len(x), x[-1])]) for x in rows]
        return np.repeat(np.stack(padded, axis=1), population, axis=1)

    def start(key: str) -> np.ndarray:
        return np.repeat(np.array([getattr(r, key) for r in runs], float), population)

    vl = [np.asarray(r.leader_speed, float) for r in runs]
    args = (
        per_lane(vl),
        per_lane([leader_step_speeds(x) for x in vl]),
        (start("gap"), start("speed"), start("prev_accel")),
        dt,
        max_accel,
        max_decel,
        delay,
    )
    # a policy that carries its numbers may run the whole loop compiled, digit for digit
    compiled = getattr(policy, "closed_loop", None)
    out = None if compiled is None else compiled(*args)
    gaps, _, _ = _lanes_loop(policy, *args) if out is None else out
    return [
        np.ascontiguousarray(gaps[: len(x), i * population : (i + 1) * population].T)
        for i, x in enumerate(vl)
    ]


def _lanes_loop(
    policy: PolicyFn,
    leader: np.ndarray,
    leader_step: np.ndarray,
    state: tuple[np.ndarray, np.ndarray, np.ndarray],
    dt: float,
    max_accel: float,
    max_decel: float,
    delay: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closed loop's steps; ``leader`` and ``leader_step`` (n, lanes): the leader's speed
    and its mean speed over each step, per lane. Returns gap, speed, accel (n, lanes)."""
    s, v, ap = (x.copy() for x in state)
    out_s, out_v, out_a = (np.empty(leader.shape) for _ in range(3))
    perceived = ObservationDelay(delay)
    for k in range(len(leader)):
        out_s[k] = s
        out_v[k] = v
        obs = perceived.delayed((s, v, np.array(leader[k]), ap))
        # min(fmax()) is np.clip's arithmetic without its per-call overhead, and maps a NaN (a
        # policy that broke down) to full braking without a pass of its own
        acc = np.minimum(np.fmax(policy(*obs), -max_decel), max_accel)
        vn = np.maximum(0.0, v + acc * dt)
        acc = (vn - v) / dt
        out_a[k] = acc
        s = s + (leader_step[k] - 0.5 * (v + vn)) * dt
        v = vn
        ap = acc
    return out_s, out_v, out_a


def closed_loop(
    controller: Any,
    leader_speed: np.ndarray,
    *,
    v0: float,
    s0: float,
    dt: float,
    a0: float = 0.0,
) -> dict[str, np.ndarray]:
    """Drive ``controller`` behind a recorded leader from (v0, s0); keys speed, gap, accel.

    a0 is the acceleration the ego had just before the start (state of controllers that model
    the driver's response lag); 0 by default, as the reference protocol only restarts v and s.
    A controller with a reaction delay (``reaction_delay_s``) acts on what it perceived that
    long ago.
    """
    max_a = float(getattr(controller, "limits", {}).get("max_accel", MAX_ACCEL))
    max_b = float(getattr(controller, "limits", {}).get("max_decel", MAX_DECEL))
    res = simulate(
        controller.act_batch,
        leader_speed,
        v0=v0,
        s0=s0,
        dt=dt,
        a0=a0,
        max_accel=max_a,
        max_decel=max_b,
        delay=delay_steps(getattr(controller, "reaction_delay_s", 0.0), dt),
    )
    return {k: v[0] for k, v in res.items()}
