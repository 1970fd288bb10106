"""Sync and async clients. Both send the operations of :mod:`persona_client._ops`;
only their I/O differs. The transport can be swapped (``httpx.ASGITransport(app=app)``
in tests, ``httpx.MockTransport`` for offline code)."""

from __future__ import annotations

import json
import os
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from typing import Any

import httpx
import orjson

from persona_client import _ops as ops
from persona_client.errors import PersonaError, TransportError, error_for
from service.domain import schemas as s

DEFAULT_URL = "http://127.0.0.1:8000"
TERMINAL_JOB_STATES = frozenset({"succeeded", "failed", "cancelled"})


def default_api_key(data_dir: str | Path | None = None) -> str | None:
    """``PERSONA_API_KEY``, else the admin key that a local ``persona serve`` wrote."""
    key = os.environ.get("PERSONA_API_KEY") or os.environ.get("PERSONA_ADMIN_KEY")
    if key:
        return key
    directory = Path(data_dir or os.environ.get("PERSONA_DATA_DIR", "persona-data"))
    key_file = directory.expanduser() / "admin.key"
    if key_file.is_file():
        return key_file.read_text().strip() or None
    return None


def _headers(api_key: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {api_key}"} if api_key else {}


def _answer(op: ops.Op, response: httpx.Response) -> Any:
    if response.status_code >= 400:
        try:
            body = response.json()
        except ValueError:
            body = response.text
        raise error_for(response.status_code, body)
    if op.raw:
        return response.content
    if response.status_code == 204 or not response.content:
        return None
    return op.read(response.json())


def _ws_url(base_url: str, path: str) -> str:
    return base_url.replace("https://", "wss://").replace("http://", "ws://").rstrip("/") + path


class Client:
    """Synchronous client. ``Client(base_url, api_key, transport=...)``."""

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        api_key: str | None = None,
        *,
        timeout: float = 60.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key if api_key is not None else default_api_key()
        self._http = httpx.Client(
            base_url=self.base_url,
            headers=_headers(self.api_key),
            timeout=timeout,
            transport=transport,
        )
        self._custom_transport = transport is not None

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def _send(self, op: ops.Op) -> Any:
        try:
            response = self._http.request(**op.request_kwargs())
        except httpx.TransportError as exc:
            raise TransportError(f"{op.method} {self.base_url}{op.path}: {exc}") from exc
        return _answer(op, response)

    def health(self) -> dict[str, Any]:
        return self._send(ops.health())  # type: ignore[no-any-return]

    def me(self) -> s.WhoAmI:
        return self._send(ops.me())  # type: ignore[no-any-return]

    def create_account(self, name: str) -> s.AccountCreated:
        return self._send(ops.create_account(name))  # type: ignore[no-any-return]

    def list_keys(self, account_id: str | None = None) -> s.ApiKeysPublic:
        """Your keys; with ``account_id``, that account's (admin)."""
        return self._send(ops.list_keys(account_id))  # type: ignore[no-any-return]

    def create_key(self, account_id: str | None = None) -> s.ApiKeyCreated:
        """A new key (shown once) for you; with ``account_id``, for that account (admin)."""
        return self._send(ops.create_key(account_id))  # type: ignore[no-any-return]

    def revoke_key(self, key_id: str) -> None:
        """Revoke a key: it answers 401 from its next request."""
        return self._send(ops.revoke_key(key_id))  # type: ignore[no-any-return]

    def list_scenarios(self) -> s.ScenariosPublic:
        return self._send(ops.list_scenarios())  # type: ignore[no-any-return]

    def create_driver(self, name: str, description: str = "") -> s.DriverPublic:
        return self._send(ops.create_driver(name, description))  # type: ignore[no-any-return]

    def list_drivers(self, offset: int = 0, limit: int = 100) -> s.DriversPublic:
        return self._send(ops.list_drivers(offset, limit))  # type: ignore[no-any-return]

    def get_driver(self, driver_id: str) -> s.DriverPublic:
        return self._send(ops.get_driver(driver_id))  # type: ignore[no-any-return]

    def delete_driver(self, driver_id: str) -> None:
        return self._send(ops.delete_driver(driver_id))  # type: ignore[no-any-return]

    def upload_demonstration(
        self, driver_id: str, data: bytes | str | Path, *, format: str | None = None, name: str = ""
    ) -> s.DemonstrationPublic:
        return self._send(ops.upload_demonstration(driver_id, data, format=format, name=name))  # type: ignore[no-any-return]

    def import_demonstrations(
        self, data: bytes | str | Path, *, format: str | None = None
    ) -> s.ImportResult:
        return self._send(ops.import_demonstrations(data, format=format))  # type: ignore[no-any-return]

    def record_persona(self, driver_id: str, **options: Any) -> s.DemonstrationPublic:
        return self._send(ops.record_persona(driver_id, **options))  # type: ignore[no-any-return]

    def list_demonstrations(
        self, driver_id: str | None = None, offset: int = 0, limit: int = 100
    ) -> s.DemonstrationsPublic:
        return self._send(ops.list_demonstrations(driver_id, offset, limit))  # type: ignore[no-any-return]

    def get_demonstration(self, demo_id: str) -> s.DemonstrationPublic:
        return self._send(ops.get_demonstration(demo_id))  # type: ignore[no-any-return]

    def download_demonstration(self, demo_id: str, format: str = "parquet") -> bytes:
        return self._send(ops.download_demonstration(demo_id, format))  # type: ignore[no-any-return]

    def delete_demonstration(self, demo_id: str) -> None:
        return self._send(ops.delete_demonstration(demo_id))  # type: ignore[no-any-return]

    def create_session(self, scenario: str, **options: Any) -> s.SessionPublic:
        return self._send(ops.create_session(scenario, **options))  # type: ignore[no-any-return]

    def list_sessions(self) -> s.SessionsPublic:
        return self._send(ops.list_sessions())  # type: ignore[no-any-return]

    def get_session(self, session_id: str) -> s.SessionPublic:
        return self._send(ops.get_session(session_id))  # type: ignore[no-any-return]

    def delete_session(self, session_id: str) -> None:
        return self._send(ops.delete_session(session_id))  # type: ignore[no-any-return]

    def step(self, session_id: str, **command: Any) -> dict[str, Any]:
        return self._send(ops.step(session_id, **command))  # type: ignore[no-any-return]

    def save_session_demonstration(
        self, session_id: str, driver_id: str, name: str = ""
    ) -> s.DemonstrationPublic:
        return self._send(ops.save_session_demonstration(session_id, driver_id, name))  # type: ignore[no-any-return]

    def create_job(
        self, body: dict[str, Any], idempotency_key: str | None = None
    ) -> dict[str, Any]:
        return self._send(ops.create_job(body, idempotency_key))  # type: ignore[no-any-return]

    def get_job(self, job_id: str) -> dict[str, Any]:
        return self._send(ops.get_job(job_id))  # type: ignore[no-any-return]

    def list_jobs(self, **filters: Any) -> dict[str, Any]:
        return self._send(ops.list_jobs(**filters))  # type: ignore[no-any-return]

    def cancel_job(self, job_id: str) -> dict[str, Any]:
        return self._send(ops.cancel_job(job_id))  # type: ignore[no-any-return]

    def list_controllers(self, driver_id: str | None = None) -> dict[str, Any]:
        return self._send(ops.list_controllers(driver_id))  # type: ignore[no-any-return]

    def get_controller(self, controller_id: str) -> dict[str, Any]:
        return self._send(ops.get_controller(controller_id))  # type: ignore[no-any-return]

    # Helpers over several calls -----------------------------------------------------------

    def wait_job(
        self, job_id: str, *, timeout: float = 3600.0, poll: float = 0.5
    ) -> dict[str, Any]:
        """Poll a job until it ends; returns its last state."""
        deadline = time.monotonic() + timeout
        while True:
            job = self.get_job(job_id)
            if job["status"] in TERMINAL_JOB_STATES:
                return job
            if time.monotonic() > deadline:
                raise PersonaError(f"job {job_id} still {job['status']} after {timeout} s")
            time.sleep(poll)

    def job_events(self, job_id: str, *, after: int | None = None) -> Iterator[dict[str, Any]]:
        """Server-sent events of a job, until it ends."""
        params = {"after": after} if after is not None else None
        with self._http.stream(
            "GET", f"/v1/jobs/{job_id}/events", params=params, timeout=None
        ) as response:
            if response.status_code >= 400:
                response.read()
                raise error_for(response.status_code, response.json())
            yield from _parse_sse(response.iter_lines())

    @contextmanager
    def stream(self, session_id: str) -> Iterator[SessionStream]:
        """A WebSocket to a session for lock-step stepping at a high rate."""
        path = f"/v1/sessions/{session_id}/stream"
        if self._custom_transport:
            from httpx_ws import connect_ws

            ws: Any
            with connect_ws(path, self._http) as ws:
                yield SessionStream(ws.send_text, ws.receive_text)
            return
        # The websockets library's sync client is a plain blocking socket: the
        # fastest round trip for lock-step stepping.
        from websockets.sync.client import connect

        with connect(
            _ws_url(self.base_url, path),
            additional_headers=_headers(self.api_key),
            max_size=2**24,
            compression=None,
        ) as ws:
            yield SessionStream(ws.send, ws.recv)


class SessionStream:
    """Lock-step stepping over a session's WebSocket."""

    def __init__(self, send: Any, receive: Any) -> None:
        self._send = send
        self._receive = receive

    def step(self, **command: Any) -> dict[str, Any]:
        self._send(orjson.dumps(command).decode())
        message = orjson.loads(self._receive())
        if isinstance(message, dict) and "error" in message and "t" not in message:
            raise error_for(422, message)
        return message  # type: ignore[no-any-return]

    def send(self, message: dict[str, Any]) -> None:
        self._send(json.dumps(message))

    def receive(self) -> dict[str, Any]:
        return json.loads(self._receive())  # type: ignore[no-any-return]


def _parse_sse(lines: Iterator[str]) -> Iterator[dict[str, Any]]:
    event: dict[str, Any] = {}
    for line in lines:
        if not line:
            if "data" in event:
                yield event
            event = {}
            continue
        if line.startswith(":"):
            continue
        field, _, value = line.partition(":")
        value = value.removeprefix(" ")
        if field == "data":
            try:
                event["data"] = json.loads(value)
            except ValueError:
                event["data"] = value
        elif field in ("event", "id"):
            event[field] = value


class AsyncClient:
    """Asynchronous client: the same methods as :class:`Client`, awaitable."""

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        api_key: str | None = None,
        *,
        timeout: float = 60.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key if api_key is not None else default_api_key()
        self._http = httpx.AsyncClient(
            base_url=self.base_url,
            headers=_headers(self.api_key),
            timeout=timeout,
            transport=transport,
        )

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *_: object) -> None:
        await self.aclose()

    async def _send(self, op: ops.Op) -> Any:
        try:
            response = await self._http.request(**op.request_kwargs())
        except httpx.TransportError as exc:
            raise TransportError(f"{op.method} {self.base_url}{op.path}: {exc}") from exc
        return _answer(op, response)

    async def health(self) -> dict[str, Any]:
        return await self._send(ops.health())  # type: ignore[no-any-return]

    async def me(self) -> s.WhoAmI:
        return await self._send(ops.me())  # type: ignore[no-any-return]

    async def create_account(self, name: str) -> s.AccountCreated:
        return await self._send(ops.create_account(name))  # type: ignore[no-any-return]

    async def list_keys(self, account_id: str | None = None) -> s.ApiKeysPublic:
        return await self._send(ops.list_keys(account_id))  # type: ignore[no-any-return]

    async def create_key(self, account_id: str | None = None) -> s.ApiKeyCreated:
        return await self._send(ops.create_key(account_id))  # type: ignore[no-any-return]

    async def revoke_key(self, key_id: str) -> None:
        return await self._send(ops.revoke_key(key_id))  # type: ignore[no-any-return]

    async def list_scenarios(self) -> s.ScenariosPublic:
        return await self._send(ops.list_scenarios())  # type: ignore[no-any-return]

    async def create_driver(self, name: str, description: str = "") -> s.DriverPublic:
        return await self._send(ops.create_driver(name, description))  # type: ignore[no-any-return]

    async def list_drivers(self, offset: int = 0, limit: int = 100) -> s.DriversPublic:
        return await self._send(ops.list_drivers(offset, limit))  # type: ignore[no-any-return]

    async def get_driver(self, driver_id: str) -> s.DriverPublic:
        return await self._send(ops.get_driver(driver_id))  # type: ignore[no-any-return]

    async def delete_driver(self, driver_id: str) -> None:
        return await self._send(ops.delete_driver(driver_id))  # type: ignore[no-any-return]

    async def upload_demonstration(
        self, driver_id: str, data: bytes | str | Path, *, format: str | None = None, name: str = ""
    ) -> s.DemonstrationPublic:
        return await self._send(ops.upload_demonstration(driver_id, data, format=format, name=name))  # type: ignore[no-any-return]

    async def import_demonstrations(
        self, data: bytes | str | Path, *, format: str | None = None
    ) -> s.ImportResult:
        return await self._send(ops.import_demonstrations(data, format=format))  # type: ignore[no-any-return]

    async def record_persona(self, driver_id: str, **options: Any) -> s.DemonstrationPublic:
        return await self._send(ops.record_persona(driver_id, **options))  # type: ignore[no-any-return]

    async def list_demonstrations(
        self, driver_id: str | None = None, offset: int = 0, limit: int = 100
    ) -> s.DemonstrationsPublic:
        return await self._send(ops.list_demonstrations(driver_id, offset, limit))  # type: ignore[no-any-return]

    async def get_demonstration(self, demo_id: str) -> s.DemonstrationPublic:
        return await self._send(ops.get_demonstration(demo_id))  # type: ignore[no-any-return]

    async def download_demonstration(self, demo_id: str, format: str = "parquet") -> bytes:
        return await self._send(ops.download_demonstration(demo_id, format))  # type: ignore[no-any-return]

    async def delete_demonstration(self, demo_id: str) -> None:
        return await self._send(ops.delete_demonstration(demo_id))  # type: ignore[no-any-return]

    async def create_session(self, scenario: str, **options: Any) -> s.SessionPublic:
        return await self._send(ops.create_session(scenario, **options))  # type: ignore[no-any-return]

    async def list_sessions(self) -> s.SessionsPublic:
        return await self._send(ops.list_sessions())  # type: ignore[no-any-return]

    async def get_session(self, session_id: str) -> s.SessionPublic:
        return await self._send(ops.get_session(session_id))  # type: ignore[no-any-return]

    async def delete_session(self, session_id: str) -> None:
        return await self._send(ops.delete_session(session_id))  # type: ignore[no-any-return]

    async def step(self, session_id: str, **command: Any) -> dict[str, Any]:
        return await self._send(ops.step(session_id, **command))  # type: ignore[no-any-return]

    async def save_session_demonstration(
        self, session_id: str, driver_id: str, name: str = ""
    ) -> s.DemonstrationPublic:
        return await self._send(ops.save_session_demonstration(session_id, driver_id, name))  # type: ignore[no-any-return]

    async def create_job(
        self, body: dict[str, Any], idempotency_key: str | None = None
    ) -> dict[str, Any]:
        return await self._send(ops.create_job(body, idempotency_key))  # type: ignore[no-any-return]

    async def get_job(self, job_id: str) -> dict[str, Any]:
        return await self._send(ops.get_job(job_id))  # type: ignore[no-any-return]

    async def list_jobs(self, **filters: Any) -> dict[str, Any]:
        return await self._send(ops.list_jobs(**filters))  # type: ignore[no-any-return]

    async def cancel_job(self, job_id: str) -> dict[str, Any]:
        return await self._send(ops.cancel_job(job_id))  # type: ignore[no-any-return]

    async def list_controllers(self, driver_id: str | None = None) -> dict[str, Any]:
        return await self._send(ops.list_controllers(driver_id))  # type: ignore[no-any-return]

    async def get_controller(self, controller_id: str) -> dict[str, Any]:
        return await self._send(ops.get_controller(controller_id))  # type: ignore[no-any-return]

    @asynccontextmanager
    async def stream(self, session_id: str) -> AsyncIterator[AsyncSessionStream]:
        from httpx_ws import aconnect_ws

        ws: Any
        async with aconnect_ws(f"/v1/sessions/{session_id}/stream", self._http) as ws:
            yield AsyncSessionStream(ws)


class AsyncSessionStream:
    def __init__(self, ws: Any) -> None:
        self._ws = ws

    async def step(self, **command: Any) -> dict[str, Any]:
        await self._ws.send_json(command)
        message = await self._ws.receive_json()
        if isinstance(message, dict) and "error" in message and "t" not in message:
            raise error_for(422, message)
        return message  # type: ignore[no-any-return]


__all__ = ["AsyncClient", "AsyncSessionStream", "Client", "SessionStream", "default_api_key"]
