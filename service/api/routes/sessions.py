from __future__ import annotations

import asyncio
import contextlib
import time
from typing import Any

import orjson
from fastapi import APIRouter, Response, WebSocket, WebSocketDisconnect
from persona_client.models import (
    MAX_STEPS_PER_MESSAGE,
    DemonstrationFromSession,
    DemonstrationPublic,
    SessionCreate,
    SessionPublic,
    SessionsPublic,
    StepCommand,
)
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from service.api.deps import AccountDep, ServicesDep, websocket_account
from service.domain import controllers, demo_format, demonstrations, drivers
from service.domain.personas import recording_frame
from service.domain.sessions import StreamFormat
from service.errors import BadRequest, InvalidInput, PersonaError, TooManyRequests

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
async def delete_session(session_id: str, account: AccountDep, services: ServicesDep) -> Response:
    await services.sessions.close(account.id, session_id)
    return Response(status_code=204)


@router.post("/{session_id}/step", response_model=dict[str, Any])
async def step_session(
    session_id: str, command: StepCommand, account: AccountDep, services: ServicesDep
) -> Response:
    """Advance the simulation; the observation reports requested and applied acceleration.

    In a session whose ego has a controller, a step without a control lets the controller
    drive; a step with one is the human taking over for that step. At most 1000 steps per
    call; steps and calls are rate-limited per account (429)."""
    session = services.sessions.get(account.id, session_id)
    # The worker's JSON as it is: no decoding and re-encoding in this process.
    observation = await services.sessions.step(session, command.to_worker())
    return Response(observation, media_type="application/json")


@router.post("/{session_id}/demonstration", status_code=201)
async def save_demonstration(
    session_id: str, body: DemonstrationFromSession, account: AccountDep, services: ServicesDep
) -> DemonstrationPublic:
    """Save what was driven so far (pedals, requested and applied accelerations)."""
    session = services.sessions.get(account.id, session_id)

    def check_driver() -> None:
        with services.tx() as db:
            drivers.get(db, account, body.driver_id)

    await run_in_threadpool(check_driver)
    columns = await services.sessions.call(session, "recording")

    def store() -> DemonstrationPublic:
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
                quota=demonstrations.Quota.from_settings(services.settings),
            )
            return DemonstrationPublic.model_validate(demo)

    return await run_in_threadpool(store)


# WebSocket ---------------------------------------------------------------------------------
#
# Close codes (docs/sim.md): 4400 bad stream options (format, fields), 4401 no or bad key,
# 4404 no such session of this account, 4429 too many streams open for this account.
# Everything else a client sends wrongly is answered with an error message and the connection
# stays open.
CLOSE_BAD_OPTIONS = 4400
CLOSE_UNAUTHORIZED = 4401
CLOSE_NOT_FOUND = 4404
CLOSE_TOO_MANY = 4429
# A step command is a few dozen bytes; anything much larger is not one (parsing it is work).
MAX_MESSAGE_CHARS = 4096


def _error(exc: Exception) -> dict[str, Any]:
    if isinstance(exc, PersonaError):
        return {"error": exc.code, "detail": exc.message}
    if isinstance(exc, ValidationError):
        # loc/msg/type only: the full errors carry the input and exception objects (which
        # do not serialise; that ended the connection).
        errors = [
            {
                "loc": [p if isinstance(p, int) else str(p) for p in e.get("loc", ())],
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
            for e in exc.errors(include_url=False)
        ]
        detail = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or 'message'}: {e['msg']}" for e in errors
        )
        return {"error": "invalid_input", "detail": detail or "invalid step", "errors": errors}
    return {"error": "bad_request", "detail": str(exc)}


def _reason(text: str) -> str:
    # A close reason is at most 123 bytes of UTF-8.
    return text.encode()[:120].decode(errors="ignore")


@router.websocket("/{session_id}/stream")
async def stream_session(websocket: WebSocket, session_id: str) -> None:
    """Lock-step: every message is a step command, every reply its observation.

    ``{"batch": [command, ...]}`` is several steps in one message, answered by the list of
    their observations. Real time: send ``{"realtime": {"rate_hz": 10}}``; the server then
    steps at that rate with the latest command it received (held until replaced) and sends
    each observation; ``{"realtime": null}`` returns to lock-step. ``?format=binary`` sends
    observations as binary frames, ``?fields=speed,gap`` only those keys (see StreamFormat).
    """
    services = websocket.app.state.services
    pool = services.sessions
    # Accept first, then refuse with a close code: a refusal before accepting reaches the
    # client as a bare HTTP 403, which cannot say why.
    await websocket.accept()
    try:
        account = await run_in_threadpool(websocket_account, websocket)
        session = pool.get(account.id, session_id)
    except PersonaError as exc:
        code = CLOSE_NOT_FOUND if exc.status_code == 404 else CLOSE_UNAUTHORIZED
        await websocket.close(code=code, reason=_reason(exc.message))
        return
    try:
        params = websocket.query_params
        wire = StreamFormat.parse(params.get("format"), params.get("fields"))
    except PersonaError as exc:
        await websocket.close(code=CLOSE_BAD_OPTIONS, reason=_reason(exc.message))
        return
    try:
        # Only taking the slot can raise TooManyRequests here: inside, every PersonaError
        # becomes an error message.
        with pool.stream(account.id):
            await _lock_step(_Stream(websocket, wire), pool, session)
    except TooManyRequests as exc:
        await websocket.close(code=CLOSE_TOO_MANY, reason=_reason(exc.message))
    except WebSocketDisconnect:
        return


