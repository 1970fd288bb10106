"""Wire models of the jobs API."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from pydantic import Field, field_serializer

from service.wire import Model


def _utc(value: datetime | None) -> str | None:
    if value is None:
        return None
    # SQLite hands back naive datetimes; every stored time is UTC.
    if value.tzinfo is None:
        value = value.replace(tzinfo=UTC)
    return value.isoformat()


class JobWorker(Model):
    host: str | None
    pid: int | None


class JobPublic(Model):
    id: str
    kind: str
    status: str = Field(description="queued | running | succeeded | failed | cancelled")
    driver_id: str | None
    progress: float = Field(description="0..1")
    phase: str
    iteration: int
    loss: float | None
    attempts: int
    max_attempts: int
    cancel_requested: bool
    error: str | None
    request: dict[str, Any]
    result: dict[str, Any] = Field(
        description="train: controller_id, controller (link), metrics, artifacts; "
        "record: demonstration_id, demonstration (link)"
    )
    worker: JobWorker | None
    links: dict[str, str]
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None
    lease_expires_at: datetime | None

    @field_serializer("created_at", "started_at", "finished_at", "heartbeat_at", "lease_expires_at")
    def _times(self, value: datetime | None) -> str | None:
        return _utc(value)


class JobsPublic(Model):
    data: list[JobPublic]
    count: int


class JobEventPublic(Model):
    id: int
    job_id: str
    at: datetime
    kind: str = Field(description="status | progress | log")
    data: dict[str, Any]

    @field_serializer("at")
    def _at(self, value: datetime) -> str | None:
        return _utc(value)
