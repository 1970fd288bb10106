"""The client's population methods, sync and async: the bodies they send, the bounds they
check before sending, and the service's answers read into the wire models."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from persona_client import Client, NotFoundError, PersonaError, models
from persona_client import ValidationError as ClientValidationError
from pydantic import ValidationError

from service.domain import populations
from tests.conftest import ADMIN_KEY
from tests.support import AppTransport
from tests.unit.client.test_client import asgi_client
from tests.unit.client.test_models import _sent_bodies


def test_population_requests_are_built_with_the_wire_models() -> None:
    client, sent = _sent_bodies()
    for call in (
        lambda: client.create_population("fleet", ["drv_1", "drv_2"]),
        lambda: client.create_population(),
        lambda: client.train("drv_1", ["dem_1"], population="default"),
    ):
        with pytest.raises(PersonaError):
            call()
    (named_path, named), (all_path, everyone), (train_path, train) = sent
    assert named_path == all_path == "/v1/populations"
    assert named == {"kind": "population", "name": "fleet", "driver_ids": ["drv_1", "drv_2"]}
    assert everyone["driver_ids"] is None and everyone["name"] is None
    assert train_path == "/v1/jobs" and train["population"] == "default"
    with pytest.raises(ValidationError, match="driver_ids"):
        client.create_population(driver_ids=[])
    with pytest.raises(ValidationError, match="printable"):
        client.create_population("bad\x07name")
    with pytest.raises(ValidationError, match="population"):
        client.train("drv_1", ["dem_1"], population="../pop")
    assert len(sent) == 3
    assert models.PopulationRequest().kind == "population"


def test_sync_methods_against_the_app(
    app_client, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(populations, "DEFAULT_FILE", tmp_path / "none.json")
    client = Client("http://test", api_key=ADMIN_KEY, transport=AppTransport(app_client))
    assert client.populations().count == 0
    with pytest.raises(ClientValidationError, match="at least 5 drivers"):
        client.create_population("fleet")
    with pytest.raises(NotFoundError):
        client.population("pop_0123456789abcdef")
    with pytest.raises(NotFoundError):
        client.delete_population("pop_0123456789abcdef")


def test_async_methods_against_the_app(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(populations, "DEFAULT_FILE", tmp_path / "none.json")

    async def scenario() -> None:
        async with asgi_client(tmp_path / "data") as c:
            listed = await c.populations()
            assert isinstance(listed, models.PopulationsPublic) and listed.count == 0
            with pytest.raises(ClientValidationError, match="found 0"):
                await c.create_population()
            with pytest.raises(NotFoundError):
                await c.population_artifact("pop_0123456789abcdef")

    asyncio.run(scenario())
