"""A real Persona service in a subprocess (uvicorn), with helpers to drive it over HTTP.

A subprocess, not a thread: the tests kill it (SIGKILL) and restart it on the same data
directory, and kill its job processes, exactly as production would see it.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from tests.support import free_port, pid_alive, process_tree, wait_until  # noqa: F401

ADMIN_KEY = "test-admin-key-for-jobs"
TERMINAL = ("succeeded", "failed", "cancelled")


class Service:
    def __init__(self, data_dir: Path, **env: str) -> None:
        self.data_dir = data_dir
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "PERSONA_DATA_DIR": str(data_dir),
            "PERSONA_ADMIN_KEY": ADMIN_KEY,
            "PERSONA_EXECUTOR": "local",
            "PERSONA_WORKERS": "2",
            "PERSONA_LEASE_SECONDS": "4",
            "PERSONA_HEARTBEAT_SECONDS": "1",
            "PERSONA_MAX_ATTEMPTS": "3",
            **env,
        }
        self.process: subprocess.Popen[bytes] | None = None
        self.log_path = data_dir / f"service-{self.port}.log"

    def start(self, timeout: float = 60) -> Service:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "service.app:create_app",
                "--factory",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--log-level",
                "warning",
            ],
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )

        def ready() -> bool:
            assert self.process is not None
            if self.process.poll() is not None:
                raise RuntimeError(f"service exited early; log:\n{self.log()}")
            try:
                return httpx.get(f"{self.url}/v1/health", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_until(ready, timeout)
        return self

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-8000:]

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(sig)
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)

    def admin(self) -> httpx.Client:
        return self.client(ADMIN_KEY)

    def client(self, key: str) -> httpx.Client:
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {key}"}, timeout=30
        )


def new_account(service: Service, name: str) -> httpx.Client:
    with service.admin() as admin:
        response = admin.post("/v1/accounts", json={"name": name})
        assert response.status_code == 201, response.text
        key = response.json()["api_key"]
    return service.client(key)


def idm_follower_csv(seconds: float = 60.0, *, dt: float = 0.1, seed: int = 0) -> bytes:
    """An IDM follower simulated in numpy behind a sinusoidal leader (t,speed,gap,leader_speed)."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / dt))
    v0, time_headway, s0, a_max, b = 30.0, 1.4, 2.0, 1.2, 2.0
    t = np.arange(n) * dt
    leader = 15.0 + 4.0 * np.sin(2 * np.pi * t / 25.0) + rng.normal(0, 0.05, n)
    leader = np.clip(leader, 0.0, None)
    speed = np.empty(n)
    gap = np.empty(n)
    speed[0], gap[0] = 15.0, 25.0
    for k in range(n - 1):
        dv = speed[k] - leader[k]
        s_star = s0 + max(0.0, speed[k] * time_headway + speed[k] * dv / (2 * np.sqrt(a_max * b)))
        accel = a_max * (1 - (speed[k] / v0) ** 4 - (s_star / gap[k]) ** 2)
        accel = float(np.clip(accel, -9.0, 3.0))
        speed[k + 1] = max(0.0, speed[k] + accel * dt)
        gap[k + 1] = gap[k] + (leader[k] - (speed[k] + speed[k + 1]) / 2) * dt
    buffer = io.StringIO()
    buffer.write("t,speed,gap,leader_speed\n")
    for row in zip(t, speed, gap, leader, strict=True):
        buffer.write(",".join(f"{x:.4f}" for x in row) + "\n")
    return buffer.getvalue().encode()


def new_driver_with_demo(client: httpx.Client, seconds: float = 60.0) -> tuple[str, str]:
    # Driver names are unique per account: tests call this several times on one account.
    name = f"test driver {uuid.uuid4().hex[:8]}"
    response = client.post("/v1/drivers", json={"name": name})
    assert response.status_code == 201, response.text
    driver_id = response.json()["id"]
    response = client.post(
        f"/v1/drivers/{driver_id}/demonstrations",
        content=idm_follower_csv(seconds),
        headers={"Content-Type": "text/csv"},
    )
    assert response.status_code == 201, response.text
    return driver_id, response.json()["id"]


def wait_job(
    client: httpx.Client, job_id: str, timeout: float, statuses: tuple[str, ...] = TERMINAL
) -> dict[str, Any]:
    def check() -> dict[str, Any] | None:
        job = client.get(f"/v1/jobs/{job_id}").json()
        return job if job["status"] in statuses else None

    try:
        return wait_until(check, timeout, every=0.2)  # type: ignore[no-any-return]
    except TimeoutError:
        job = client.get(f"/v1/jobs/{job_id}").json()
        raise TimeoutError(f"job {job_id} not in {statuses} after {timeout} s: {job}") from None


def wait_worker(client: httpx.Client, job_id: str, timeout: float = 30) -> dict[str, Any]:
    """Wait until the job runs and its worker process reported its pid."""

    def check() -> dict[str, Any] | None:
        job = client.get(f"/v1/jobs/{job_id}").json()
        assert job["status"] in ("queued", "running"), job
        return job if job["status"] == "running" and job["worker"] else None

    return wait_until(check, timeout, every=0.1)  # type: ignore[no-any-return]


def read_sse(client: httpx.Client, path: str, timeout: float = 60) -> list[tuple[str, dict]]:
    import json

    events: list[tuple[str, dict]] = []
    with client.stream("GET", path, timeout=timeout) as response:
        assert response.status_code == 200, response.read()
        assert response.headers["content-type"].startswith("text/event-stream")
        kind = ""
        for line in response.iter_lines():
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: "):
                events.append((kind, json.loads(line[6:])))
    return events
