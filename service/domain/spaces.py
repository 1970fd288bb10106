"""The observation and action spaces of Persona's driving data, in one place.

Minari datasets (:mod:`service.domain.minari_format`) and Gymnasium environments state these
spaces, so a policy trained on one works on the other. They are a contract: a change is a new
dataset version (``-v1``), never an edit.

Observation: a ``Box`` of shape ``(5,)``, float64, in the order of :data:`EGO_OBSERVATION`:

=============  ======================================================================
``speed``      ego speed [m/s]
``gap``        bumper-to-bumper gap to the leader [m]; :data:`NO_LEADER_GAP` without one
``leader_speed``  the leader's speed [m/s]; the ego's own speed without a leader
``has_leader`` 1.0 with a leader, 0.0 without (so a real gap of 250 m stays distinct)
``prev_accel`` acceleration applied over the previous step [m/s²] (0 on the first)
=============  ======================================================================

These are the controllers' state (gap, speed, leader speed, previous acceleration) and what
a session's observation holds (``speed``, ``gap``, ``leader_speed``, ``accel``).

Action: a ``Box`` of shape ``(1,)``, float64: the longitudinal acceleration [m/s²] the ego
applies over the next step. Its bounds are the demonstration format's (every recorded value
fits); an environment still applies the vehicle's limits to what it is asked.

float64 because demonstrations are stored as float64: a round trip through a dataset is exact.
Gymnasium is imported only when a space is built, so the service runs without it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.domain.demo_format import (
    MAX_ABS_ACCEL,
    MAX_GAP,
    MAX_SPEED,
    NEGATIVE_SPEED_TOLERANCE,
)

__all__ = [
    "ACTION",
    "EGO_OBSERVATION",
    "NO_LEADER_GAP",
    "action_space",
    "ego_observation",
    "observation_space",
]

EGO_OBSERVATION = ("speed", "gap", "leader_speed", "has_leader", "prev_accel")
ACTION = ("accel",)
# What the gap reads without a leader: the farthest gap the format holds.
NO_LEADER_GAP = MAX_GAP

OBSERVATION_LOW = np.array(
    [-NEGATIVE_SPEED_TOLERANCE, 0.0, -NEGATIVE_SPEED_TOLERANCE, 0.0, -MAX_ABS_ACCEL]
)
OBSERVATION_HIGH = np.array([MAX_SPEED, MAX_GAP, MAX_SPEED, 1.0, MAX_ABS_ACCEL])
ACTION_LOW = np.array([-MAX_ABS_ACCEL])
ACTION_HIGH = np.array([MAX_ABS_ACCEL])


def observation_space() -> Any:
    """The ego observation ``gymnasium.spaces.Box`` (see the module's table)."""
    from gymnasium.spaces import Box

    return Box(OBSERVATION_LOW, OBSERVATION_HIGH, dtype=np.float64)


def action_space() -> Any:
    """The acceleration ``gymnasium.spaces.Box`` [m/s²]."""
    from gymnasium.spaces import Box

    return Box(ACTION_LOW, ACTION_HIGH, dtype=np.float64)


def ego_observation(
    speed: np.ndarray, gap: np.ndarray, leader_speed: np.ndarray, prev_accel: np.ndarray
) -> np.ndarray:
    """Observations, one row per sample, from arrays (NaN gap: no leader).

    Works on scalars too (``np.atleast_1d``); a session's ``None`` gap is NaN here.
    """
    speed = np.atleast_1d(np.asarray(speed, dtype=np.float64))
    gap = np.atleast_1d(np.asarray(gap, dtype=np.float64))
    leader_speed = np.atleast_1d(np.asarray(leader_speed, dtype=np.float64))
    has_leader = ~np.isnan(gap)
    return np.stack(
        [
            speed,
            np.where(has_leader, gap, NO_LEADER_GAP),
            np.where(has_leader, leader_speed, speed),
            has_leader.astype(np.float64),
            np.atleast_1d(np.asarray(prev_accel, dtype=np.float64)),
        ],
        axis=1,
    )


def split_observation(observations: np.ndarray) -> dict[str, np.ndarray]:
    """The inverse of :func:`ego_observation`: ``speed``, ``gap`` and ``leader_speed``
    columns (NaN gap and leader speed where ``has_leader`` is 0) and ``prev_accel``."""
    obs = np.asarray(observations, dtype=np.float64)
    has_leader = obs[:, 3] > 0.5
    return {
        "speed": obs[:, 0].copy(),
        "gap": np.where(has_leader, obs[:, 1], np.nan),
        "leader_speed": np.where(has_leader, obs[:, 2], np.nan),
        "prev_accel": obs[:, 4].copy(),
    }
