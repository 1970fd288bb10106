"""The observation and action spaces of Persona's driving data, defined once.

The Gymnasium environments (:mod:`persona_client.gym`) and the Minari datasets the server
exports state these spaces, so a policy trained in an environment reads a dataset's rows and
the other way round. They are a contract: a change is a new version (``-v1``), never an edit.
numpy only at import; gymnasium is imported when a space is built, so a reader of datasets
(the server's Minari import) works without it.

Ego observation: a ``Box`` of shape ``(5,)``, float64, in the order of :data:`EGO_OBSERVATION`:

================  ===================================================================
``speed``         ego speed [m/s]
``gap``           bumper-to-bumper gap to the leader [m]; :data:`NO_LEADER_GAP` without one
``leader_speed``  the leader's speed [m/s]; the ego's own speed without a leader
``has_leader``    1.0 with a leader, 0.0 without (so a real gap of 250 m stays distinct)
``prev_accel``    acceleration applied over the previous step [m/s²] (0 on the first)
================  ===================================================================

These are the controllers' state (gap, speed, leader speed, previous acceleration), read from
a session's observation (``speed``, ``gap``, ``leader_speed``, ``accel``) or from a
demonstration's rows (row k's state, row k - 1's ``accel``). A gap below 0 (two vehicles
overlapping in a collision) reads 0. The bounds are the demonstration format's: every value a
valid recorded row holds fits the box.

With ``observation="dict"`` the observation is ``{"ego": <the box above>, "nearby": ...}``:
``nearby`` is a ``(NEARBY_CAP, 5)`` float64 box, one row per vehicle within
``NEARBY_RADIUS`` metres of the ego, nearest first, columns :data:`NEARBY_COLUMNS`
(``present`` 1.0 for a vehicle, 0.0 for an empty row; ``dx``, ``dy`` its position relative to
the ego's front bumper in SUMO's x, y [m]; ``speed`` [m/s]; ``lane_index``).

Action: a ``Box`` of shape ``(1,)``, float64: the longitudinal acceleration [m/s²] over the
next step, bounded by the ego's limits (``[-max_decel, max_accel]``; 9 and 3 m/s² by default,
a session's defaults). What is applied is also kept within the ego's top speed and above
standstill.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from persona_client.runtime.vehicle import DEFAULT_LIMITS

if TYPE_CHECKING:
    from gymnasium import spaces

__all__ = [
    "ACTION",
    "EGO_OBSERVATION",
    "EgoLimits",
    "NEARBY_CAP",
    "NEARBY_COLUMNS",
    "NEARBY_RADIUS",
    "NO_LEADER_GAP",
    "action_space",
    "dict_observation",
    "ego_observation",
    "ego_observations",
    "nearby_rows",
    "observation_space",
    "split_observations",
]

EGO_OBSERVATION = ("speed", "gap", "leader_speed", "has_leader", "prev_accel")
ACTION = ("accel",)
NEARBY_COLUMNS = ("present", "dx", "dy", "speed", "lane_index")

# The demonstration format's bounds (the server's demo_format; a test keeps them equal).
NEGATIVE_SPEED_TOLERANCE = 1.0  # m/s
MAX_SPEED = 60.0  # m/s
MAX_ABS_ACCEL = 20.0  # m/s²
MAX_GAP = 10_000.0  # m: a leader 10 km away is no leader
NO_LEADER_GAP = MAX_GAP
# What a session reports around the ego (service.sim.ego: NEARBY_RADIUS, NEARBY_CAP).
NEARBY_RADIUS = 100.0
NEARBY_CAP = 16
MAX_LANES = 16

OBSERVATION_LOW = np.array(
    [-NEGATIVE_SPEED_TOLERANCE, 0.0, -NEGATIVE_SPEED_TOLERANCE, 0.0, -MAX_ABS_ACCEL]
)
OBSERVATION_HIGH = np.array([MAX_SPEED, MAX_GAP, MAX_SPEED, 1.0, MAX_ABS_ACCEL])
NEARBY_LOW = np.array([0.0, -NEARBY_RADIUS, -NEARBY_RADIUS, 0.0, 0.0])
NEARBY_HIGH = np.array([1.0, NEARBY_RADIUS, NEARBY_RADIUS, MAX_SPEED, MAX_LANES - 1.0])


@dataclass(frozen=True)
class EgoLimits:
    """The ego's limits that bound the action (by default a session's:
    :data:`~persona_client.runtime.vehicle.DEFAULT_LIMITS`, the server's own)."""

    max_accel: float = DEFAULT_LIMITS.max_accel
    max_decel: float = DEFAULT_LIMITS.max_decel
    max_speed: float = DEFAULT_LIMITS.max_speed


