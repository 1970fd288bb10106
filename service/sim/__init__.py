"""SUMO-facing side of Persona.

Import map (the API process must never import libsumo):

- :mod:`service.sim.vehicle`, :mod:`service.sim.scenarios`, :mod:`service.sim.vtype`,
  :mod:`service.sim.control`, :mod:`service.sim.traffic_metrics`: pure Python (+ numpy), safe
  anywhere. ``control`` is how a controller drives a SUMO vehicle (controller loading, the delay
  line, the safety envelope, the set-speed rule, the leader look-ahead), shared by sessions and
  traffic runs.
- :mod:`service.sim.worker`, :mod:`service.sim.persona`, :mod:`service.sim.rollout`: API-process
  side; they start worker processes and never import libsumo themselves.
- :mod:`service.sim.simulation` (a session; with :mod:`service.sim.ego`) and
  :mod:`service.sim.traffic` (a traffic run): run *inside* a worker or job process; they load
  libsumo lazily through :mod:`service.sim.sumo`, which also keeps one simulation per process.
"""
