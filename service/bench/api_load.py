"""``persona bench api``: request rate and latency of the API under concurrent clients.

A ``persona serve`` on loopback (no job executor) answers ``concurrency`` asyncio clients
for ``seconds`` per endpoint; the loop is bounded in time and count. Endpoints: the
health check (no key, no database), an authenticated read (``GET /v1/drivers``), and a
demonstration's metadata (``GET /v1/demonstrations/{id}``).
"""

from __future__ import annotations

import asyncio
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.bench.local_service import BENCH_KEY, LocalService

MAX_REQUESTS = 200_000


async def _load(
    url: str, path: str, *, concurrency: int, seconds: float, auth: bool
) -> dict[str, Any]:
    import httpx

    headers = {"Authorization": f"Bearer {BENCH_KEY}"} if auth else {}
    latencies: list[float] = []
    errors = 0
    deadline = time.perf_counter() + seconds
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(
        base_url=url, headers=headers, limits=limits, timeout=30
    ) as client:

        async def worker() -> None:
            nonlocal errors
            while time.perf_counter() < deadline and len(latencies) < MAX_REQUESTS:
                started = time.perf_counter()
                response = await client.get(path)
                latencies.append(time.perf_counter() - started)
                errors += response.status_code != 200

        started = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        elapsed = time.perf_counter() - started
    ms = np.array(latencies) * 1000
    return {
        "requests": len(latencies),
        "errors": errors,
        "requests_per_s": round(len(latencies) / elapsed, 1),
        "latency_ms": {f"p{q}": round(float(np.percentile(ms, q)), 2) for q in (50, 95, 99)},
    }


def run(concurrency: int = 16, seconds: float = 8.0) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp, LocalService(Path(tmp)) as service:
        client = service.client()
        driver = client.create_driver("load")
        t = np.arange(600) * 0.1
        csv = "t,speed,gap,leader_speed\n" + "\n".join(
            f"{x:.1f},{10 + np.sin(x):.3f},20.0,10.0" for x in t
        )
        demo = client.upload_demonstration(driver.id, csv.encode(), format="csv")
        endpoints = {
            "health": ("/v1/health", False),
            "list_drivers": ("/v1/drivers", True),
            "get_demonstration": (f"/v1/demonstrations/{demo.id}", True),
        }
        results = {
            name: asyncio.run(
                _load(service.url, path, concurrency=concurrency, seconds=seconds, auth=auth)
            )
            for name, (path, auth) in endpoints.items()
        }
    return {
        "bench": "api",
        "concurrency": concurrency,
        "seconds_per_endpoint": seconds,
        "server": "one uvicorn process",
        "cpus": os.cpu_count(),
        "endpoints": results,
    }
