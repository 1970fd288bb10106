"""A real Persona service in a subprocess (uvicorn), with helpers to drive it over HTTP.

A subprocess, not a thread: the tests kill it (SIGKILL) and restart it on the same data
directory, and kill its job processes, exactly as production would see it.
"""

from __future__ import annotations

import signal
import uuid
from pathlib import Path
from typing import Any

import httpx

from service.bench.local_service import LoopbackService
from service.bench.synthetic import demo_csv
from tests.support import free_port, pid_alive, process_tree, wait_until  # noqa: F401

ADMIN_KEY = "test-admin-key-for-jobs"
TERMINAL = ("succeeded", "failed", "cancelled")


class Service(LoopbackService):
    """The job suites' service: the local executor with short leases, started through the
    app factory (warnings-only log); ``client(key)`` gives an ``httpx.Client``."""

    def __init__(self, data_dir: Path, **env: str) -> None:
        super().__init__(
            data_dir,
            {
                "PERSONA_EXECUTOR": "local",
                "PERSONA_WORKERS": "2",
                "PERSONA_LEASE_SECONDS": "4",
                "PERSONA_HEARTBEAT_SECONDS": "1",
                "PERSONA_MAX_ATTEMPTS": "3",
                **env,
            },
            admin_key=ADMIN_KEY,
            launcher="uvicorn",
        )

    def start(self, timeout: float = 60) -> Service:
        super().start(timeout)
        return self

    def log(self) -> str:
        return self.log_text()

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30) -> None:
        super().stop(sig, timeout)

    def admin(self) -> httpx.Client:
        return self.client(ADMIN_KEY)

    def client(self, key: str) -> httpx.Client:
        return self.http_client(key)  # type: ignore[no-any-return]


def new_account(service: Service, name: str) -> httpx.Client:
    with service.admin() as admin:
        response = admin.post("/v1/accounts", json={"name": name})
        assert response.status_code == 201, response.text
        key = response.json()["api_key"]
    return service.client(key)


def idm_follower_csv(seconds: float = 60.0, *, dt: float = 0.1, seed: int = 0) -> bytes:
    """An IDM follower behind a noisy sinusoidal leader (t,speed,gap,leader_speed)."""
    return demo_csv(seconds, dt=dt, noise_seed=seed)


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


def past(client: httpx.Client, moment: str, *, seconds: float = 0.0) -> bool:
    """Whether the service's clock (its HTTP ``Date``, whole seconds, so never ahead) is
    more than ``seconds`` past ``moment`` (an ISO time the service gave)."""
    from datetime import datetime, timedelta
    from email.utils import parsedate_to_datetime

    now = parsedate_to_datetime(client.get("/v1/health").headers["date"])
    return now > datetime.fromisoformat(moment) + timedelta(seconds=seconds)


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
