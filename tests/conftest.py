"""Shared fixtures: small synthetic data and a real service on loopback."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from service.bench.local_service import LoopbackService
from service.bench.synthetic import idm_follower_trace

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
    params = {"v0": v0, "T": T, "s0": s0, "a": a, "b": b}
    trace = idm_follower_trace(vl, dt, params, speed0=vl[0], gap0=s0 + T * vl[0])
    return pd.DataFrame(
        {
            "t": t,
            "speed": trace["speed"],
            "gap": trace["gap"],
            "leader_speed": vl,
            "accel": trace["accel"],
        }
    )


class RunningService(LoopbackService):
    """A started ``persona serve``; ``client()`` gives a ``persona_client.Client``."""

    @property
    def log(self) -> Path:
        return self.log_path

    def client(self, api_key: str | None = None):  # type: ignore[no-untyped-def]
        return self.api_client(api_key, timeout=120)


def start_service(
    data_dir: Path,
    *,
    env: dict[str, str] | None = None,
    port: int | None = None,
    admin_key: str | None = ADMIN_KEY,
    timeout: float = 60,
) -> RunningService:
    """``persona serve`` in a subprocess, as a user starts it; waits for health."""
    running = RunningService(data_dir, env, admin_key=admin_key, port=port)
    running.start(timeout)
    return running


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
