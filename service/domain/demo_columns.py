"""The demonstration format's column names (see :mod:`service.domain.demo_format`)."""

from __future__ import annotations

REQUIRED = ("t", "speed", "gap", "leader_speed")
OPTIONAL = (
    "accel",
    "requested_accel",
    "throttle",
    "brake",
    "steer",
    "lane_index",
    "x",
    "y",
    "pos",
    "episode",
)
CANONICAL_ORDER = REQUIRED + OPTIONAL
MULTI_DRIVER_KEYS = ("driver_id", "episode_id")
KNOWN_COLUMNS = frozenset(CANONICAL_ORDER + MULTI_DRIVER_KEYS)
# An imported driver_id becomes a driver's name: the cap of POST /v1/drivers names.
MAX_KEY_LENGTH = 200
