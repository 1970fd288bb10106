"""The ego vehicle's limits and pedal map, from the client's controller runtime
(:mod:`persona_client.runtime.vehicle`, where the pedal map and the limits are documented):
one definition for the service's sessions and traffic runs and for ``drive()`` in a user's own
SUMO."""

from __future__ import annotations

from persona_client.runtime import vehicle as _runtime
from persona_client.runtime.vehicle import *  # noqa: F403 - the one implementation

__all__ = _runtime.__all__
