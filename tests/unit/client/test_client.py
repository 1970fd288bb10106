"""The client: its exception tree, swappable transports, sync and async."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import httpx
import persona_client
import pytest
from persona_client import (
    APIError,
    AsyncClient,
    Client,
    NotFoundError,
    PersonaError,
    RateLimitError,
    TransportError,
    ValidationError,
)

from tests.conftest import ADMIN_KEY, idm_follower


def test_all_is_complete_and_importable() -> None:
    for name in persona_client.__all__:
        assert hasattr(persona_client, name), name
    errors = {n for n in persona_client.__all__ if n.endswith("Error")}
    assert errors == {c.__name__ for c in _subclasses(PersonaError)}


def _subclasses(cls: type) -> set[type]:
    found = {cls}
    for sub in cls.__subclasses__():
        found |= _subclasses(sub)
    return found


def test_errors_map_to_the_tree() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        routes = {("GET", "/v1/drivers/missing"): 404, ("GET", "/v1/drivers"): 429}
        status = routes.get((request.method, request.url.path), 422)
        return httpx.Response(status, json={"error": "e", "detail": f"d{status}"})

    client = Client("http://test", api_key="k", transport=httpx.MockTransport(handler))
    with pytest.raises(NotFoundError) as missing:
        client.get_driver("missing")
    assert missing.value.status_code == 404 and missing.value.detail == "d404"
    with pytest.raises(RateLimitError):
        client.list_drivers()
    with pytest.raises(ValidationError) as invalid:
        client.create_driver("x")
    assert isinstance(invalid.value, APIError)


def test_unreachable_service_is_a_transport_error() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused", request=request)

    client = Client("http://test", api_key="k", transport=httpx.MockTransport(handler))
    with pytest.raises(TransportError):
        client.health()


@asynccontextmanager
async def asgi_client(data_dir: Path) -> AsyncIterator[AsyncClient]:
    """An async client of the app in this process (its lifespan running)."""
    from service.app import create_app
    from service.config import Settings

    app = create_app(Settings(data_dir=data_dir, admin_key=ADMIN_KEY, executor="none"))
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with AsyncClient("http://test", api_key=ADMIN_KEY, transport=transport) as c:
            yield c


def test_async_client_over_asgi_transport(tmp_path) -> None:  # type: ignore[no-untyped-def]
    async def scenario() -> None:
        async with asgi_client(tmp_path) as c:
            driver = await c.create_driver("async-alice")
            demo = await c.upload_demonstration(
                driver.id, idm_follower(100).to_csv(index=False).encode(), format="csv"
            )
            assert (await c.list_demonstrations(driver.id)).count == 1
            data = await c.download_demonstration(demo.id)
            assert data.startswith(b"PAR1")
            with pytest.raises(NotFoundError):
                await c.get_driver("drv_missing")

    asyncio.run(scenario())


def test_scenario_gives_the_metadata_and_geometry_sync_and_async(tmp_path: Path) -> None:
    async def scenario() -> dict:
        async with asgi_client(tmp_path) as c:
            with pytest.raises(NotFoundError):
                await c.scenario("moon_base")
            return await c.scenario("ring_road")

    ring = asyncio.run(scenario())
    assert ring["name"] == "ring_road" and ring["geometry"]["lanes"]

    def handler(request: httpx.Request) -> httpx.Response:
        assert (request.method, request.url.path) == ("GET", "/v1/scenarios/ring_road")
        return httpx.Response(200, json=ring)

    client = Client("http://test", api_key="k", transport=httpx.MockTransport(handler))
    assert client.scenario("ring_road") == ring
