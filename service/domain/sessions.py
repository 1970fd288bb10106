"""Live sessions: a SUMO scenario with one ego vehicle, each in its own worker process.

The pool owns the worker handles. It enforces the maximum count, globally and per account
(429 beyond it; persona recordings take a place too), closes sessions idle for longer than the
timeout, and closes everything when the service stops, so no SUMO process outlives its session.

Talking to a worker never blocks the event loop and never parks a thread: a session's calls
are serialised by an ``asyncio.Lock`` and each reply is awaited on the pipe
(:meth:`SessionProcess.acall`). Fifty clients stepping one session wait on that lock, not in
the thread pool every other request needs. Steps and messages are rate-limited per account
(token buckets, 429).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import orjson
from persona_client.models import MAX_STEPS_PER_MESSAGE

from service.errors import InvalidInput, NotFound, SimulationError, TooManyRequests
from service.storage.models import new_id

log = logging.getLogger("persona.sessions")


@dataclass
class LiveSession:
    id: str
    account_id: str
    scenario: str
    seed: int | None
    step_length: float
    driver_id: str | None
    handle: Any  # service.sim.worker.SessionProcess
    created_at: datetime = field(default_factory=lambda: datetime.now(UTC))
    last_used: float = field(default_factory=time.monotonic)
    # Wall-clock seconds; a datetime only when someone asks (not one built every step).
    last_used_epoch: float = field(default_factory=time.time)
    steps: int = 0
    controller_id: str | None = None
    # The last observation as the worker encoded it (JSON); decoded only when someone asks
    # (GET /v1/sessions/{id}), not on every step. ``many``: it is a list (a batch's answer).
    observation_json: bytes | None = None
    observation_json_many: bool = False
    # One request at a time talks to a worker: its pipe is a strict request/reply channel.
    # An asyncio lock: waiting for it holds no thread.
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)

    def touch(self) -> None:
        self.last_used = time.monotonic()
        self.last_used_epoch = time.time()

    @property
    def last_used_at(self) -> datetime:
        return datetime.fromtimestamp(self.last_used_epoch, UTC)

    @property
    def observation(self) -> dict[str, Any] | None:
        """The last observation sent (only the fields its client asked for)."""
        if self.observation_json is None:
            return None
        decoded = orjson.loads(self.observation_json)
        return decoded[-1] if self.observation_json_many else decoded

    def remember(self, observation_json: bytes, *, many: bool = False) -> None:
        self.observation_json = observation_json
        self.observation_json_many = many

    def public(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "scenario": self.scenario,
            "seed": self.seed,
            "step_length": self.step_length,
            "driver_id": self.driver_id,
            "created_at": self.created_at,
            "last_used_at": self.last_used_at,
            "steps": self.steps,
            "controller_id": self.controller_id,
            "pid": getattr(self.handle, "pid", None),
            "alive": bool(getattr(self.handle, "alive", False)),
            "observation": self.observation,
        }


STREAM_FORMATS = ("json", "binary")


@dataclass(frozen=True)
class StreamFormat:
    """What a WebSocket client negotiated (``?format=...&fields=...``).

    ``binary``: observations go out as binary frames (the JSON bytes the worker encoded, with
    no text decoding on either side); errors stay JSON text frames, so the frame type alone
    tells them apart. ``fields``: the observation keys to send (``done`` always)."""

    binary: bool = False
    fields: tuple[str, ...] | None = None

    @classmethod
    def parse(cls, format: str | None, fields: str | None) -> StreamFormat:
        from service.sim.encoding import check_fields

        chosen = format or "json"
        if chosen not in STREAM_FORMATS:
            raise InvalidInput(f"format: one of {', '.join(STREAM_FORMATS)}, got {chosen!r}")
        return cls(
            binary=chosen == "binary",
            fields=check_fields(fields.split(",")) if fields is not None else None,
        )


class TokenBucket:
    """``rate`` tokens per second up to ``burst``; :meth:`take` is all or nothing."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = float(rate)
        self.burst = float(burst)
        self.tokens = float(burst)
        self.stamp = time.monotonic()

    def take(self, n: float, now: float | None = None) -> bool:
        """Take ``n`` tokens if there are that many (``now``: a ``time.monotonic()`` reading
        the caller already has)."""
        if now is None:
            now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if n > self.tokens:
            return False
        self.tokens -= n
        return True


