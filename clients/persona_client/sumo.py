"""Persona controllers in your own SUMO simulation (TraCI or libsumo).

``drive(traci_module, vehicle_ids, controller)`` once per step hands those vehicles to the
controller, with the envelope and delay line of Persona's sessions; ``load_controller(path)``
reads a downloaded artifact. Both come from the server package (the controller runtime lives
there today), found through the ``persona_client.sumo`` entry points.
"""

from __future__ import annotations

from typing import Any

from persona_client._plugins import load_plugin

__all__ = ["drive", "load_controller"]

GROUP = "persona_client.sumo"


def drive(traci: Any, vehicle_ids: Any, controller: Any) -> Any:
    """See :func:`service.sim.drive.drive`."""
    return load_plugin(GROUP, "drive", "service.sim.drive:drive", "drive()")(
        traci, vehicle_ids, controller
    )


def load_controller(source: Any) -> Any:
    """See :func:`service.sim.drive.load_controller`."""
    found = load_plugin(GROUP, "load_controller", "service.sim.drive:load_controller", "drive()")
    return found(source)
