"""Sync and async clients. Both send the operations of :mod:`persona_client._ops`;
only their I/O differs. The transport can be swapped (``httpx.ASGITransport(app=app)``
in tests, ``httpx.MockTransport`` for offline code)."""

from __future__ import annotations

import asyncio
import importlib
import inspect
import json
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx

from persona_client import _ops as ops
from persona_client import models
from persona_client._config import DEFAULT_URL as DEFAULT_URL
from persona_client._config import Credentials, default_url, find_credentials
from persona_client._stream import BlockingWebSocket, SessionStream, stream_path
from persona_client.errors import AuthenticationError, PersonaError, TransportError, error_for
from persona_client.models import JobPublic, JobsPublic

TERMINAL_JOB_STATES = frozenset({"succeeded", "failed", "cancelled"})

# What ``wait_for`` accepts as a job: its id, its JSON (dict) or its typed model.
JobRef = str | dict[str, Any] | JobPublic
ProgressCallback = Callable[[JobPublic], Any]


def default_api_key(data_dir: str | Path | None = None, url: str | None = None) -> str | None:
    """The first key found: ``PERSONA_API_KEY`` (or ``PERSONA_ADMIN_KEY``), the user's
    config file (for its URL), then the admin key a local ``persona serve`` wrote."""
    return find_credentials(url, data_dir).api_key


def _credentials(base_url: str | None, api_key: str | None) -> Credentials:
    url = (base_url or default_url()).rstrip("/")
    if api_key is not None:
        return Credentials(url, api_key, "the api_key argument", ["the api_key argument"])
    return find_credentials(url)


def _explain(exc: PersonaError, credentials: Credentials) -> PersonaError:
    """Say where the key came from (or where none was found) on a 401."""
    if isinstance(exc, AuthenticationError):
        if credentials.api_key is None:
            hint = (
                f"no API key found; looked in {credentials.where()}. "
                f"Run `persona login {credentials.url}` or set PERSONA_API_KEY"
            )
        else:
            hint = f"the key from {credentials.source} was refused by {credentials.url}"
        exc.args = (f"{exc.args[0]} ({hint})",)
    return exc


def _unreachable(method: str, base_url: str, path: str, exc: Exception) -> TransportError:
    return TransportError(
        f"the service is not reachable at {base_url} ({method} {path}: {exc}); "
        "start it with `persona serve`, or point PERSONA_URL at it"
    )


def _job_id(job: JobRef) -> str:
    if isinstance(job, str):
        return job
    if isinstance(job, dict):
        return str(job["id"])
    return job.id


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
        if op.named:
            return _file_name(response), response.content
        return response.content
    if response.status_code == 204 or not response.content:
        return None
    return op.read(response.json())


def _file_name(response: httpx.Response) -> str:
    """The file name the service gave (Content-Disposition), reduced to a bare name."""
    from email.message import Message

    header = Message()
    header["content-disposition"] = response.headers.get("content-disposition", "")
    name = header.get_param("filename", header="content-disposition")
    return Path(str(name)).name if isinstance(name, str) and name else "download"


def _stream_module(name: str) -> ModuleType:
    """A WebSocket library of the ``stream`` extra, which a plain install leaves out."""
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise PersonaError(
            f"streaming a session needs {name.split('.')[0]}: pip install 'persona-client[stream]'"
        ) from exc


def _ws_url(base_url: str, path: str) -> str:
    return base_url.replace("https://", "wss://").replace("http://", "ws://").rstrip("/") + path


