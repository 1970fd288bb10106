"""The base of every wire model (what goes over HTTP): the service answers with these models
and the client reads its answers into the same ones."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, SerializerFunctionWrapHandler, field_serializer


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid", from_attributes=True)

    @field_serializer("*", mode="wrap", check_fields=False)
    def _utc_times(self, value: Any, handler: SerializerFunctionWrapHandler) -> Any:
        # Every stored time is UTC, but SQLite hands datetimes back naive: without this, the
        # same field carried an offset on PostgreSQL and none on SQLite.
        if isinstance(value, datetime):
            value = value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)
        return handler(value)
