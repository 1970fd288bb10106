"""Simulation step-rate benchmark: bare libsumo vs a Persona session vs SUMO's TraCI socket.

``run()`` returns one JSON object (``persona bench sim`` runs its rates next to the
service's, :mod:`service.bench.service_sim`)::

    {"scenario": ..., "steps": n, "repeats": r,
     "steps_per_s": {"libsumo": ..., "session": ..., "session_process": ..., "traci": ...},
     "ratios": {"session_vs_libsumo": ..., "session_process_vs_libsumo": ...}}

- ``libsumo``: a bare loop doing the SUMO calls a session makes per step (set the ego speed,
  step, read speed / leader / lane / position / collisions / nearby vehicles), no bookkeeping.
- ``session``: :class:`service.sim.simulation.Simulation` stepped in this process (clipping,
  observation dict, recording).
- ``session_process``: the same through :class:`service.sim.worker.SessionProcess` (one pipe
  round trip per step), i.e. what the API pays.
- ``traci``: the bare loop over SUMO's TraCI socket protocol (the ``sumo`` binary).

The ``bench_*`` helpers are separate so other benchmarks (websocket, REST) can reuse them. Each
runs SUMO sequentially; libsumo allows one simulation at a time per process, so they are never
interleaved. The ego drives at a constant 15 m/s so it stays on the road for ~3000 steps.
"""

from __future__ import annotations

import contextlib
import io
import time
from typing import Any

__all__ = ["run", "bench_libsumo", "bench_session", "bench_session_process", "bench_traci"]

EGO_SPEED = 15.0


def _ego_speed(scenario: str) -> float:
    """Constant bench speed: 15 m/s, or less where the scenario starts slower (ring: at rest)."""
    from service.sim.scenarios import get_scenario  # noqa: PLC0415

    return min(EGO_SPEED, get_scenario(scenario).ego.depart_speed)


def _bare_loop(ts: Any, scenario: str, steps: int, binary: str) -> float:
    """The per-step SUMO calls of a session on module ``ts`` (libsumo or traci); steps/s."""
    from service.sim.scenarios import get_scenario  # noqa: PLC0415
    from service.sim.simulation import build_sumo_command  # noqa: PLC0415

    info = get_scenario(scenario)
    cmd = build_sumo_command(info, step_length=info.step_length, seed=info.seed, binary=binary)
    # traci prints "Retrying in 1 seconds" while the binary starts; keep --json output clean.
    with contextlib.redirect_stdout(io.StringIO()):
        ts.start(cmd)
    try:
        if info.warmup > 0:
            ts.simulationStep(info.warmup)
        e = info.ego
        ts.vehicle.add(
            "ego",
            e.route_id,
            typeID=e.type,
            departLane=str(e.depart_lane),
            departPos=str(e.depart_pos),
            departSpeed=str(_ego_speed(scenario)),
        )
        while "ego" not in ts.vehicle.getIDList():
            ts.simulationStep()
        ts.vehicle.setSpeedMode("ego", 0)
        c = ts.constants
        ts.vehicle.subscribeContext(
            "ego",
            c.CMD_GET_VEHICLE_VARIABLE,
            100.0,
            [c.VAR_POSITION, c.VAR_SPEED, c.VAR_LANE_INDEX],
        )
        veh, sim = ts.vehicle, ts.simulation
        speed = _ego_speed(scenario)
        t0 = time.perf_counter()
        for _ in range(steps):
            veh.setSpeed("ego", speed)
            ts.simulationStep()
            veh.getSpeed("ego")
            leader = veh.getLeader("ego", 250.0)
            if leader and leader[0]:
                veh.getSpeed(leader[0])
            veh.getLaneID("ego")
            veh.getPosition("ego")
            veh.getLaneIndex("ego")
            veh.getRoadID("ego")
            veh.getLanePosition("ego")
            veh.getAngle("ego")
            sim.getTime()
            sim.getCollidingVehiclesIDList()
            veh.getContextSubscriptionResults("ego")
        return steps / (time.perf_counter() - t0)
    finally:
        ts.close()


def _libsumo() -> Any:
    with contextlib.redirect_stdout(io.StringIO()):  # libsumo's pyarrow warning
        import libsumo  # noqa: PLC0415 - only the benchmark process loads SUMO
    return libsumo


def bench_libsumo(scenario: str = "highway_straight", steps: int = 2000) -> float:
    """Steps per second of a bare libsumo loop (same SUMO calls as a session)."""
    return _bare_loop(_libsumo(), scenario, steps, "sumo")


def bench_traci(scenario: str = "highway_straight", steps: int = 2000) -> float:
    """Steps per second of the same loop over TraCI (socket to the ``sumo`` binary)."""
    import traci  # noqa: PLC0415

    from service.sim.scenarios import find_sumo_binary  # noqa: PLC0415

    return _bare_loop(traci, scenario, steps, find_sumo_binary("sumo"))


def bench_session(scenario: str = "highway_straight", steps: int = 2000) -> float:
    """Steps per second of a Persona ``Simulation`` stepped in this process."""
    from service.sim.simulation import Simulation  # noqa: PLC0415

    with Simulation(scenario, ego={"depart_speed": _ego_speed(scenario)}) as sim:
        t0 = time.perf_counter()
        for k in range(steps):
            if sim.step(acceleration=0.0)["done"]:
                steps = k + 1  # a finished session steps for free: do not count those
                break
        return steps / (time.perf_counter() - t0)


def bench_session_process(scenario: str = "highway_straight", steps: int = 2000) -> float:
    """Steps per second through a ``SessionProcess`` (one pipe round trip per step)."""
    from service.sim.worker import SessionProcess  # noqa: PLC0415

    with SessionProcess.start(scenario, ego={"depart_speed": _ego_speed(scenario)}) as sp:
        t0 = time.perf_counter()
        for k in range(steps):
            if sp.step(acceleration=0.0)["done"]:
                steps = k + 1
                break
        return steps / (time.perf_counter() - t0)


def run(scenario: str = "highway_straight", steps: int = 2000, repeats: int = 3) -> dict[str, Any]:
    """All rates for ``scenario``; see the module docstring for the shape.

    Each rate is the best of ``repeats`` runs, interleaved, so a busy machine (other processes
    on the same cores) disturbs the ratios as little as possible.
    """
    benches = {
        "libsumo": bench_libsumo,
        "session": bench_session,
        "session_process": bench_session_process,
        "traci": bench_traci,
    }
    rates = dict.fromkeys(benches, 0.0)
    for _ in range(max(1, repeats)):
        for name, fn in benches.items():
            rates[name] = max(rates[name], fn(scenario, steps))
    return {
        "scenario": scenario,
        "steps": steps,
        "repeats": repeats,
        "steps_per_s": {k: round(v, 1) for k, v in rates.items()},
        "ratios": {
            "session_vs_libsumo": round(rates["session"] / rates["libsumo"], 3),
            "session_process_vs_libsumo": round(rates["session_process"] / rates["libsumo"], 3),
            "traci_vs_libsumo": round(rates["traci"] / rates["libsumo"], 3),
        },
    }
