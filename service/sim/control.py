"""How a controller drives a SUMO vehicle: one implementation for sessions and traffic runs.

A session's ego (:mod:`service.sim.simulation`) and the vehicles of a traffic run
(:mod:`service.sim.traffic`) are driven by the rules of the client's controller runtime,
:mod:`persona_client.runtime.control` (the leader look-ahead, the delay line :class:`Pilot`, the
safety envelope :func:`would_collide`, the set-speed rule), re-exported here: the same rules
drive vehicles in a user's own SUMO through ``persona_client.sumo.drive``, with the client
alone installed. What is the server's own is :func:`load_controller`, which turns an uploaded
artifact into a :class:`~persona_client.runtime.artifact.Controller` or a
:class:`~service.errors.SimulationError`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from persona_client.runtime import control as _runtime
from persona_client.runtime.control import *  # noqa: F403 - the one implementation

from service.errors import SimulationError

if TYPE_CHECKING:
    from persona_client.runtime.artifact import Controller

__all__ = [*_runtime.__all__, "load_controller"]


def load_controller(data: bytes) -> Controller:
    """The controller of a serialized artifact; a bad artifact is a :class:`SimulationError`."""
    # The artifact reader loads the policy's numpy code; imported here so a plain session
    # does not load it.
    from persona_client.runtime.artifact import Controller  # noqa: PLC0415

    try:
        return Controller.from_bytes(bytes(data))
    except ValueError as exc:
        raise SimulationError(f"cannot load the controller: {exc}") from exc
