"""``drive()``: hand vehicles of a user's own TraCI or libsumo simulation to a Persona controller.

Call it once per step, before ``simulationStep``::

    import traci
    from persona_client.sumo import drive, load_controller

    controller = load_controller("ctl_....npz")
    traci.start(["sumo", "-c", "my.sumocfg"])
    while traci.simulation.getMinExpectedNumber() > 0:
        drive(traci, ["car_3", "car_7"], controller)
        traci.simulationStep()

Each listed vehicle is driven as a session drives its ego: the controller acts on the gap and
speed of its leader (the nearest vehicle ahead within the session's look-ahead, the gap
bumper to bumper), the speed and the previous acceleration, through its driver's reaction
delay (one :class:`~persona_client.runtime.control.Pilot` per vehicle); the answer is clipped
to the controller's limits and the vehicle's top speed
(:func:`~persona_client.runtime.vehicle.clip_accel`) and applied by setting the next speed with
all of SUMO's checks off. A step the safety envelope
(:func:`~persona_client.runtime.control.would_collide`, the sessions' own) refuses or a NaN
answer is driven by SUMO's own car-following model instead (an intervention). The rules are
:mod:`persona_client.runtime.control`'s, the very code the service's sessions and traffic runs
drive with; this module only keeps each vehicle's state between calls. A vehicle left out of
``vehicle_ids`` goes back to SUMO; one that left the network is forgotten.

Only numpy is needed (``pip install "persona-client[sumo]"``); ``traci`` is whatever module or
connection the caller hands in.
"""

from __future__ import annotations

import math
import os
import weakref
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from .artifact import Controller
from .control import Pilot, leader_ahead, next_speed, set_speed_mode, would_collide
from .vehicle import VehicleLimits, clip_accel

__all__ = ["Fleet", "Step", "drive", "load_controller"]


def load_controller(source: str | os.PathLike[str] | bytes | Controller) -> Controller:
    """A controller from an artifact file (as the service writes it and
    ``Client.download_controller`` returns it), its bytes, or a loaded one; a file that is not
    a controller artifact is a ValueError."""
    if isinstance(source, Controller):
        return source
    if isinstance(source, bytes | bytearray):
        return Controller.from_bytes(bytes(source))
    return Controller.load(source)


@dataclass(frozen=True)
class Step:
    """What :func:`drive` did to one vehicle this step."""

    accel: float
    """The acceleration applied [m/s²] (NaN when SUMO drives the step)."""
    requested: float
    """The controller's answer [m/s²]."""
    intervened: bool
    """SUMO drove the step (safety envelope or a NaN answer)."""


@dataclass
class _Driven:
    pilot: Pilot
    prev_accel: float = 0.0
    last_speed: float | None = None
    manual: bool = False


@dataclass
class Fleet:
    """The vehicles one controller drives in one simulation, with their delay lines."""

    controller: Controller
    vehicles: dict[str, _Driven] = field(default_factory=dict)
    interventions: int = 0

    def step(self, traci: Any, vehicle_ids: Iterable[str]) -> dict[str, Step]:
        veh = traci.vehicle
        dt = float(traci.simulation.getDeltaT())
        present = set(veh.getIDList())
        wanted = [v for v in dict.fromkeys(vehicle_ids) if v in present]
        for vid in set(self.vehicles) - set(wanted):
            if vid in present and self.vehicles[vid].manual:
                set_speed_mode(veh, vid, manual=False)
            del self.vehicles[vid]
        return {vid: self._drive_one(veh, vid, dt) for vid in wanted}

    def _drive_one(self, veh: Any, vid: str, dt: float) -> Step:
        state = self.vehicles.get(vid)
        if state is None:
            state = self.vehicles[vid] = _Driven(Pilot(self.controller, dt))
        speed = float(veh.getSpeed(vid))
        if state.last_speed is not None and not state.manual:
            state.prev_accel = (speed - state.last_speed) / dt  # SUMO drove the last step
        leader = leader_ahead(veh, vid, float(veh.getMinGap(vid)))
        gap = leader_speed = None
        if leader is not None:
            gap, leader_speed = leader[1], float(veh.getSpeed(leader[0]))
        observation = {
            "gap": gap,
            "speed": speed,
            "leader_speed": leader_speed,
            "accel": state.prev_accel,
        }
        requested = state.pilot(observation)
        state.last_speed = speed
        if not math.isfinite(requested) or would_collide(gap, speed, leader_speed, requested, dt):
            self.interventions += 1
            if state.manual:
                set_speed_mode(veh, vid, manual=False)
                state.manual = False
            return Step(math.nan, requested, True)
        limits = VehicleLimits(
            max_accel=self.controller.limits["max_accel"],
            max_decel=self.controller.limits["max_decel"],
            comfortable_decel=min(4.5, self.controller.limits["max_decel"]),
            max_speed=float(veh.getMaxSpeed(vid)),
        )
        applied = clip_accel(requested, speed, dt, limits)
        if not state.manual:
            set_speed_mode(veh, vid, manual=True)
            state.manual = True
        veh.setSpeed(vid, next_speed(speed, applied, dt))
        state.prev_accel = applied
        return Step(applied, requested, False)


# One fleet per (controller, simulation module): drive() keeps the delay lines between calls,
# and forgets them with the controller (Controller compares by value, so it is keyed by id).
_FLEETS: dict[tuple[int, int], Fleet] = {}


def drive(traci: Any, vehicle_ids: Iterable[str], controller: Controller) -> dict[str, Step]:
    """One step of ``controller`` driving ``vehicle_ids`` in the simulation of ``traci`` (the
    ``traci`` or ``libsumo`` module, or a TraCI connection); see the module docstring."""
    if not isinstance(controller, Controller):
        raise TypeError(
            f"drive() needs a Controller, got {type(controller).__name__}: read an artifact "
            "with load_controller(path)"
        )
    key = (id(controller), id(traci))
    fleet = _FLEETS.get(key)
    if fleet is None or fleet.controller is not controller:
        fleet = _FLEETS[key] = Fleet(controller)
        weakref.finalize(controller, _FLEETS.pop, key, None)
    return fleet.step(traci, vehicle_ids)
