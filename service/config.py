"""Settings: one class, read from the environment with the prefix ``PERSONA_``.

Every field fails fast on a bad value, so a misconfigured service refuses to
start instead of misbehaving later.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def _default_workers() -> int:
    return max(1, os.cpu_count() or 1)


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PERSONA_", extra="ignore")

    data_dir: Path = Field(Path("persona-data"), description="Database, blobs and the local key.")
    database_url: str | None = Field(
        None, description="SQLAlchemy URL; default: SQLite in WAL mode inside data_dir."
    )
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    admin_key: str | None = Field(
        None, description="Admin API key; when unset one is generated into data_dir on first start."
    )
    # How long a working key's account is remembered between requests. A revocation through
    # this process takes effect at once; through another API process on the same database,
    # within this time. 0 looks every request up.
    auth_cache_s: float = Field(2.0, ge=0, le=60)

    # Sessions: each is a SUMO in its own worker process.
    max_sessions: int = Field(8, ge=1, le=256)
    session_idle_timeout_s: float = Field(300.0, gt=0)
    session_startup_timeout_s: float = Field(60.0, gt=0)
    # Per account, so one account cannot take every SUMO (persona recordings count too).
    max_sessions_per_account: int | None = Field(
        None, ge=1, le=256, description="Default: half of max_sessions (at least 1)."
    )
    max_streams_per_account: int = Field(16, ge=1, le=1024)
    # Token buckets per account (rate per second, burst): generous enough that a client
    # stepping flat out never meets them, tight enough that one cannot monopolise the CPUs.
    session_steps_per_s: float = Field(20_000.0, gt=0)
    session_steps_burst: int = Field(50_000, ge=1000)
    session_messages_per_s: float = Field(5_000.0, gt=0)
    session_messages_burst: int = Field(5_000, ge=10)

    # Demonstrations.
    max_upload_bytes: int = Field(64 * 1024 * 1024, ge=1024)
    max_demonstration_rows: int = Field(2_000_000, ge=10)
    # Parsed JSON costs 10-20 times its size in memory, so JSON bodies have a smaller cap;
    # CSV and Parquet carry larger files.
    max_json_upload_bytes: int = Field(16 * 1024 * 1024, ge=1024)
    # Per-account storage quotas, checked before anything is written: one account must not
    # fill the disk or the database for everyone.
    max_account_demonstrations: int = Field(100_000, ge=1)
    max_account_rows: int = Field(100_000_000, ge=10)
    max_account_bytes: int = Field(20 * 1024**3, ge=1024)

    # Jobs.
    executor: Literal["local", "ray", "none"] = Field(
        "local", description="'local' worker processes, 'ray' tasks, or 'none' (API only)."
    )
    workers: int = Field(default_factory=_default_workers, ge=1, le=64)
    ray_address: str | None = None
    lease_seconds: float = Field(30.0, gt=1)
    # A job process heartbeats only once it has started (Python, the kinds' imports, a Ray
    # worker), which can outlast a lease on a busy machine; the lease of a claim covers it.
    worker_startup_seconds: float = Field(
        60.0, gt=0, description="How long a job process may take to send its first heartbeat."
    )
    heartbeat_seconds: float = Field(5.0, gt=0)
    max_attempts: int = Field(3, ge=1, le=20)
    job_timeout_s: float = Field(3600.0, gt=0)
    max_queued_jobs_per_account: int = Field(100, ge=1)
    max_running_jobs_per_account: int = Field(8, ge=1)
    # Queued and running together: what one account may have in flight at once.
    max_active_jobs_per_account: int = Field(20, ge=1)

    # Population models (the ``population`` job kind): the fewest drivers with demonstrations
    # one is trained from; below it the regression has nothing to learn across. At least
    # service.irl.population.MIN_DRIVERS, which the library itself requires.
    population_min_drivers: int = Field(
        5, ge=3, le=1000, description="Fewest drivers with demonstrations a population needs."
    )

    @field_validator("data_dir")
    @classmethod
    def _absolute(cls, value: Path) -> Path:
        return value.expanduser().resolve()

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.heartbeat_seconds >= self.lease_seconds:
            raise ValueError("PERSONA_HEARTBEAT_SECONDS must be shorter than PERSONA_LEASE_SECONDS")
        if self.executor == "ray" and not self.ray_address:
            raise ValueError("PERSONA_EXECUTOR=ray needs PERSONA_RAY_ADDRESS (e.g. 127.0.0.1:6379)")
        return self

    @property
    def sessions_per_account(self) -> int:
        if self.max_sessions_per_account is not None:
            return min(self.max_sessions_per_account, self.max_sessions)
        return max(1, self.max_sessions // 2)

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{self.data_dir / 'persona.db'}"

    @property
    def blob_dir(self) -> Path:
        return self.data_dir / "blobs"

    @property
    def admin_key_file(self) -> Path:
        return self.data_dir / "admin.key"


@lru_cache
def get_settings() -> Settings:
    return Settings()  # fields come from the environment
