"""The ``local`` back end of the client's Gymnasium environments: libsumo in this process.

Found by the client through the ``persona_client.backends`` entry point (the client imports
nothing of the service). One episode is one :class:`~service.sim.simulation.Simulation`, the
same object a session's worker drives, so a local episode and a remote one with the same
scenario and seed are the same episode.

libsumo runs one SUMO per process, so one local environment may be live per process: a second
one is refused with an error that says what to do instead. ``worker=True`` runs the episode's
Simulation in a worker process of its own (:class:`~service.sim.worker.SessionProcess`, as a
session does) at the cost of a pipe round trip per step; then several environments share a
process (``SyncVectorEnv``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from service.errors import SimulationError
from service.sim.scenarios import get_scenario, net_geometry
from service.sim.vehicle import VehicleLimits

__all__ = ["LocalBackend"]

_LIVE: LocalBackend | None = None  # the local back end holding this process's libsumo


class LocalBackend:
    """Episodes of ``scenario`` in libsumo (``worker=False``) or a worker process."""

    def __init__(
        self,
        scenario: str,
        *,
        worker: bool = False,
        step_length: float | None = None,
        ego: dict[str, Any] | None = None,
        leader_profile: Sequence[float] | None = None,
    ) -> None:
        self.info = get_scenario(scenario)  # NotFound, naming the known scenarios
        self.worker = bool(worker)
        self.step_length = float(step_length or self.info.step_length)
        self._ego = dict(ego or {})
        self.limits = VehicleLimits(**dict(self._ego.get("limits") or {})).to_dict()
        self._leader_profile = list(leader_profile) if leader_profile is not None else None
        self._sim: Any = None

    def start(self, seed: int) -> dict[str, Any]:
        global _LIVE
        self._end()
        options: dict[str, Any] = {
            "seed": seed,
            "step_length": self.step_length,
            "ego": self._ego,
            "leader_profile": self._leader_profile,
        }
        if self.worker:
            from service.sim.worker import SessionProcess  # noqa: PLC0415

            self._sim = SessionProcess.start(self.info.name, **options)
            return dict(self._sim.observe())
        if _LIVE is not None and _LIVE is not self and _LIVE._sim is not None:
            raise SimulationError(
                "another local Persona environment is live in this process, and libsumo runs "
                "one SUMO per process: close it, pass worker=True (a SUMO process per "
                "environment), or use persona_client.gym.make_vector_env (AsyncVectorEnv)"
            )
        from service.sim.simulation import Simulation  # noqa: PLC0415 - loads libsumo

        self._sim = Simulation(self.info.name, **options)
        _LIVE = self
        return dict(self._sim.observe())

    def step(self, acceleration: float) -> dict[str, Any]:
        if self._sim is None:
            raise SimulationError("the episode has not started: call reset() first")
        return dict(self._sim.step(acceleration=float(acceleration)))

    def describe(self) -> dict[str, Any]:
        """What ``GET /v1/scenarios/{name}`` answers, from the same functions, with this
        back end's ego limits (a local episode may set its own: ``ego={"limits": ...}``)."""
        public = self.info.to_public()
        public["ego"] = {**public["ego"], "limits": dict(self.limits)}
        return {**public, "geometry": net_geometry(self.info).to_public()}

    def _end(self) -> None:
        global _LIVE
        sim, self._sim = self._sim, None
        if sim is not None:
            sim.close()
        if _LIVE is self:
            _LIVE = None

    def close(self) -> None:
        self._end()
