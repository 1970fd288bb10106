"""Synthetic personas: SUMO's own car-following models drive the ego and we record it.

A persona is a car-following model (IDM, Krauss, ACC, ... any SUMO ``carFollowModel``) with
parameters; its recording has the same columns as a client-driven session recording, so it can
be stored as a demonstration and used to test that IRL recovers known behaviour. The work runs in
a :class:`~service.sim.worker.SessionProcess`, so this is callable from any process.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from service.errors import InvalidInput
from service.sim.vtype import CAR_FOLLOW_MODELS
from service.sim.worker import SessionProcess

__all__ = ["record_persona", "PERSONA_MODELS"]

# Models worth offering (all built into SUMO). Parameters are SUMO vType attributes from the
# allow-list in service.sim.vtype; the aliases T (tau), a (accel), b (decel), s0 (minGap),
# v0 (maxSpeed) are accepted too.
PERSONA_MODELS = CAR_FOLLOW_MODELS


def record_persona(
    scenario: str = "leader_replay",
    *,
    model: str = "IDM",
    params: dict[str, Any] | None = None,
    duration: float,
    seed: int = 0,
    step_length: float = 0.1,
    leader_profile: Sequence[float] | None = None,
    ego: dict[str, Any] | None = None,
) -> dict[str, list[Any]]:
    """Let SUMO's ``model`` with ``params`` drive the ego for ``duration`` s; return the recording.

    Example: ``record_persona(model="IDM", params={"tau": 1.0, "accel": 1.5, "decel": 2.0,
    "minGap": 2.0, "maxSpeed": 30}, duration=120)``. ``ego`` adds start overrides (depart_speed,
    gap, ...). The columns are those of :meth:`Simulation.recording`; ``requested_accel``,
    ``throttle`` and ``brake`` are None because nobody pressed a pedal.
    """
    if model not in PERSONA_MODELS:
        known = ", ".join(PERSONA_MODELS)
        raise InvalidInput(f"unknown persona model {model!r}; use one of {known}")
    if not duration > 0:
        raise InvalidInput(f"duration must be positive, got {duration!r}")
    steps = max(1, round(duration / step_length))
    ego_opts = {**(ego or {}), "model": model, "params": dict(params or {}), "autopilot": True}
    with SessionProcess.start(
        scenario,
        seed=seed,
        step_length=step_length,
        ego=ego_opts,
        leader_profile=leader_profile,
    ) as session:
        # One call runs every step inside the worker: no per-step pipe round trip.
        session.call("run", steps=steps)
        return session.recording()
