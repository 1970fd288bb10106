"""Persona controllers in your own SUMO simulation (TraCI or libsumo), with the client alone.

``drive(traci_module, vehicle_ids, controller)`` once per step hands those vehicles to the
controller, with the envelope and delay line of Persona's sessions; ``load_controller(path)``
reads an artifact as ``Client.download_controller`` returns it. Both are the client's controller
runtime (:mod:`persona_client.runtime`), which needs numpy: ``pip install
"persona-client[sumo]"``.
"""

from __future__ import annotations

try:
    from persona_client.runtime.artifact import Controller
    from persona_client.runtime.drive import Fleet, Step, drive, load_controller
except ModuleNotFoundError as exc:  # pragma: no cover - only without numpy
    if exc.name != "numpy":
        raise
    raise ModuleNotFoundError(
        'persona_client.sumo needs numpy: pip install "persona-client[sumo]"', name="numpy"
    ) from exc

__all__ = ["Controller", "Fleet", "Step", "drive", "load_controller"]