class SessionPool:
    def __init__(
        self,
        *,
        max_sessions: int,
        idle_timeout_s: float,
        startup_timeout_s: float,
        max_per_account: int | None = None,
        max_streams_per_account: int = 16,
        steps_per_s: float = 20_000.0,
        steps_burst: float = 50_000.0,
        messages_per_s: float = 5_000.0,
        messages_burst: float = 5_000.0,
    ) -> None:
        self.max_sessions = max_sessions
        self.max_per_account = max_per_account or max_sessions
        self.max_streams_per_account = max_streams_per_account
        self.idle_timeout_s = idle_timeout_s
        self.startup_timeout_s = startup_timeout_s
        self._sessions: dict[str, LiveSession] = {}
        # SUMO processes being started or running outside a session (persona recordings),
        # per account: they count against both limits.
        self._reserved: dict[str, int] = {}
        self._streams: dict[str, int] = {}
        self._rates = (steps_per_s, steps_burst, messages_per_s, messages_burst)
        # Per account: (step messages, simulation steps) buckets, made on first use.
        self._buckets: dict[str, tuple[TokenBucket, TokenBucket]] = {}
        self._guard = threading.Lock()
        self._reaper: asyncio.Task[None] | None = None

    # Places --------------------------------------------------------------------------------

    @contextlib.contextmanager
    def reserve(self, account_id: str, what: str = "session") -> Iterator[None]:
        """Hold one SUMO place for ``account_id`` (429 when the account or the service is
        full) until the block ends: a session while it starts, a persona recording while it
        runs."""
        with self._guard:
            total = len(self._sessions) + sum(self._reserved.values())
            if total >= self.max_sessions:
                raise TooManyRequests(
                    f"{self.max_sessions} SUMO sessions are running, the service's maximum; "
                    "close one (DELETE /v1/sessions/{id}) or wait for idle ones to time out"
                )
            mine = sum(1 for s in self._sessions.values() if s.account_id == account_id)
            mine += self._reserved.get(account_id, 0)
            if mine >= self.max_per_account:
                raise TooManyRequests(
                    f"this account has {mine} SUMO sessions or recordings running, the maximum "
                    f"of {self.max_per_account} per account; close one "
                    "(DELETE /v1/sessions/{id}) before starting a " + what
                )
            self._reserved[account_id] = self._reserved.get(account_id, 0) + 1
        try:
            yield
        finally:
            with self._guard:
                left = self._reserved.get(account_id, 1) - 1
                if left > 0:
                    self._reserved[account_id] = left
                else:
                    self._reserved.pop(account_id, None)

    @contextlib.contextmanager
    def stream(self, account_id: str) -> Iterator[None]:
        """One open WebSocket stream of ``account_id`` (429 beyond the per-account cap)."""
        with self._guard:
            count = self._streams.get(account_id, 0)
            if count >= self.max_streams_per_account:
                raise TooManyRequests(
                    f"this account has {count} session streams open, the maximum; close one"
                )
            self._streams[account_id] = count + 1
        try:
            yield
        finally:
            with self._guard:
                left = self._streams.get(account_id, 1) - 1
                if left > 0:
                    self._streams[account_id] = left
                else:
                    self._streams.pop(account_id, None)

    # Life cycle ----------------------------------------------------------------------------

    def open(
        self,
        account_id: str,
        *,
        scenario: str,
        seed: int | None,
        step_length: float | None,
        ego: dict[str, Any],
        leader_profile: list[float] | None,
        driver_id: str | None,
        controller: bytes | None = None,
        controller_id: str | None = None,
    ) -> LiveSession:
        from service.sim.scenarios import check_start, get_scenario
        from service.sim.vehicle import DEFAULT_LIMITS
        from service.sim.worker import SessionProcess

        info = get_scenario(scenario)  # NotFound before any process starts
        # Start values SUMO would refuse: 422 naming the field, before a process starts.
        check_start(info, ego, leader_profile, max_speed=DEFAULT_LIMITS.max_speed)
        with self.reserve(account_id):
            kwargs: dict[str, Any] = {
                "seed": seed,
                "step_length": step_length,
                "ego": ego,
                "leader_profile": leader_profile,
                "startup_timeout": self.startup_timeout_s,
            }
            if controller is not None:
                kwargs["controller"] = controller
            handle = SessionProcess.start(scenario, **kwargs)
            session = LiveSession(
                id=new_id("ses"),
                account_id=account_id,
                scenario=scenario,
                seed=seed if seed is not None else getattr(info, "seed", None),
                step_length=float(step_length or info.step_length),
                driver_id=driver_id,
                handle=handle,
                controller_id=controller_id,
            )
            try:
                session.remember(handle.call_json("observe"))
            except Exception:
                handle.close()
                raise
            with self._guard:
                self._sessions[session.id] = session
        log.info("session.opened id=%s scenario=%s pid=%s", session.id, scenario, handle.pid)
        return session

    def get(self, account_id: str, session_id: str) -> LiveSession:
        session = self._sessions.get(session_id)
        if session is None or session.account_id != account_id:
            raise NotFound(f"session {session_id} not found")
        return session

    def of_account(self, account_id: str) -> list[LiveSession]:
        return [s for s in list(self._sessions.values()) if s.account_id == account_id]

    async def close(self, account_id: str, session_id: str) -> None:
        session = self.get(account_id, session_id)
        await self._aclose(session, reason="closed")

    async def _aclose(self, session: LiveSession, *, reason: str) -> None:
        with self._guard:
            self._sessions.pop(session.id, None)  # calls still queued now get 404
        # Wait for the call in flight (bounded by the per-message step cap), so the pipe is
        # never closed under a coroutine that awaits it.
        async with session.lock:
            session.handle.detach()  # on the loop's thread, before the pipe closes
            await asyncio.to_thread(self._close_handle, session, reason)

    def _close_handle(self, session: LiveSession, reason: str) -> None:
        try:
            session.handle.close()
        finally:
            log.info("session.%s id=%s", reason, session.id)

    async def close_all(self) -> None:
        for session in list(self._sessions.values()):
            await self._aclose(session, reason="stopped")

    # Use -----------------------------------------------------------------------------------

    async def call(self, session: LiveSession, method: str, **kwargs: Any) -> Any:
        """Run one request on the session's worker; a dead worker closes the session."""
        return await self._locked(session, session.handle.acall, method, **kwargs)

    async def _locked(self, session: LiveSession, acall: Any, *args: Any, **kwargs: Any) -> Any:
        async with session.lock:
            if session.id not in self._sessions:
                raise NotFound(f"session {session.id} not found")
            try:
                result = await acall(*args, **kwargs)
            except SimulationError:
                if not getattr(session.handle, "alive", False):
                    with self._guard:
                        self._sessions.pop(session.id, None)
                    await asyncio.to_thread(self._close_handle, session, "crashed")
                raise
            session.touch()
        return result

    def _limit(self, account_id: str, steps: int) -> None:
        with self._guard:
            buckets = self._buckets.get(account_id)
            if buckets is None:
                steps_rate, steps_burst, messages_rate, messages_burst = self._rates
                buckets = self._buckets[account_id] = (
                    TokenBucket(messages_rate, messages_burst),
                    TokenBucket(steps_rate, steps_burst),
                )
            messages, budget = buckets
            now = time.monotonic()
            if not messages.take(1, now):
                raise TooManyRequests(
                    f"more than {messages.rate:g} step messages per second from this account; "
                    "slow down (or send steps=n in one message)"
                )
            if not budget.take(steps, now):
                raise TooManyRequests(
                    f"more than {budget.rate:g} simulation steps per second from this account; "
                    "slow down"
                )

    async def step(
        self,
        session: LiveSession,
        command: dict[str, Any],
        fields: tuple[str, ...] | None = None,
    ) -> bytes:
        """One step message: rate-limited per account, then run on the worker.

        Returns the observation as JSON bytes, as the worker encoded it (only ``fields``, a
        :func:`service.sim.encoding.check_fields` tuple, when given)."""
        steps = int(command.get("steps", 1))
        if not 1 <= steps <= MAX_STEPS_PER_MESSAGE:
            raise InvalidInput(f"steps: 1 to {MAX_STEPS_PER_MESSAGE} per message, got {steps}")
        self._limit(session.account_id, steps)
        raw = await self._locked(session, session.handle.acall_json, "step", fields, **command)
        session.steps += steps
        session.remember(raw)
        return raw

    async def step_batch(
        self,
        session: LiveSession,
        commands: list[dict[str, Any]],
        fields: tuple[str, ...] | None = None,
    ) -> bytes:
        """One message of several step commands (one observation each, a JSON array): one
        message and all of its steps against the rate limits, at most
        ``MAX_STEPS_PER_MESSAGE`` steps in all."""
        steps = sum(int(c.get("steps", 1)) for c in commands)
        if not commands or steps > MAX_STEPS_PER_MESSAGE:
            raise InvalidInput(
                f"batch: 1 to {MAX_STEPS_PER_MESSAGE} steps per message in all, got {steps}"
            )
        self._limit(session.account_id, steps)
        raw = await self._locked(
            session, session.handle.acall_json, "steps", fields, commands=commands
        )
        session.steps += steps
        session.remember(raw, many=True)
        return raw

    # Idle reaper ---------------------------------------------------------------------------

    async def reap_idle(self) -> list[str]:
        now = time.monotonic()
        closed = []
        for session in list(self._sessions.values()):
            if now - session.last_used > self.idle_timeout_s and not session.lock.locked():
                await self._aclose(session, reason="timed_out")
                closed.append(session.id)
        return closed

    async def run_reaper(self, every_s: float) -> None:
        while True:
            await asyncio.sleep(every_s)
            with contextlib.suppress(Exception):
                await self.reap_idle()

    def start_reaper(self) -> None:
        every = max(0.2, min(5.0, self.idle_timeout_s / 4))
        self._reaper = asyncio.get_running_loop().create_task(self.run_reaper(every))

    async def stop(self) -> None:
        if self._reaper is not None:
            self._reaper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reaper
        await self.close_all()
