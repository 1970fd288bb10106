"""``persona bench sim``: step rates from bare libsumo up to the web API, in one run.

(a) ``libsumo``: bare libsumo loop on the scenario; (b) ``session``: a Persona
``Simulation`` stepped in-process by its worker code; (c) ``websocket``: a session
stepped lock-step over ``/v1/sessions/{id}/stream`` by the Python client; (d)
``rest``: the same over ``POST /v1/sessions/{id}/step``; (e) ``traci``: SUMO's own
TraCI socket client doing the same calls as (a). The service runs as ``persona
serve`` in a subprocess on 127.0.0.1 with a throw-away data directory.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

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


def run(scenario: str = "highway_straight", steps: int = 2000) -> dict[str, Any]:
    rates: dict[str, float] = {
        "libsumo": sim.bench_libsumo(scenario, steps),
        "session": sim.bench_session(scenario, steps),
        "traci": sim.bench_traci(scenario, steps),
    }
    with tempfile.TemporaryDirectory() as tmp, LocalService(Path(tmp)) as service:
        rates["websocket"] = bench_websocket(service, scenario, steps)
        rates["rest"] = bench_rest(service, scenario, steps)
    return {
        "scenario": scenario,
        "steps": steps,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "processor": platform.machine(),
        },
        "steps_per_s": {k: round(v, 1) for k, v in rates.items()},
        "ratios": {
            "session_vs_libsumo": round(rates["session"] / rates["libsumo"], 3),
            "websocket_vs_traci": round(rates["websocket"] / rates["traci"], 3),
            "rest_vs_traci": round(rates["rest"] / rates["traci"], 3),
        },
        "targets": {"session_vs_libsumo": 0.8, "websocket_vs_traci": 1.0},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default="highway_straight")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    print(json.dumps(run(args.scenario, args.steps), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