class Client:
    """Synchronous client. ``Client(base_url, api_key, transport=...)``."""

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: float = 60.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.credentials = _credentials(base_url, api_key)
        self.base_url = self.credentials.url
        self.api_key = self.credentials.api_key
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
            raise _unreachable(op.method, self.base_url, op.path, exc) from exc
        try:
            return _answer(op, response)
        except PersonaError as exc:
            raise _explain(exc, self.credentials) from None

    def health(self) -> dict[str, Any]:
        return self._send(ops.health())

    def me(self) -> models.WhoAmI:
        return self._send(ops.me())

    def create_account(self, name: str) -> models.AccountCreated:
        return self._send(ops.create_account(name))

    def list_keys(self, account_id: str | None = None) -> models.ApiKeysPublic:
        """Your keys; with ``account_id``, that account's (admin)."""
        return self._send(ops.list_keys(account_id))

    def create_key(self, account_id: str | None = None) -> models.ApiKeyCreated:
        """A new key (shown once) for you; with ``account_id``, for that account (admin)."""
        return self._send(ops.create_key(account_id))

    def revoke_key(self, key_id: str) -> None:
        """Revoke a key: it answers 401 from its next request."""
        return self._send(ops.revoke_key(key_id))

    def list_scenarios(self) -> models.ScenariosPublic:
        return self._send(ops.list_scenarios())

    def create_driver(self, name: str, description: str = "") -> models.DriverPublic:
        return self._send(ops.create_driver(name, description))

    def list_drivers(self, offset: int = 0, limit: int = 100) -> models.DriversPublic:
        return self._send(ops.list_drivers(offset, limit))

    def get_driver(self, driver_id: str) -> models.DriverPublic:
        return self._send(ops.get_driver(driver_id))

    def delete_driver(self, driver_id: str) -> None:
        return self._send(ops.delete_driver(driver_id))

    def upload_demonstration(
        self, driver_id: str, data: bytes | str | Path, *, format: str | None = None, name: str = ""
    ) -> models.DemonstrationPublic:
        return self._send(ops.upload_demonstration(driver_id, data, format=format, name=name))

    def import_demonstrations(
        self, data: bytes | str | Path, *, format: str | None = None
    ) -> models.ImportResult:
        return self._send(ops.import_demonstrations(data, format=format))

    def record_persona(self, driver_id: str, **options: Any) -> models.DemonstrationPublic:
        return self._send(ops.record_persona(driver_id, **options))

    def list_demonstrations(
        self, driver_id: str | None = None, offset: int = 0, limit: int = 100
    ) -> models.DemonstrationsPublic:
        return self._send(ops.list_demonstrations(driver_id, offset, limit))

    def get_demonstration(self, demo_id: str) -> models.DemonstrationPublic:
        return self._send(ops.get_demonstration(demo_id))

    def download_demonstration(self, demo_id: str, format: str = "parquet") -> bytes:
        return self._send(ops.download_demonstration(demo_id, format))

    def delete_demonstration(self, demo_id: str) -> None:
        return self._send(ops.delete_demonstration(demo_id))

    def create_session(self, scenario: str, **options: Any) -> models.SessionPublic:
        return self._send(ops.create_session(scenario, **options))

    def list_sessions(self) -> models.SessionsPublic:
        return self._send(ops.list_sessions())

    def get_session(self, session_id: str) -> models.SessionPublic:
        return self._send(ops.get_session(session_id))

    def delete_session(self, session_id: str) -> None:
        return self._send(ops.delete_session(session_id))

    def step(self, session_id: str, **command: Any) -> dict[str, Any]:
        return self._send(ops.step(session_id, **command))

    def save_session_demonstration(
        self, session_id: str, driver_id: str, name: str = ""
    ) -> models.DemonstrationPublic:
        return self._send(ops.save_session_demonstration(session_id, driver_id, name))

    def create_job(self, body: ops.JobBody, idempotency_key: str | None = None) -> dict[str, Any]:
        return self._send(ops.create_job(body, idempotency_key))

    def get_job(self, job_id: str) -> dict[str, Any]:
        return self._send(ops.get_job(job_id))

    def list_jobs(self, **filters: Any) -> dict[str, Any]:
        return self._send(ops.list_jobs(**filters))

    def cancel_job(self, job_id: str) -> dict[str, Any]:
        return self._send(ops.cancel_job(job_id))

    def list_controllers(self, driver_id: str | None = None) -> dict[str, Any]:
        return self._send(ops.list_controllers(driver_id))

    def get_controller(self, controller_id: str) -> dict[str, Any]:
        return self._send(ops.get_controller(controller_id))

    # Typed: jobs, controllers, evaluations, runs and artifacts as the service's models ------

    def job(self, job_id: str) -> JobPublic:
        return self._send(ops.job(job_id))

    def jobs(self, **filters: Any) -> JobsPublic:
        """Jobs, filtered by ``status``, ``kind``, ``driver_id``; ``offset``, ``limit``."""
        return self._send(ops.jobs(**filters))

    def submit_job(self, body: ops.JobBody, idempotency_key: str | None = None) -> JobPublic:
        """Queue a job from its body: a dict or a typed request model (``kind`` decides)."""
        return self._send(ops.submit_job(body, idempotency_key))

    def train(
        self,
        driver_id: str,
        demonstration_ids: list[str],
        *,
        algorithm: str = "gbirl",
        config: dict[str, Any] | None = None,
        train_fraction: float | None = None,
        population: str | None = None,
        idempotency_key: str | None = None,
    ) -> JobPublic:
        """Fit a controller to the driver's demonstrations (a job; see ``wait_for``);
        ``train_fraction`` keeps the rest of each demonstration out of training;
        ``population`` ("default" or a pop_... id) puts that population model's prior on
        GBIRL's intent."""
        op = ops.train(
            driver_id,
            demonstration_ids,
            algorithm=algorithm,
            config=config,
            train_fraction=train_fraction,
            population=population,
            idempotency_key=idempotency_key,
        )
        return self._send(op)

    def create_population(
        self,
        name: str | None = None,
        driver_ids: list[str] | None = None,
        *,
        idempotency_key: str | None = None,
    ) -> JobPublic:
        """Learn a population model from the account's drivers (a job; see ``wait_for``);
        default: every driver with demonstrations."""
        op = ops.create_population(name, driver_ids, idempotency_key=idempotency_key)
        return self._send(op)

    def populations(self, offset: int = 0, limit: int = 100) -> models.PopulationsPublic:
        """The shipped default (where installed) and the account's population models."""
        return self._send(ops.populations(offset, limit))

    def population(self, population_id: str) -> models.PopulationPublic:
        return self._send(ops.population(population_id))

    def population_artifact(self, population_id: str) -> dict[str, Any]:
        """The population model's JSON artifact."""
        return self._send(ops.population_artifact(population_id))

    def delete_population(self, population_id: str) -> None:
        return self._send(ops.delete_population(population_id))

    def controller(self, controller_id: str) -> models.ControllerPublic:
        return self._send(ops.controller(controller_id))

    def controllers(
        self, driver_id: str | None = None, offset: int = 0, limit: int = 100
    ) -> models.ControllersPublic:
        return self._send(ops.controllers(driver_id, offset, limit))

    def download_controller(self, controller_id: str) -> bytes:
        """The controller's ``.npz`` (a JSON header and arrays, no pickle)."""
        return self._send(ops.download_controller(controller_id))

    def activate_controller(self, controller_id: str) -> models.ControllerPublic:
        """Make it the controller that drives for its driver."""
        return self._send(ops.activate_controller(controller_id))

    def delete_controller(self, controller_id: str) -> None:
        return self._send(ops.delete_controller(controller_id))

    def create_evaluation(
        self,
        controller_ids: list[str],
        demonstration_ids: list[str],
        *,
        split: float | None = models.DEFAULT_EVALUATION_SPLIT,
        closed_loop: str = "sumo",
        plots: bool = True,
        idempotency_key: str | None = None,
    ) -> JobPublic:
        """Score controllers against demonstrations in closed loop (a job; see ``wait_for``)."""
        op = ops.create_evaluation(
            controller_ids,
            demonstration_ids,
            split=split,
            closed_loop=closed_loop,
            plots=plots,
            idempotency_key=idempotency_key,
        )
        return self._send(op)

    def get_evaluation(self, job_id: str) -> JobPublic:
        return self._send(ops.get_evaluation(job_id))

    def create_run(
        self, scenario: str, controller_ids: list[str], *, duration_s: float, **options: Any
    ) -> JobPublic:
        """Controllers driving ``count`` vehicles (or a ``share`` of the flow) in traffic."""
        op = ops.create_run(scenario, controller_ids, duration_s=duration_s, **options)
        return self._send(op)

    def list_runs(self, status: str | None = None, offset: int = 0, limit: int = 100) -> JobsPublic:
        return self._send(ops.list_runs(status, offset, limit))

    def get_run(self, job_id: str) -> JobPublic:
        return self._send(ops.get_run(job_id))

    def list_artifacts(self, job_id: str) -> models.ArtifactsPublic:
        """The files a job produced (plots, FCD, metrics)."""
        return self._send(ops.list_artifacts(job_id))

    def download_artifact(self, artifact_id: str) -> bytes:
        return self._send(ops.download_artifact(artifact_id))

    def download_artifact_file(self, artifact_id: str) -> tuple[str, bytes]:
        """The artifact's file name (as the service names it) and its bytes."""
        return self._send(ops.download_artifact(artifact_id, named=True))

    def wait_for(
        self,
        job: JobRef,
        *,
        progress: ProgressCallback | None = None,
        timeout: float = 3600.0,
        poll: float = 0.5,
    ) -> JobPublic:
        """Poll a job until it ends; ``progress(job)`` is called with every state seen."""
        job_id = _job_id(job)
        deadline = time.monotonic() + timeout
        while True:
            state = self.job(job_id)
            if progress is not None:
                progress(state)
            if state.status in TERMINAL_JOB_STATES:
                return state
            if time.monotonic() > deadline:
                raise PersonaError(f"job {job_id} still {state.status} after {timeout} s")
            time.sleep(poll)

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
    def stream(
        self, session_id: str, *, format: str = "binary", fields: Sequence[str] | None = None
    ) -> Iterator[SessionStream]:
        """A WebSocket to a session for lock-step stepping at a high rate.

        ``format``: ``"binary"`` (observations in binary frames, the fastest) or ``"json"``
        (text frames, the service's default); the observations are the same dicts either way.
        ``fields``: only these observation keys (``done`` always comes too)."""
        path = stream_path(session_id, format, fields)
        if self._custom_transport:
            ws: Any
            with _stream_module("httpx_ws").connect_ws(path, self._http) as ws:
                yield SessionStream(ws.send_text, lambda: ws.receive().data)
            return
        with BlockingWebSocket(
            _ws_url(self.base_url, path), _headers(self.api_key), max_size=2**24
        ) as connection:
            yield SessionStream(connection.send, connection.recv)

    def download_run_bundle(self, job_id: str) -> bytes:
        """A succeeded run's SUMO replay bundle: a zip; ``sumo-gui -c bundle.sumocfg``."""
        return self._send(ops.Op("GET", f"/v1/runs/{job_id}/bundle", raw=True))

    def scenario(self, name: str) -> dict[str, Any]:
        """One scenario's metadata and ``geometry`` (its lanes as x, y polylines [m])."""
        return dict(self._send(ops.Op("GET", f"/v1/scenarios/{name}")))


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
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: float = 60.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.credentials = _credentials(base_url, api_key)
        self.base_url = self.credentials.url
        self.api_key = self.credentials.api_key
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
            raise _unreachable(op.method, self.base_url, op.path, exc) from exc
        try:
            return _answer(op, response)
        except PersonaError as exc:
            raise _explain(exc, self.credentials) from None

    async def health(self) -> dict[str, Any]:
        return await self._send(ops.health())

    async def me(self) -> models.WhoAmI:
        return await self._send(ops.me())

    async def create_account(self, name: str) -> models.AccountCreated:
        return await self._send(ops.create_account(name))

    async def list_keys(self, account_id: str | None = None) -> models.ApiKeysPublic:
        return await self._send(ops.list_keys(account_id))

    async def create_key(self, account_id: str | None = None) -> models.ApiKeyCreated:
        return await self._send(ops.create_key(account_id))

    async def revoke_key(self, key_id: str) -> None:
        return await self._send(ops.revoke_key(key_id))

    async def list_scenarios(self) -> models.ScenariosPublic:
        return await self._send(ops.list_scenarios())

    async def create_driver(self, name: str, description: str = "") -> models.DriverPublic:
        return await self._send(ops.create_driver(name, description))

    async def list_drivers(self, offset: int = 0, limit: int = 100) -> models.DriversPublic:
        return await self._send(ops.list_drivers(offset, limit))

    async def get_driver(self, driver_id: str) -> models.DriverPublic:
        return await self._send(ops.get_driver(driver_id))

    async def delete_driver(self, driver_id: str) -> None:
        return await self._send(ops.delete_driver(driver_id))

    async def upload_demonstration(
        self, driver_id: str, data: bytes | str | Path, *, format: str | None = None, name: str = ""
    ) -> models.DemonstrationPublic:
        return await self._send(ops.upload_demonstration(driver_id, data, format=format, name=name))

    async def import_demonstrations(
        self, data: bytes | str | Path, *, format: str | None = None
    ) -> models.ImportResult:
        return await self._send(ops.import_demonstrations(data, format=format))

    async def record_persona(self, driver_id: str, **options: Any) -> models.DemonstrationPublic:
        return await self._send(ops.record_persona(driver_id, **options))

    async def list_demonstrations(
        self, driver_id: str | None = None, offset: int = 0, limit: int = 100
    ) -> models.DemonstrationsPublic:
        return await self._send(ops.list_demonstrations(driver_id, offset, limit))

    async def get_demonstration(self, demo_id: str) -> models.DemonstrationPublic:
        return await self._send(ops.get_demonstration(demo_id))

    async def download_demonstration(self, demo_id: str, format: str = "parquet") -> bytes:
        return await self._send(ops.download_demonstration(demo_id, format))

    async def delete_demonstration(self, demo_id: str) -> None:
        return await self._send(ops.delete_demonstration(demo_id))

    async def create_session(self, scenario: str, **options: Any) -> models.SessionPublic:
        return await self._send(ops.create_session(scenario, **options))

    async def list_sessions(self) -> models.SessionsPublic:
        return await self._send(ops.list_sessions())

    async def get_session(self, session_id: str) -> models.SessionPublic:
        return await self._send(ops.get_session(session_id))

    async def delete_session(self, session_id: str) -> None:
        return await self._send(ops.delete_session(session_id))

    async def step(self, session_id: str, **command: Any) -> dict[str, Any]:
        return await self._send(ops.step(session_id, **command))

    async def save_session_demonstration(
        self, session_id: str, driver_id: str, name: str = ""
    ) -> models.DemonstrationPublic:
        return await self._send(ops.save_session_demonstration(session_id, driver_id, name))

    async def create_job(
        self, body: ops.JobBody, idempotency_key: str | None = None
    ) -> dict[str, Any]:
        return await self._send(ops.create_job(body, idempotency_key))

    async def get_job(self, job_id: str) -> dict[str, Any]:
        return await self._send(ops.get_job(job_id))

    async def list_jobs(self, **filters: Any) -> dict[str, Any]:
        return await self._send(ops.list_jobs(**filters))

    async def cancel_job(self, job_id: str) -> dict[str, Any]:
        return await self._send(ops.cancel_job(job_id))

    async def list_controllers(self, driver_id: str | None = None) -> dict[str, Any]:
        return await self._send(ops.list_controllers(driver_id))

    async def get_controller(self, controller_id: str) -> dict[str, Any]:
        return await self._send(ops.get_controller(controller_id))

    # Typed: jobs, controllers, evaluations, runs and artifacts as the service's models ------

    async def job(self, job_id: str) -> JobPublic:
        return await self._send(ops.job(job_id))

    async def jobs(self, **filters: Any) -> JobsPublic:
        """Jobs, filtered by ``status``, ``kind``, ``driver_id``; ``offset``, ``limit``."""
        return await self._send(ops.jobs(**filters))

    async def submit_job(self, body: ops.JobBody, idempotency_key: str | None = None) -> JobPublic:
        """Queue a job from its body: a dict or a typed request model (``kind`` decides)."""
        return await self._send(ops.submit_job(body, idempotency_key))

    async def train(
        self,
        driver_id: str,
        demonstration_ids: list[str],
        *,
        algorithm: str = "gbirl",
        config: dict[str, Any] | None = None,
        train_fraction: float | None = None,
        population: str | None = None,
        idempotency_key: str | None = None,
    ) -> JobPublic:
        """Fit a controller to the driver's demonstrations (a job; see ``wait_for``);
        ``train_fraction`` keeps the rest of each demonstration out of training;
        ``population`` ("default" or a pop_... id) puts that population model's prior on
        GBIRL's intent."""
        op = ops.train(
            driver_id,
            demonstration_ids,
            algorithm=algorithm,
            config=config,
            train_fraction=train_fraction,
            population=population,
            idempotency_key=idempotency_key,
        )
        return await self._send(op)

    async def create_population(
        self,
        name: str | None = None,
        driver_ids: list[str] | None = None,
        *,
        idempotency_key: str | None = None,
    ) -> JobPublic:
        """Learn a population model from the account's drivers (a job; see ``wait_for``);
        default: every driver with demonstrations."""
        op = ops.create_population(name, driver_ids, idempotency_key=idempotency_key)
        return await self._send(op)

    async def populations(self, offset: int = 0, limit: int = 100) -> models.PopulationsPublic:
        """The shipped default (where installed) and the account's population models."""
        return await self._send(ops.populations(offset, limit))

    async def population(self, population_id: str) -> models.PopulationPublic:
        return await self._send(ops.population(population_id))

    async def population_artifact(self, population_id: str) -> dict[str, Any]:
        """The population model's JSON artifact."""
        return await self._send(ops.population_artifact(population_id))

    async def delete_population(self, population_id: str) -> None:
        return await self._send(ops.delete_population(population_id))

    async def controller(self, controller_id: str) -> models.ControllerPublic:
        return await self._send(ops.controller(controller_id))

    async def controllers(
        self, driver_id: str | None = None, offset: int = 0, limit: int = 100
    ) -> models.ControllersPublic:
        return await self._send(ops.controllers(driver_id, offset, limit))

    async def download_controller(self, controller_id: str) -> bytes:
        """The controller's ``.npz`` (a JSON header and arrays, no pickle)."""
        return await self._send(ops.download_controller(controller_id))

    async def activate_controller(self, controller_id: str) -> models.ControllerPublic:
        """Make it the controller that drives for its driver."""
        return await self._send(ops.activate_controller(controller_id))

    async def delete_controller(self, controller_id: str) -> None:
        return await self._send(ops.delete_controller(controller_id))

    async def create_evaluation(
        self,
        controller_ids: list[str],
        demonstration_ids: list[str],
        *,
        split: float | None = models.DEFAULT_EVALUATION_SPLIT,
        closed_loop: str = "sumo",
        plots: bool = True,
        idempotency_key: str | None = None,
    ) -> JobPublic:
        """Score controllers against demonstrations in closed loop (a job; see ``wait_for``)."""
        op = ops.create_evaluation(
            controller_ids,
            demonstration_ids,
            split=split,
            closed_loop=closed_loop,
            plots=plots,
            idempotency_key=idempotency_key,
        )
        return await self._send(op)

    async def get_evaluation(self, job_id: str) -> JobPublic:
        return await self._send(ops.get_evaluation(job_id))

    async def create_run(
        self, scenario: str, controller_ids: list[str], *, duration_s: float, **options: Any
    ) -> JobPublic:
        """Controllers driving ``count`` vehicles (or a ``share`` of the flow) in traffic."""
        op = ops.create_run(scenario, controller_ids, duration_s=duration_s, **options)
        return await self._send(op)

    async def list_runs(
        self, status: str | None = None, offset: int = 0, limit: int = 100
    ) -> JobsPublic:
        return await self._send(ops.list_runs(status, offset, limit))

    async def get_run(self, job_id: str) -> JobPublic:
        return await self._send(ops.get_run(job_id))

    async def list_artifacts(self, job_id: str) -> models.ArtifactsPublic:
        """The files a job produced (plots, FCD, metrics)."""
        return await self._send(ops.list_artifacts(job_id))

    async def download_artifact(self, artifact_id: str) -> bytes:
        return await self._send(ops.download_artifact(artifact_id))

    async def download_artifact_file(self, artifact_id: str) -> tuple[str, bytes]:
        """The artifact's file name (as the service names it) and its bytes."""
        return await self._send(ops.download_artifact(artifact_id, named=True))

    async def wait_for(
        self,
        job: JobRef,
        *,
        progress: ProgressCallback | None = None,
        timeout: float = 3600.0,
        poll: float = 0.5,
    ) -> JobPublic:
        """Poll a job until it ends; ``progress(job)`` (or an async one) sees every state."""
        job_id = _job_id(job)
        deadline = time.monotonic() + timeout
        while True:
            state = await self.job(job_id)
            if progress is not None:
                outcome = progress(state)
                if inspect.isawaitable(outcome):
                    await outcome
            if state.status in TERMINAL_JOB_STATES:
                return state
            if time.monotonic() > deadline:
                raise PersonaError(f"job {job_id} still {state.status} after {timeout} s")
            await asyncio.sleep(poll)

    @asynccontextmanager
    async def stream(self, session_id: str) -> AsyncIterator[AsyncSessionStream]:
        aconnect_ws = _stream_module("httpx_ws").aconnect_ws
        ws: Any
        async with aconnect_ws(f"/v1/sessions/{session_id}/stream", self._http) as ws:
            yield AsyncSessionStream(ws)

    async def scenario(self, name: str) -> dict[str, Any]:
        """One scenario's metadata and ``geometry`` (its lanes as x, y polylines [m])."""
        return dict(await self._send(ops.Op("GET", f"/v1/scenarios/{name}")))


class AsyncSessionStream:
    def __init__(self, ws: Any) -> None:
        self._ws = ws

    async def step(self, **command: Any) -> dict[str, Any]:
        await self._ws.send_json(command)
        message = await self._ws.receive_json()
        if isinstance(message, dict) and "error" in message and "t" not in message:
            raise error_for(422, message)
        return message


__all__ = ["AsyncClient", "AsyncSessionStream", "Client", "SessionStream", "default_api_key"]
