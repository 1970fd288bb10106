"""Shared fixtures: small synthetic data and a real service on loopback."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pandas as pd
import pytest

from tests.support import free_port

ADMIN_KEY = "pk_test_admin_key"
POSTGRES_URL = os.environ.get("PERSONA_TEST_POSTGRES_URL")
REQUIRE_ALL = bool(os.environ.get("PERSONA_TEST_REQUIRE_ALL"))


def require(what: str, hint: str) -> None:
    """Skip a test whose server is missing; in CI (everything expected) fail instead."""
    if REQUIRE_ALL:
        pytest.fail(f"{what} is required here: {hint}")
    pytest.skip(f"{what} not available: {hint}")


@contextlib.contextmanager
def fresh_postgres_database() -> Iterator[str]:
    """A new, empty PostgreSQL database for one test, dropped afterwards."""
    import sqlalchemy as sa

    if not POSTGRES_URL:
        require("PostgreSQL", "set PERSONA_TEST_POSTGRES_URL=postgresql+psycopg://user:pw@host/db")
    assert POSTGRES_URL
    name = f"persona_t_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    url = sa.engine.make_url(POSTGRES_URL).set(database=name)
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(
                sa.text(
                    "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"
                ),
                {"n": name},
            )
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest) -> Iterator[str | None]:
    """Each storage-backed suite runs on the embedded SQLite (None: the default URL in
    the data directory) and on PostgreSQL."""
    if request.param == "sqlite":
        yield None
        return
    with fresh_postgres_database() as url:
        yield url


def idm_follower(
    n: int = 600,
    dt: float = 0.1,
    *,
    T: float = 1.5,
    a: float = 1.0,
    b: float = 1.5,
    s0: float = 2.0,
    v0: float = 30.0,
    seed: int = 0,
) -> pd.DataFrame:
    """An IDM follower behind a stop-and-go leader, as a demonstration table."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    vl = np.clip(
        8 + 5 * np.sin(2 * np.pi * t / 40) + rng.normal(0, 0.05, n).cumsum() * 0.02, 0, None
    )
    v, s = np.empty(n), np.empty(n)
    v[0], s[0] = vl[0], s0 + T * vl[0]
    acc = np.zeros(n)
    for k in range(n - 1):
        sstar = s0 + max(0.0, v[k] * T + v[k] * (v[k] - vl[k]) / (2 * np.sqrt(a * b)))
        acc[k] = np.clip(a * (1 - (v[k] / v0) ** 4 - (sstar / max(s[k], 0.1)) ** 2), -9, a)
        v[k + 1] = max(0.0, v[k] + acc[k] * dt)
        s[k + 1] = s[k] + (vl[k] - 0.5 * (v[k] + v[k + 1])) * dt
    acc[-1] = acc[-2]
    return pd.DataFrame({"t": t, "speed": v, "gap": s, "leader_speed": vl, "accel": acc})


@dataclass
class RunningService:
    url: str
    data_dir: Path
    process: subprocess.Popen[bytes]
    log: Path
    admin_key: str = ADMIN_KEY

    def client(self, api_key: str | None = None):  # type: ignore[no-untyped-def]
        from persona_client import Client

        return Client(self.url, api_key=api_key or self.admin_key, timeout=120)

    def stop(self, timeout: float = 20) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)


def start_service(
    data_dir: Path,
    *,
    env: dict[str, str] | None = None,
    port: int | None = None,
    admin_key: str | None = ADMIN_KEY,
    timeout: float = 60,
) -> RunningService:
    """``persona serve`` in a subprocess, as a user starts it; waits for health."""
    port = port or free_port()
    full_env = {
        **os.environ,
        "PERSONA_DATA_DIR": str(data_dir),
        "PERSONA_PORT": str(port),
        "PERSONA_HOST": "127.0.0.1",
        **(env or {}),
    }
    if admin_key:
        full_env["PERSONA_ADMIN_KEY"] = admin_key
    else:
        full_env.pop("PERSONA_ADMIN_KEY", None)
    data_dir.mkdir(parents=True, exist_ok=True)
    log = data_dir / f"service-{port}.log"
    handle = log.open("ab")
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve"],
        env=full_env,
        stdout=handle,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"service exited early:\n{log.read_text()[-4000:]}")
        try:
            if httpx.get(f"{url}/v1/health", timeout=2).status_code == 200:
                return RunningService(url, data_dir, process, log, admin_key or "")
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    process.kill()
    raise RuntimeError(f"service did not become healthy:\n{log.read_text()[-4000:]}")


def db_env(database_url: str | None) -> dict[str, str]:
    return {"PERSONA_DATABASE_URL": database_url} if database_url else {}


@pytest.fixture
def service(tmp_path: Path, database_url: str | None) -> Iterator[RunningService]:
    running = start_service(
        tmp_path / "data", env={"PERSONA_EXECUTOR": "none", **db_env(database_url)}
    )
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture
def app_client(tmp_path: Path, database_url: str | None):  # type: ignore[no-untyped-def]
    """The app in-process (FastAPI TestClient), no job executor: fast API tests."""
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings

    settings = Settings(
        data_dir=tmp_path / "data",
        admin_key=ADMIN_KEY,
        executor="none",
        database_url=database_url,
        max_upload_bytes=200_000,
        max_demonstration_rows=5_000,
    )
    with TestClient(create_app(settings)) as client:
        client.headers["Authorization"] = f"Bearer {ADMIN_KEY}"
        yield client
