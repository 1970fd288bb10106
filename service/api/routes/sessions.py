from __future__ import annotations

import asyncio
import contextlib
import time
from typing import Any

import orjson
from fastapi import APIRouter, Response, WebSocket, WebSocketDisconnect
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from service.api.deps import AccountDep, ServicesDep, websocket_account
from service.domain import controllers, demo_format, demonstrations, drivers
from service.domain.personas import recording_frame
from service.domain.schemas import (
    DemonstrationFromSession,
    DemonstrationPublic,
    SessionCreate,
    SessionPublic,
    SessionsPublic,
    StepCommand,
)
from service.errors import BadRequest, PersonaError

router = APIRouter(prefix="/v1/sessions", tags=["sessions"])


@router.post("", status_code=201)
def create_session(
    body: SessionCreate, account: AccountDep, services: ServicesDep
) -> SessionPublic:
    """Start a scenario in its own SUMO worker process."""
    controller = None
    with services.tx() as db:
        if body.driver_id:
            drivers.get(db, account, body.driver_id)
        if body.ego.controller_id:
            row = controllers.get(db, account, body.ego.controller_id)
            controller = controllers.load_bytes(services.blobs, row)
    session = services.sessions.open(
        account.id,
        scenario=body.scenario,
        seed=body.seed,
        step_length=body.step_length,
        ego=body.ego.model_dump(exclude_none=True, exclude={"controller_id"}),
        leader_profile=body.leader_profile,
        driver_id=body.driver_id,
        controller=controller,
        controller_id=body.ego.controller_id,
    )
    return SessionPublic.model_validate(session.public())


@router.get("")
def list_sessions(account: AccountDep, services: ServicesDep) -> SessionsPublic:
    data = [
        SessionPublic.model_validate(s.public()) for s in services.sessions.of_account(account.id)
    ]
    return SessionsPublic(data=data, count=len(data))


@router.get("/{session_id}")
def get_session(session_id: str, account: AccountDep, services: ServicesDep) -> SessionPublic:
    return SessionPublic.model_validate(services.sessions.get(account.id, session_id).public())


@router.delete("/{session_id}", status_code=204)
def delete_session(session_id: str, account: AccountDep, services: ServicesDep) -> Response:
    services.sessions.close(account.id, session_id)
    return Response(status_code=204)


@router.post("/{session_id}/step")
def step_session(
    session_id: str, command: StepCommand, account: AccountDep, services: ServicesDep
) -> dict[str, Any]:
    """Advance the simulation; the observation reports requested and applied acceleration.

    In a session whose ego has a controller, a step without a control lets the controller
    drive; a step with one is the human taking over for that step."""
    session = services.sessions.get(account.id, session_id)
    return services.sessions.step(session, command.to_worker())


@router.post("/{session_id}/demonstration", status_code=201)
def save_demonstration(
    session_id: str, body: DemonstrationFromSession, account: AccountDep, services: ServicesDep
) -> DemonstrationPublic:
    """Save what was driven so far (pedals, requested and applied accelerations)."""
    session = services.sessions.get(account.id, session_id)
    with services.tx() as db:
        drivers.get(db, account, body.driver_id)
    columns = services.sessions.call(session, "recording")
    canonical = demo_format.validate(
        recording_frame(columns), max_rows=services.settings.max_demonstration_rows
    )
    collisions = int(sum(bool(c) for c in columns.get("collision", [])))
    meta = {
        "scenario": session.scenario,
        "seed": session.seed,
        "session_id": session.id,
        "steps": session.steps,
        "collision_steps": collisions,
    }
    with services.tx() as db:
        demo = demonstrations.store(
            db,
            services.blobs,
            account,
            body.driver_id,
            canonical,
            source="session",
            name=body.name or f"{session.scenario} session",
            meta=meta,
        )
        return DemonstrationPublic.model_validate(demo)


