"""Live sessions: a SUMO scenario with one ego vehicle, each in its own worker process.

The pool owns the worker handles. It enforces the maximum count (429 beyond
it), closes sessions idle for longer than the timeout, and closes everything
when the service stops, so no SUMO process outlives its session.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from service.errors import NotFound, SimulationError, TooManyRequests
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
    last_used_at: datetime = field(default_factory=lambda: datetime.now(UTC))
    steps: int = 0
    controller_id: str | None = None
    observation: dict[str, Any] | None = None
    # One request at a time talks to a worker: its pipe is a strict request/reply channel.
    lock: threading.Lock = field(default_factory=threading.Lock)

    def touch(self) -> None:
        self.last_used = time.monotonic()
        self.last_used_at = datetime.now(UTC)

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


class SessionPool:
    def __init__(
        self, *, max_sessions: int, idle_timeout_s: float, startup_timeout_s: float
    ) -> None:
        self.max_sessions = max_sessions
        self.idle_timeout_s = idle_timeout_s
        self.startup_timeout_s = startup_timeout_s
        self._sessions: dict[str, LiveSession] = {}
        self._starting = 0
        self._guard = threading.Lock()
        self._reaper: asyncio.Task[None] | None = None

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
        from service.sim.scenarios import get_scenario
        from service.sim.worker import SessionProcess

        info = get_scenario(scenario)  # NotFound before any process starts
        with self._guard:
            if len(self._sessions) + self._starting >= self.max_sessions:
                raise TooManyRequests(
                    f"{self.max_sessions} sessions are open, the maximum; close one "
                    "(DELETE /v1/sessions/{id}) or wait for idle ones to time out"
                )
            self._starting += 1
        try:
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
        finally:
            with self._guard:
                self._starting -= 1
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
            session.observation = handle.observe()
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

    def close(self, account_id: str, session_id: str) -> None:
        session = self.get(account_id, session_id)
        self._close(session, reason="closed")

    def _close(self, session: LiveSession, *, reason: str) -> None:
        with self._guard:
            self._sessions.pop(session.id, None)
        try:
            session.handle.close()
        finally:
            log.info("session.%s id=%s", reason, session.id)

    def close_all(self) -> None:
        for session in list(self._sessions.values()):
            self._close(session, reason="stopped")

    # Use -----------------------------------------------------------------------------------

    def call(self, session: LiveSession, method: str, **kwargs: Any) -> Any:
        """Run one request on the session's worker; a dead worker closes the session."""
        with session.lock:
            if session.id not in self._sessions:
                raise NotFound(f"session {session.id} not found")
            session.touch()
            try:
                result = session.handle.call(method, **kwargs)
            except SimulationError:
                if not getattr(session.handle, "alive", False):
                    self._close(session, reason="crashed")
                raise
            session.touch()
        return result

    def step(self, session: LiveSession, command: dict[str, Any]) -> dict[str, Any]:
        observation = self.call(session, "step", **command)
        session.steps += int(command.get("steps", 1))
        session.observation = observation
        return observation

    # Idle reaper ---------------------------------------------------------------------------

    def reap_idle(self) -> list[str]:
        now = time.monotonic()
        closed = []
        for session in list(self._sessions.values()):
            if now - session.last_used > self.idle_timeout_s and not session.lock.locked():
                self._close(session, reason="timed_out")
                closed.append(session.id)
        return closed

    async def run_reaper(self, every_s: float) -> None:
        while True:
            await asyncio.sleep(every_s)
            with contextlib.suppress(Exception):
                await asyncio.to_thread(self.reap_idle)

    def start_reaper(self) -> None:
        every = max(0.2, min(5.0, self.idle_timeout_s / 4))
        self._reaper = asyncio.get_running_loop().create_task(self.run_reaper(every))

    async def stop(self) -> None:
        if self._reaper is not None:
            self._reaper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reaper
        await asyncio.to_thread(self.close_all)
