"""Crash safety held in the outside review; this keeps the part no other suite covered.

A SIGKILL of the server right after it answered 201 to an upload must lose nothing: after a
restart on the same data directory the demonstration is there, with the same sha256, and its
download hashes to it. (Killed job workers are requeued: tests/integration/jobs/
test_jobs_execution.py; no SUMO outlives a killed server: tests/e2e/test_foundation.py.)
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import httpx
import pytest

from tests.conftest import ADMIN_KEY, idm_follower, start_service

pytestmark = pytest.mark.slow


def test_an_upload_answered_201_survives_a_sigkill_of_the_server(tmp_path: Path) -> None:
    data = tmp_path / "data"
    headers = {"Authorization": f"Bearer {ADMIN_KEY}"}
    running = start_service(data, env={"PERSONA_EXECUTOR": "none"})
    try:
        with httpx.Client(base_url=running.url, headers=headers, timeout=30) as http:
            driver = http.post("/v1/drivers", json={"name": "kept"}).json()["id"]
            answer = http.post(
                f"/v1/drivers/{driver}/demonstrations",
                content=idm_follower(400).to_csv(index=False),
                headers={"Content-Type": "text/csv"},
            )
            assert answer.status_code == 201, answer.text
            running.process.kill()  # no shutdown hook runs: only what was committed counts
            running.process.wait(10)
    finally:
        running.stop()
    demo = answer.json()
    again = start_service(data, env={"PERSONA_EXECUTOR": "none"})
    try:
        with httpx.Client(base_url=again.url, headers=headers, timeout=30) as http:
            stored = http.get(f"/v1/demonstrations/{demo['id']}")
            assert stored.status_code == 200
            assert stored.json()["sha256"] == demo["sha256"]
            body = http.get(f"/v1/demonstrations/{demo['id']}/download?format=parquet").content
            assert hashlib.sha256(body).hexdigest() == demo["sha256"]
    finally:
        again.stop()
