"""``persona bench sim``: step rates from bare libsumo up to the web API, in one run.

(a) ``libsumo``: bare libsumo loop on the scenario; (b) ``session``: a Persona
``Simulation`` stepped in-process by its worker code; ``session_process``: the same through
its worker process (one pipe round trip a step); (c) ``websocket``: a session stepped
lock-step over ``/v1/sessions/{id}/stream`` by the typed Python client as it comes (one step
a message, the ``binary`` format it negotiates by default); ``websocket_json``: the same in
the service's default ``json`` format (what the web page and a plain WebSocket client get);
``websocket_batch``: ``BATCH`` step commands a message (``SessionStream.steps``), one
observation each, for clients that need not see every observation before the next command;
(d) ``rest``: one step a ``POST /v1/sessions/{id}/step``; (e) ``traci``: SUMO's own TraCI
socket client doing the same calls as (a). The service runs as ``persona serve`` in a
subprocess on 127.0.0.1 with a throw-away data directory.

``cpu_us_per_step``: CPU time per lock-step WebSocket step of the client (this process), the
API process and the session's SUMO worker, per format (Linux ``/proc``; empty elsewhere):
where a step's time goes, independent of how busy the machine is.
"""

from __future__ import annotations

import os
import platform
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.bench import sim
from service.bench.local_service import LocalService
from service.bench.progress import BenchProgress
from service.bench.sim import EGO_SPEED

BATCH = 10  # commands a message in websocket_batch


def _process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def bench_websocket(
    service: LocalService, scenario: str, steps: int, fmt: str = "binary", batch: int = 1
) -> tuple[float, dict[str, float]]:
    """Steps/s over the session's WebSocket, and the CPU µs per step of each process."""
    client = service.client()
    session = client.create_session(scenario, ego={"depart_speed": EGO_SPEED})
    try:
        with client.stream(session.id, format=fmt) as stream:

            def advance() -> None:
                if batch == 1:
                    stream.step(acceleration=0.0)
                else:
                    stream.steps([{"acceleration": 0.0}] * batch)

            for _ in range(20):  # warm the connection
                advance()
            assert service.process is not None  # started by the with statement
            pids = {"api": service.process.pid, "worker": session.pid}
            try:
                before = {"client": _own_cpu_s()} | {k: _process_cpu_s(p) for k, p in pids.items()}
            except (OSError, IndexError, ValueError):
                before = {}
            t0 = time.perf_counter()
            for _ in range(steps // batch):
                advance()
            elapsed = time.perf_counter() - t0
            cpu: dict[str, float] = {}
            if before:
                after = {"client": _own_cpu_s()} | {k: _process_cpu_s(p) for k, p in pids.items()}
                cpu = {k: round((after[k] - before[k]) / steps * 1e6, 1) for k in before}
            return steps // batch * batch / elapsed, cpu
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


def run(
    scenario: str = "highway_straight",
    steps: int = 2000,
    rounds: int = 3,
    progress: bool = False,
) -> dict[str, Any]:
    """Every loop ``rounds`` times, interleaved (a, b, e, c, d, a, b, ...), so that a drift
    in the machine's speed hits all of them alike; rates are medians over the rounds and
    each ratio is the median of the per-round ratios. With ``progress``, each finished round
    and the time left on stderr."""
    report = BenchProgress("round", rounds) if progress else None
    names = ("libsumo", "session", "session_process", "traci", "websocket", "websocket_json")
    samples: dict[str, list[float]] = {k: [] for k in (*names, "websocket_batch", "rest")}
    cpu: dict[str, list[dict[str, float]]] = {"binary": [], "json": []}
    with tempfile.TemporaryDirectory() as tmp, LocalService(Path(tmp)) as service:
        formats = [("websocket", "binary"), ("websocket_json", "json")]
        for i in range(rounds):
            samples["libsumo"].append(sim.bench_libsumo(scenario, steps))
            samples["session"].append(sim.bench_session(scenario, steps))
            samples["session_process"].append(sim.bench_session_process(scenario, steps))
            samples["traci"].append(sim.bench_traci(scenario, steps))
            # each format goes first every other round: the first stream after TraCI's SUMO
            # runs on colder caches, which cost the format that always went first ~5 %
            for name, fmt in formats if i % 2 == 0 else formats[::-1]:
                rate, used = bench_websocket(service, scenario, steps, fmt)
                samples[name].append(rate)
                cpu[fmt].append(used)
            rate, _ = bench_websocket(service, scenario, steps, "binary", batch=BATCH)
            samples["websocket_batch"].append(rate)
            samples["rest"].append(bench_rest(service, scenario, steps))
            if report is not None:
                report.step(f"websocket {samples['websocket'][-1]:.0f} steps/s")

    def ratio(a: str, b: str) -> float:
        per_round = [x / y for x, y in zip(samples[a], samples[b], strict=True)]
        return round(float(np.median(per_round)), 3)

    def median_cpu(rows: list[dict[str, float]]) -> dict[str, float]:
        keys = rows[0].keys() if rows and rows[0] else ()
        return {k: round(float(np.median([r[k] for r in rows])), 1) for k in keys}

    return {
        "scenario": scenario,
        "steps": steps,
        "rounds": rounds,
        "batch": BATCH,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "processor": platform.machine(),
            "loadavg_1m": round(os.getloadavg()[0], 2),
        },
        "steps_per_s": {k: round(float(np.median(v)), 1) for k, v in samples.items()},
        "samples": {k: [round(x, 1) for x in v] for k, v in samples.items()},
        "cpu_us_per_step": {fmt: median_cpu(rows) for fmt, rows in cpu.items()},
        "ratios": {
            "session_vs_libsumo": ratio("session", "libsumo"),
            "session_process_vs_libsumo": ratio("session_process", "libsumo"),
            "websocket_vs_traci": ratio("websocket", "traci"),
            "websocket_vs_libsumo": ratio("websocket", "libsumo"),
            "websocket_json_vs_traci": ratio("websocket_json", "traci"),
            "websocket_batch_vs_libsumo": ratio("websocket_batch", "libsumo"),
            "rest_vs_traci": ratio("rest", "traci"),
        },
        "targets": {
            "session_vs_libsumo": 0.8,
            "websocket_vs_traci": 1.5,
            "websocket_vs_libsumo": 0.5,
            "rest_vs_traci": 0.5,
        },
    }
