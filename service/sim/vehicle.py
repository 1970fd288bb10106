"""The ego vehicle's limits and pedal map, from the client's controller runtime
(:mod:`persona_client.runtime.vehicle`, where the pedal map and the limits are documented):
one definition for the service's sessions and traffic runs and for ``drive()`` in a user's own
SUMO."""

from __future__ import annotations

from persona_client.runtime.vehicle import (
    DEFAULT_LIMITS,
    VehicleLimits,
    accel_to_pedals,
    clip_accel,
    pedals_to_accel,
)

__all__ = ["VehicleLimits", "DEFAULT_LIMITS", "pedals_to_accel", "accel_to_pedals", "clip_accel"]
