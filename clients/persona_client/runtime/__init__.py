"""The controller runtime: what a Persona controller needs at drive time, with numpy alone.

The service trains and serves controllers with this very code (its learning library and its
SUMO sessions import it from here), so a controller downloaded from the service drives in a
user's own simulation exactly as it drives in Persona's:

- :mod:`~persona_client.runtime.artifact` -- the ``persona-controller`` artifact (reader,
  writer) and the policy of every controller kind (argmin of the learned Q-function over its
  basis and standardization, IDM, the IDM-intent blend, behavioural-cloning MLP);
- :mod:`~persona_client.runtime.basis`, :mod:`~persona_client.runtime.standardize`,
  :mod:`~persona_client.runtime.idm`, :mod:`~persona_client.runtime.safety` -- its parts;
- :mod:`~persona_client.runtime.delay` -- the reaction-time delay line;
- :mod:`~persona_client.runtime.control` and :mod:`~persona_client.runtime.vehicle` -- how a
  controller drives a SUMO vehicle (look-ahead, safety envelope, set-speed rule, limits);
- :mod:`~persona_client.runtime.drive` -- ``drive(traci, vehicle_ids, controller)``.

Install with ``pip install "persona-client[sumo]"`` (numpy). Nothing is imported here, so
``import persona_client`` never needs numpy; torch is used only if a tensor is passed in (the
server's training does that).
"""
