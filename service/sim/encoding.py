"""Observations on the wire: which keys a client may ask for, and their JSON encoding.

Used in a session's worker process (the observation is encoded once, where it is made) and
by the API to validate a client's ``fields``. Imports neither libsumo nor anything heavy.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import orjson

from service.errors import InvalidInput

__all__ = ["OBSERVATION_FIELDS", "check_fields", "encode_json"]

# The keys of an observation (Simulation.step / observe), in the order they are sent.
OBSERVATION_FIELDS = (
    "t",
    "step",
    "speed",
    "accel",
    "requested_accel",
    "gap",
    "leader_id",
    "leader_speed",
    "lane_index",
    "lane_id",
    "edge_id",
    "pos",
    "x",
    "y",
    "angle",
    "collision",
    "done",
    "nearby",
)


def check_fields(fields: Iterable[str] | None) -> tuple[str, ...] | None:
    """The observation keys a client asked for, validated; None for all of them.

    ``done`` is always sent: a client (and the real-time loop) must know when the episode ends.
    """
    if fields is None:
        return None
    chosen = list(dict.fromkeys(f for f in fields if f))
    unknown = [f for f in chosen if f not in OBSERVATION_FIELDS]
    if unknown:
        # the client's strings, bounded: a URL may carry kilobytes of them
        shown = ", ".join(repr(f[:40]) for f in unknown[:5]) + (", ..." if len(unknown) > 5 else "")
        raise InvalidInput(
            f"fields: unknown observation field(s) {shown}; known: {', '.join(OBSERVATION_FIELDS)}"
        )
    if "done" not in chosen:
        chosen.append("done")
    return tuple(chosen)


def encode_json(result: Any, fields: tuple[str, ...] | None = None) -> bytes:
    """An observation (or a list of them) as JSON, limited to ``fields`` when given.

    The JSON the API has always sent (orjson: a NaN becomes null)."""
    if fields is not None:
        if isinstance(result, list):
            result = [{k: obs.get(k) for k in fields} for obs in result]
        else:
            result = {k: result.get(k) for k in fields}
    return orjson.dumps(result)
