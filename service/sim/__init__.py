"""SUMO-facing side of Persona.

Import map (the API process must never import libsumo):

- :mod:`service.sim.vehicle`, :mod:`service.sim.scenarios`, :mod:`service.sim.vtype`: pure
  Python, safe anywhere.
- :mod:`service.sim.worker`, :mod:`service.sim.persona`, :mod:`service.sim.rollout`: API-process
  side; they start worker processes and never import libsumo themselves.
- :mod:`service.sim.simulation`: runs *inside* a worker process; imports libsumo lazily.
"""