def _error(exc: Exception) -> dict[str, Any]:
    if isinstance(exc, PersonaError):
        return {"error": exc.code, "detail": exc.message}
    if isinstance(exc, ValidationError):
        return {"error": "invalid_input", "detail": exc.errors(include_url=False)}
    return {"error": "bad_request", "detail": str(exc)}


@router.websocket("/{session_id}/stream")
async def stream_session(websocket: WebSocket, session_id: str) -> None:
    """Lock-step: every message is a step command, every reply its observation.

    Real time: send ``{"realtime": {"rate_hz": 10}}``; the server then steps at
    that rate with the latest command it received (held until replaced) and
    sends each observation; ``{"realtime": null}`` returns to lock-step.
    """
    services = websocket.app.state.services
    try:
        account = await run_in_threadpool(websocket_account, websocket)
        session = services.sessions.get(account.id, session_id)
    except PersonaError as exc:
        await websocket.close(code=4404 if exc.status_code == 404 else 4401, reason=exc.message)
        return
    await websocket.accept()
    pool = services.sessions
    try:
        while True:
            try:
                message = orjson.loads(await websocket.receive_text())
            except orjson.JSONDecodeError as exc:
                await _send(websocket, _error(BadRequest(f"not JSON: {exc}")))
                continue
            if isinstance(message, dict) and "realtime" in message:
                if message["realtime"]:
                    await _realtime(websocket, pool, session, message["realtime"])
                continue
            try:
                # A pipe round trip is tens of microseconds: cheaper inline
                # than a hop through the thread pool.
                observation = pool.step(session, _command(message))
            except (PersonaError, ValidationError, ValueError) as exc:
                await _send(websocket, _error(exc))
                continue
            await _send(websocket, observation)
    except WebSocketDisconnect:
        return


_FAST_KEYS = frozenset({"acceleration", "throttle", "brake"})


def _command(message: Any) -> dict[str, Any]:
    """The step command of a message. The common case, one number for one control,
    skips the model; anything else gets the full validation and its error messages."""
    if isinstance(message, dict) and len(message) == 1:
        ((key, value),) = message.items()
        if key in _FAST_KEYS and type(value) in (int, float):
            limit = 100.0 if key == "acceleration" else 1.0
            low = -limit if key == "acceleration" else 0.0
            if low <= value <= limit:
                return {key: float(value)}
    return StepCommand.model_validate(message).to_worker()


async def _send(websocket: WebSocket, data: dict[str, Any]) -> None:
    await websocket.send_text(orjson.dumps(data).decode())


async def _realtime(websocket: WebSocket, pool: Any, session: Any, options: dict[str, Any]) -> None:
    try:
        rate = float(options.get("rate_hz", 1.0 / session.step_length))
        if not 0.1 <= rate <= 1000:
            raise BadRequest("rate_hz must lie in [0.1, 1000]")
    except (TypeError, ValueError, BadRequest) as exc:
        await websocket.send_json(_error(exc))
        return
    latest: dict[str, Any] = {}
    stop = asyncio.Event()

    async def receive() -> None:
        nonlocal latest
        while not stop.is_set():
            message = await websocket.receive_json()
            if isinstance(message, dict) and "realtime" in message and not message["realtime"]:
                stop.set()
                return
            try:
                latest = _command(message)
            except ValidationError as exc:
                await websocket.send_json(_error(exc))

    receiver = asyncio.create_task(receive())
    period = 1.0 / rate
    next_tick = time.monotonic()
    try:
        while not stop.is_set() and not receiver.done():
            try:
                observation = await run_in_threadpool(pool.step, session, dict(latest))
            except PersonaError as exc:
                await websocket.send_json(_error(exc))
                break
            await _send(websocket, observation)
            if observation.get("done"):
                break
            next_tick += period
            await asyncio.sleep(max(0.0, next_tick - time.monotonic()))
    finally:
        stop.set()
        if receiver.done():
            error = receiver.exception()
            if isinstance(error, WebSocketDisconnect):
                raise error
        else:
            receiver.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await receiver
