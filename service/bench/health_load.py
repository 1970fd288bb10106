"""``persona bench health``: does one busy client slow everybody else down?

A ``persona serve`` on loopback (no job executor) answers ``GET /v1/health`` (and another
account's ``GET /v1/me``) from a second client while the first one works a session as hard
as it can, in four phases of ``seconds`` each, bounded in time and count:

- ``idle``: nobody else is using the service (the reference);
- ``ws_stream``: one client steps a ``ring_road`` session lock-step over the WebSocket at full
  speed, one step per message;
- ``ws_large_steps``: the same client sends messages of many steps each (the largest a message
  may carry);
- ``rest_burst``: 50 threads POST steps to one session at once, and the latency measured is
  another account's ``/v1/me``.

The target is the hardening issue's: health p99 under 100 ms while a client streams.
"""

from __future__ import annotations

import os
import platform
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from service.bench.local_service import BENCH_KEY, LocalService

MAX_PROBES = 5_000  # per phase
PROBE_PERIOD_S = 0.01
HEALTH_P99_TARGET_MS = 100.0


def _summary(latencies_s: list[float]) -> dict[str, Any]:
    ms = np.asarray(latencies_s) * 1000.0
    return {
        "probes": len(ms),
        "p50_ms": round(float(np.percentile(ms, 50)), 2),
        "p99_ms": round(float(np.percentile(ms, 99)), 2),
        "max_ms": round(float(ms.max()), 2),
    }


def _probe(url: str, path: str, key: str | None, seconds: float) -> list[float]:
    import httpx

    headers = {"Authorization": f"Bearer {key}"} if key else {}
    latencies: list[float] = []
    deadline = time.monotonic() + seconds
    with httpx.Client(base_url=url, headers=headers, timeout=30) as http:
        while time.monotonic() < deadline and len(latencies) < MAX_PROBES:
            started = time.perf_counter()
            answer = http.get(path)
            latencies.append(time.perf_counter() - started)
            if answer.status_code != 200:
                raise RuntimeError(f"GET {path} answered {answer.status_code}: {answer.text}")
            time.sleep(PROBE_PERIOD_S)
    return latencies


def _under_load(load: Callable[[threading.Event], int], probe: Callable[[], list[float]]) -> Any:
    """Run ``load`` in a thread until ``probe`` is done; return (latencies, load steps/s)."""
    stop = threading.Event()
    done: dict[str, int] = {}
    worker = threading.Thread(target=lambda: done.setdefault("steps", load(stop)), daemon=True)
    started = time.perf_counter()
    worker.start()
    time.sleep(0.5)  # let the load reach full speed before measuring
    latencies = probe()
    stop.set()
    worker.join(60)
    return latencies, done.get("steps", 0) / (time.perf_counter() - started)


def run(seconds: float = 10.0, scenario: str = "ring_road") -> dict[str, Any]:
    from persona_client import Client

    phases: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp, LocalService(Path(tmp)) as service:
        admin = Client(service.url, api_key=BENCH_KEY)
        other_key = admin.create_account("bystander").api_key

        def health() -> list[float]:
            return _probe(service.url, "/v1/health", None, seconds)

        def streamer(steps_per_message: int) -> Callable[[threading.Event], int]:
            def load(stop: threading.Event) -> int:
                steps = 0
                with Client(service.url, api_key=BENCH_KEY) as client:
                    while not stop.is_set():  # a new session whenever the scenario ends
                        session = client.create_session(scenario)
                        try:
                            steps += _stream_until_done(client, session.id, steps_per_message, stop)
                        finally:
                            client.delete_session(session.id)
                return steps

            return load

        def rest_burst(stop: threading.Event) -> int:
            with Client(service.url, api_key=BENCH_KEY) as client:
                session = client.create_session(scenario)
                counts = [0] * 50

                def hammer(i: int) -> None:
                    with Client(service.url, api_key=BENCH_KEY) as mine:
                        while not stop.is_set():
                            try:
                                mine.step(session.id, acceleration=0.0)
                                counts[i] += 1
                            except Exception:  # noqa: BLE001 - a 429 is a fair answer
                                time.sleep(0.01)

                threads = [threading.Thread(target=hammer, args=(i,)) for i in range(50)]
                for thread in threads:
                    thread.start()
                for thread in threads:
                    thread.join()
                client.delete_session(session.id)
                return sum(counts)

        phases["idle"] = {**_summary(health()), "load_steps_per_s": 0.0}
        large = _largest_message_steps()
        for name, load in (("ws_stream", streamer(1)), ("ws_large_steps", streamer(large))):
            latencies, rate = _under_load(load, health)
            phases[name] = {**_summary(latencies), "load_steps_per_s": round(rate, 1)}
        phases["ws_large_steps"]["steps_per_message"] = large
        latencies, rate = _under_load(
            rest_burst, lambda: _probe(service.url, "/v1/me", other_key, seconds)
        )
        phases["rest_burst"] = {**_summary(latencies), "load_steps_per_s": round(rate, 1)}
        admin.close()
    worst = max(phases[p]["p99_ms"] for p in ("ws_stream", "ws_large_steps"))
    return {
        "scenario": scenario,
        "seconds_per_phase": seconds,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "phases": phases,
        "health_p99_ms_while_streaming": worst,
        "targets": {"health_p99_ms_while_streaming": HEALTH_P99_TARGET_MS},
        "target_met": worst < HEALTH_P99_TARGET_MS,
    }


def _stream_until_done(client: Any, session_id: str, per_message: int, stop: Any) -> int:
    """Steps actually simulated (the observation's step counter) until ``stop`` or the end."""
    command: dict[str, Any] = {"acceleration": 0.0}
    if per_message > 1:
        command["steps"] = per_message
    first = client.get_session(session_id).observation["step"]
    last = first
    with client.stream(session_id) as stream:
        while not stop.is_set():
            observation = stream.step(**command)
            if "error" in observation:
                raise RuntimeError(f"stream refused: {observation}")
            last = observation["step"]
            if observation.get("done"):
                break
    return int(last - first)


def _largest_message_steps() -> int:
    """The most steps one stream message may carry (the API's own bound)."""
    from persona_client.models import StepCommand

    field = StepCommand.model_fields["steps"]
    for item in field.metadata:
        if hasattr(item, "le"):
            return int(item.le)
    return 1000