def observation_space(kind: str = "box") -> spaces.Space[Any]:
    """The ego ``Box`` (``kind="box"``) or the ``Dict`` with the nearby vehicles (``"dict"``)."""
    from gymnasium import spaces

    ego = spaces.Box(OBSERVATION_LOW, OBSERVATION_HIGH, dtype=np.float64)
    if kind == "box":
        return ego
    if kind != "dict":
        raise ValueError(f"observation must be 'box' or 'dict', got {kind!r}")
    low = np.tile(NEARBY_LOW, (NEARBY_CAP, 1))
    high = np.tile(NEARBY_HIGH, (NEARBY_CAP, 1))
    nearby = spaces.Box(low, high, dtype=np.float64)
    return spaces.Dict({"ego": ego, "nearby": nearby})


def action_space(limits: EgoLimits = EgoLimits()) -> spaces.Box:
    """The acceleration ``Box`` [m/s²] within the ego's limits."""
    from gymnasium import spaces

    return spaces.Box(np.array([-limits.max_decel]), np.array([limits.max_accel]), dtype=np.float64)


def ego_observations(speed: Any, gap: Any, leader_speed: Any, prev_accel: Any) -> np.ndarray:
    """Ego observations, one row per sample, from arrays (or scalars); a NaN gap or leader
    speed means no leader. Clipped into the box, as the environments' are."""
    speed = np.atleast_1d(np.asarray(speed, dtype=np.float64))
    gap = np.atleast_1d(np.asarray(gap, dtype=np.float64))
    leader_speed = np.atleast_1d(np.asarray(leader_speed, dtype=np.float64))
    has_leader = ~(np.isnan(gap) | np.isnan(leader_speed))
    rows = np.stack(
        [
            speed,
            np.where(has_leader, gap, NO_LEADER_GAP),
            np.where(has_leader, leader_speed, speed),
            has_leader.astype(np.float64),
            np.broadcast_to(np.asarray(prev_accel, dtype=np.float64), speed.shape),
        ],
        axis=1,
    )
    return np.clip(rows, OBSERVATION_LOW, OBSERVATION_HIGH)


def split_observations(observations: np.ndarray) -> dict[str, np.ndarray]:
    """The inverse of :func:`ego_observations`: ``speed``, ``gap`` and ``leader_speed``
    columns (NaN gap and leader speed where ``has_leader`` is 0) and ``prev_accel``."""
    obs = np.asarray(observations, dtype=np.float64)
    has_leader = obs[:, 3] > 0.5
    return {
        "speed": obs[:, 0].copy(),
        "gap": np.where(has_leader, obs[:, 1], np.nan),
        "leader_speed": np.where(has_leader, obs[:, 2], np.nan),
        "prev_accel": obs[:, 4].copy(),
    }


def ego_observation(obs: Mapping[str, Any]) -> np.ndarray:
    """The ego row of a session's observation (``speed``, ``gap``, ``leader_speed``,
    ``accel``; a None gap or leader speed means no leader)."""
    gap, leader_speed = obs.get("gap"), obs.get("leader_speed")
    row = ego_observations(
        float(obs["speed"]),
        np.nan if gap is None else float(gap),
        np.nan if leader_speed is None else float(leader_speed),
        float(obs.get("accel") or 0.0),
    )
    return row[0]


def nearby_rows(obs: Mapping[str, Any]) -> np.ndarray:
    """The ``nearby`` block of the dict observation (see the module docstring)."""
    rows = np.zeros((NEARBY_CAP, len(NEARBY_COLUMNS)))
    x, y = float(obs.get("x", 0.0)), float(obs.get("y", 0.0))
    for i, vehicle in enumerate(list(obs.get("nearby") or [])[:NEARBY_CAP]):
        rows[i] = (
            1.0,
            float(vehicle["x"]) - x,
            float(vehicle["y"]) - y,
            float(vehicle["speed"]),
            float(vehicle.get("lane_index", 0)),
        )
    return np.clip(rows, NEARBY_LOW, NEARBY_HIGH)


def dict_observation(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    return {"ego": ego_observation(obs), "nearby": nearby_rows(obs)}
