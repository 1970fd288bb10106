"""A session's ego in SUMO: its vehicle type, its insertion (behind a replayed leader) and the
vehicles around it. Runs inside the session's process; ``ts`` is the libsumo module.

How the ego is then driven step by step is :mod:`service.sim.control`'s; the session itself
(:class:`service.sim.simulation.Simulation`) ties the two together.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from service.errors import InvalidInput, SimulationError
from service.sim import vtype
from service.sim.control import set_speed_mode
from service.sim.scenarios import ScenarioInfo
from service.sim.vehicle import VehicleLimits

__all__ = [
    "EGO_ID",
    "EGO_TYPE",
    "NEARBY_CAP",
    "NEARBY_RADIUS",
    "ego_vtype_xml",
    "insert",
    "nearby_vehicles",
    "set_live_params",
]

EGO_ID = "ego"
EGO_TYPE = "persona_ego"
NEARBY_RADIUS = 100.0
NEARBY_CAP = 16
INSERT_WAIT_S = 60.0  # how long a busy insertion spot may keep the ego waiting
DEFAULT_LEADER_GAP_M = 25.0
# Models whose driver imperfection (sigma) SUMO would otherwise randomise.
_SIGMA_MODELS = ("Krauss", "KraussOrig1", "KraussPS", "EIDM", "IDM")


def ego_vtype_xml(limits: VehicleLimits, model: str | None, params: Mapping[str, Any]) -> str:
    """The ego's ``<vType>`` additional file; ``model``/``params`` already checked by
    :func:`vtype.check_model` / :func:`vtype.check_params` (known attributes, bounded numbers)."""
    attrs: dict[str, Any] = {
        "id": EGO_TYPE,
        "vClass": "passenger",
        "length": limits.length,
        "width": limits.width,
        "minGap": limits.min_gap,
        "accel": limits.max_accel,
        "decel": limits.comfortable_decel,
        "emergencyDecel": limits.max_decel,
        "maxSpeed": limits.max_speed,
        "speedFactor": 1.0,  # the desired speed is exactly min(maxSpeed, speed limit)
        "color": "1,0,0",
    }
    if model:
        attrs["carFollowModel"] = model
        if model in _SIGMA_MODELS:
            attrs["sigma"] = 0.0  # deterministic personas unless sigma is asked for
    attrs.update(params)
    if float(attrs["decel"]) > float(attrs["emergencyDecel"]):
        attrs["emergencyDecel"] = attrs["decel"]
    return vtype.vtype_xml(attrs)


def insert(
    ts: Any,
    info: ScenarioInfo,
    opts: Mapping[str, Any],
    *,
    dt: float,
    leader_speed: float,
) -> None:
    """After the warm-up, put the replayed leader (if the scenario has one, at ``leader_speed``)
    and the ego into the network as ``opts`` (the session's ego options) ask, and wait until
    SUMO has inserted them. A refusal of a start value the client chose is bad input
    (:class:`InvalidInput`, 422); a refusal of the scenario's own start is our fault."""
    if info.warmup > 0:
        ts.simulationStep(info.warmup)
    spec = info.ego
    route_id = spec.route_id
    if opts.get("route"):
        route_id = "persona_ego_route"
        ts.route.add(route_id, [str(e) for e in opts["route"]])
    depart_pos = float(opts.get("depart_pos", spec.depart_pos))
    depart_speed = float(opts.get("depart_speed", spec.depart_speed))
    depart_lane = int(opts.get("depart_lane", spec.depart_lane))
    gap = opts.get("gap", spec.gap)
    leader = info.leader
    if leader is not None:
        lpos = depart_pos + float(gap if gap is not None else DEFAULT_LEADER_GAP_M) + leader.length
        ts.vehicle.add(
            leader.id,
            leader.route_id,
            typeID=leader.type,
            departLane="0",
            departPos=repr(lpos),
            departSpeed=repr(leader_speed),
        )
    elif gap is not None and "gap" in opts:
        raise SimulationError(f"scenario {info.name!r} has no leader to keep a gap to")
    chosen = [f"ego.{k}" for k in ("depart_pos", "depart_speed", "depart_lane") if k in opts]
    where = f"depart_speed {depart_speed} m/s, depart_pos {depart_pos} m, lane {depart_lane}"
    refused = InvalidInput if chosen else SimulationError
    fields = " or ".join(chosen) if chosen else "the scenario's start"
    try:
        ts.vehicle.add(
            EGO_ID,
            route_id,
            typeID=EGO_TYPE,
            departLane=str(depart_lane),
            departPos=repr(depart_pos),
            departSpeed=repr(depart_speed),
        )
        # Busy scenarios may block the insertion spot for a few steps; wait (bounded).
        for _ in range(int(INSERT_WAIT_S / dt)):
            ts.simulationStep()
            if EGO_ID in ts.vehicle.getIDList():
                break
            if EGO_ID not in ts.simulation.getPendingVehicles():
                # SUMO dropped it (e.g. depart speed above the speed limit): say so at once.
                raise refused(
                    f"{fields}: SUMO refused to insert the ego into {info.name!r} ({where}); "
                    "the speed may exceed the lane's limit or the position may be off the road"
                )
        else:
            raise refused(
                f"{fields}: the ego could not be inserted into {info.name!r} within 60 s "
                f"({where}); another vehicle is in the way or the speed is too high there"
            )
    except ts.TraCIException as exc:
        raise refused(f"{fields}: SUMO refused the ego's start ({where}): {exc}") from exc
    if leader is not None:
        if leader.id not in ts.vehicle.getIDList():
            raise SimulationError("the replay leader was not inserted")
        set_speed_mode(ts.vehicle, leader.id, manual=True)  # it replays its profile exactly
        ts.vehicle.setLaneChangeMode(leader.id, 0)


def nearby_vehicles(
    context: Mapping[str, Any] | None, constants: Any, x: float, y: float
) -> list[dict[str, Any]]:
    """The other vehicles of the ego's context subscription (within :data:`NEARBY_RADIUS`),
    nearest first, at most :data:`NEARBY_CAP`."""
    nearby = []
    for vid, r in (context or {}).items():
        if vid == EGO_ID:
            continue
        px, py = r[constants.VAR_POSITION]
        nearby.append(
            {
                "id": vid,
                "x": px,
                "y": py,
                "speed": r[constants.VAR_SPEED],
                "lane_index": r[constants.VAR_LANE_INDEX],
                "distance": math.hypot(px - x, py - y),
            }
        )
    if len(nearby) > 1:
        nearby.sort(key=lambda n: n["distance"])
        del nearby[NEARBY_CAP:]
    return nearby


def set_live_params(vehicletype: Any, params: Mapping[str, Any] | None) -> dict[str, float | int]:
    """Change the ego type's car-following parameters that SUMO can change during a run
    (tau, accel, decel, minGap, maxSpeed, sigma; aliases T, a, b, s0, v0); returns the checked
    parameters. Anything else is refused before any is changed."""
    setters = {
        "tau": vehicletype.setTau,
        "accel": vehicletype.setAccel,
        "decel": vehicletype.setDecel,
        "minGap": vehicletype.setMinGap,
        "maxSpeed": vehicletype.setMaxSpeed,
        "sigma": vehicletype.setImperfection,
    }
    try:
        checked = vtype.check_params(params)
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc
    for name in checked:
        if name not in setters:
            raise InvalidInput(f"parameter {name!r} cannot be changed during a session")
    for name, value in checked.items():
        setters[name](EGO_TYPE, float(value))
    return checked
