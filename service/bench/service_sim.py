"""``persona bench sim``: step rates from bare libsumo up to the web API, in one run.

(a) ``libsumo``: bare libsumo loop on the scenario; (b) ``session``: a Persona
``Simulation`` stepped in-process by its worker code; (c) ``websocket``: a session
stepped lock-step over ``/v1/sessions/{id}/stream`` by the Python client; (d)
``rest``: the same over ``POST /v1/sessions/{id}/step``; (e) ``traci``: SUMO's own
TraCI socket client doing the same calls as (a). The service runs as ``persona
serve`` in a subprocess on 127.0.0.1 with a throw-away data directory.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.bench import sim
from service.bench.local_service import LocalService
from service.bench.sim import EGO_SPEED


def bench_websocket(service: LocalService, scenario: str, steps: int) -> float:
    client = service.client()
    session = client.create_session(scenario, ego={"depart_speed": EGO_SPEED})
    try:
        with client.stream(session.id) as stream:
            for _ in range(20):  # warm the connection
                stream.step(acceleration=0.0)
            t0 = time.perf_counter()
            for _ in range(steps):
                stream.step(acceleration=0.0)
            return steps / (time.perf_counter() - t0)
    finally:
        client.delete_session(session.id)
        client.close()


def bench_rest(service: LocalService, scenario: str, steps: int) -> float:
    client = service.client()
    session = client.create_session(scenario, ego={"depart_speed": EGO_SPEED})
    try:
        for _ in range(20):
            client.step(session.id, acceleration=0.0)
        t0 = time.perf_counter()
        for _ in range(steps):
            client.step(session.id, acceleration=0.0)
        return steps / (time.perf_counter() - t0)
    finally:
        client.delete_session(session.id)
        client.close()


def run(scenario: str = "highway_straight", steps: int = 2000, rounds: int = 3) -> dict[str, Any]:
    """Every loop ``rounds`` times, interleaved (a, b, e, c, d, a, b, ...), so that a drift
    in the machine's speed hits all of them alike; rates are medians over the rounds and
    each ratio is the median of the per-round ratios."""
    samples: dict[str, list[float]] = {
        k: [] for k in ("libsumo", "session", "traci", "websocket", "rest")
    }
    with tempfile.TemporaryDirectory() as tmp, LocalService(Path(tmp)) as service:
        for _ in range(rounds):
            samples["libsumo"].append(sim.bench_libsumo(scenario, steps))
            samples["session"].append(sim.bench_session(scenario, steps))
            samples["traci"].append(sim.bench_traci(scenario, steps))
            samples["websocket"].append(bench_websocket(service, scenario, steps))
            samples["rest"].append(bench_rest(service, scenario, steps))

    def ratio(a: str, b: str) -> float:
        per_round = [x / y for x, y in zip(samples[a], samples[b], strict=True)]
        return round(float(np.median(per_round)), 3)

    return {
        "scenario": scenario,
        "steps": steps,
        "rounds": rounds,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "processor": platform.machine(),
        },
        "steps_per_s": {k: round(float(np.median(v)), 1) for k, v in samples.items()},
        "samples": {k: [round(x, 1) for x in v] for k, v in samples.items()},
        "ratios": {
            "session_vs_libsumo": ratio("session", "libsumo"),
            "websocket_vs_traci": ratio("websocket", "traci"),
            "rest_vs_traci": ratio("rest", "traci"),
        },
        "targets": {"session_vs_libsumo": 0.8, "websocket_vs_traci": 1.0},
    }