class _Stream:
    """One client's WebSocket and the format it negotiated."""

    def __init__(self, websocket: WebSocket, wire: StreamFormat) -> None:
        self.websocket = websocket
        self.wire = wire

    async def receive(self) -> Any:
        """The next message, parsed; a :class:`_Bad` for a frame that is not a JSON text."""
        message = await self.websocket.receive()
        if message["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(message.get("code", 1000))
        text = message.get("text")
        if text is None:
            return _Bad(BadRequest("binary frames are not accepted: send JSON text messages"))
        if len(text) > MAX_MESSAGE_CHARS:
            return _Bad(BadRequest(f"a message is at most {MAX_MESSAGE_CHARS} characters"))
        try:
            return orjson.loads(text)
        except orjson.JSONDecodeError as exc:
            return _Bad(BadRequest(f"not JSON: {exc}"))

    async def send_error(self, exc: Exception) -> None:
        # Always a text frame: in the binary format, the frame type tells errors apart.
        await self.websocket.send_text(orjson.dumps(_error(exc)).decode())

    async def send_observation(self, observation: bytes) -> None:
        """The worker's JSON, forwarded as it is."""
        if self.wire.binary:
            await self.websocket.send_bytes(observation)
        else:
            await self.websocket.send_text(observation.decode())


class _Bad:
    def __init__(self, error: PersonaError) -> None:
        self.error = error


async def _next_message(stream: _Stream, session: Any) -> tuple[bool, Any]:
    """The next usable message: ``(True, rate)`` for a ``realtime`` switch (rate None means
    lock-step) or ``(False, message)`` for a step command. A frame that is neither gets its
    error message here and the connection waits for the next one."""
    while True:
        message = await stream.receive()
        if isinstance(message, _Bad):
            await stream.send_error(message.error)
            continue
        if isinstance(message, dict) and "realtime" in message:
            try:
                return True, _realtime_rate(message, session)
            except PersonaError as exc:
                await stream.send_error(exc)
                continue
        return False, message


async def _lock_step(stream: _Stream, pool: Any, session: Any) -> None:
    fields = stream.wire.fields
    while True:
        is_switch, message = await _next_message(stream, session)
        if is_switch:
            if message is not None:
                await _realtime(stream, pool, session, message)
            continue
        try:
            # The worker steps in its own process; the loop awaits the reply on the pipe and
            # serves everyone else meanwhile.
            if isinstance(message, dict) and "batch" in message:
                observation = await pool.step_batch(session, _batch(message), fields)
            else:
                observation = await pool.step(session, _command(message), fields)
        except (PersonaError, ValidationError) as exc:
            await stream.send_error(exc)
            continue
        await stream.send_observation(observation)


def _batch(message: dict[str, Any]) -> list[dict[str, Any]]:
    """The commands of a ``{"batch": [...]}`` message, each validated as a step message."""
    commands = message["batch"]
    if len(message) != 1 or not isinstance(commands, list):
        raise InvalidInput('batch: send it alone, as {"batch": [command, ...]}')
    if len(commands) > MAX_STEPS_PER_MESSAGE:
        raise InvalidInput(f"batch: at most {MAX_STEPS_PER_MESSAGE} commands per message")
    return [_command(command) for command in commands]


def _realtime_rate(message: dict[str, Any], session: Any) -> float | None:
    """The rate of a ``{"realtime": ...}`` message; None for ``null``/``false`` (lock-step)."""
    if len(message) != 1:
        raise InvalidInput('realtime: send it alone, as {"realtime": {"rate_hz": 10}}')
    options = message["realtime"]
    if options is None or options is False:
        return None
    if options is True:
        options = {}
    if not isinstance(options, dict) or set(options) - {"rate_hz"}:
        raise InvalidInput('realtime: null or an object {"rate_hz": number}')
    rate = options.get("rate_hz", 1.0 / session.step_length)
    if type(rate) not in (int, float) or not 0.1 <= rate <= 1000:
        raise InvalidInput("realtime.rate_hz: a number in [0.1, 1000]")
    return float(rate)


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


async def _realtime(stream: _Stream, pool: Any, session: Any, rate: float) -> None:
    latest: dict[str, Any] = {}
    stop = asyncio.Event()

    async def receive() -> None:
        nonlocal latest
        while not stop.is_set():
            is_switch, message = await _next_message(stream, session)
            if is_switch:
                if message is None:
                    stop.set()
                    return
                await stream.send_error(BadRequest("already real time; send null first"))
                continue
            try:
                latest = _command(message)
            except ValidationError as exc:
                await stream.send_error(exc)

    receiver = asyncio.create_task(receive())
    period = 1.0 / rate
    next_tick = time.monotonic()
    try:
        while not stop.is_set() and not receiver.done():
            try:
                observation = await pool.step(session, dict(latest), stream.wire.fields)
            except PersonaError as exc:
                await stream.send_error(exc)
                break
            await stream.send_observation(observation)
            if orjson.loads(observation).get("done"):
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
