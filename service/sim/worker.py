"""A :class:`~service.sim.simulation.Simulation` in its own process (API-process side).

libsumo holds one simulation per process and is not thread-safe, so every live SUMO gets a
process of its own, started with the multiprocessing *spawn* context (a fresh interpreter: no
inherited locks, threads or sockets from the API process) and driven over one ``Pipe``. This
module never imports libsumo; only the child does, inside :func:`_child_main`.

Protocol (:mod:`service.sim.pipe`): the parent sends one tagged request frame, JSON for the
calls answered as JSON (a step command is a few numbers: no pickle either way) and a pickle for
the rest; the child answers one frame: a tag byte, then either the pickle of ``("ok", result)``
/ ``("err", error_class_name, message)`` (tag ``P``) or, for a JSON request, the result's JSON
text (tag ``J``, see :func:`encode_json`). The JSON reply is what the API forwards to a client
as it is: the observation is encoded once, in the session's own process, and the API process
(which serves every session) neither unpickles nor re-encodes it. ``steps`` (a list of step
commands, one observation each) is served by the child itself: several steps for one round
trip. The child reads its requests straight from the descriptor, one ``read`` a request.

:meth:`SessionProcess.acall` is the same round trip for an asyncio event loop: the request is
written (a few hundred bytes, the socket never fills in a strict request/reply exchange) and
the reply read by a reader callback on the pipe's file descriptor (non-blocking from then on,
watched for as long as the handle lives), so the loop serves other clients while SUMO steps
and no thread is held. A large reply (a recording) is unpickled in a thread.

No SUMO is ever left behind:

- :meth:`SessionProcess.close` asks the child to exit, then terminates, then kills it;
- a ``weakref.finalize`` (which also runs at interpreter exit) does the same for a handle that
  is dropped or never closed;
- the child exits by itself when the parent goes away: ``recv`` raises ``EOFError`` once the
  parent's pipe end is closed (the parent died), and a watchdog thread checks the parent pid in
  case the child is busy inside a long call.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
import os
import pickle
import threading
import time
import weakref
from collections.abc import Sequence
from typing import Any

import orjson

from service.errors import InvalidInput, NotFound, PersonaError, SimulationError, SumoNotFound
from service.sim.encoding import encode_json
from service.sim.pipe import (
    JSON,
    PICKLED,
    AsyncFrames,
    BlockingFrames,
    decode_request,
    encode_request,
    write_frame,
)
from service.sim.scenarios import get_scenario

__all__ = ["SessionProcess"]

# Methods whose result is an observation or a list of them, so it can be sent as JSON.
_OBSERVATION_METHODS = frozenset({"step", "observe", "steps"})


_CTX = mp.get_context("spawn")
_WATCHDOG_PERIOD = 0.5  # s between parent-pid checks in the child


def _watchdog(parent_pid: int) -> None:
    # Runs in a daemon thread of the child; it never touches libsumo (not thread-safe).
    while True:
        time.sleep(_WATCHDOG_PERIOD)
        if os.getppid() != parent_pid:
            os._exit(3)


def _child_main(conn: Any, parent_pid: int, kwargs: dict[str, Any]) -> None:
    """Entry point of the worker process: build the Simulation, then serve calls until EOF."""
    threading.Thread(target=_watchdog, args=(parent_pid,), daemon=True).start()
    sim = None
    try:
        from service.sim.simulation import Simulation  # noqa: PLC0415 - child only

        sim = Simulation(**kwargs)
        conn.send(("ok", sim.info_dict()))
    except BaseException as exc:  # noqa: BLE001 - report every start-up failure to the parent
        with contextlib.suppress(Exception):
            conn.send(("err", type(exc).__name__, f"{exc}"))
        if sim is not None:
            sim.close()
        conn.close()
        return
    try:
        _serve_forever(sim, conn.fileno())
    finally:
        sim.close()
        with contextlib.suppress(Exception):
            conn.close()


def _serve_forever(sim: Any, fd: int) -> None:
    """Answer requests on ``fd`` until the parent says ``close`` or goes away."""
    requests = BlockingFrames(fd)
    while True:
        try:
            method, kw, fields, as_json = decode_request(requests.next())
        except (EOFError, OSError):
            return  # the parent is gone
        if method == "close":
            return
        try:
            result = _serve(sim, method, kw)
            if as_json and method in _OBSERVATION_METHODS:
                reply = JSON + encode_json(result, fields)
            else:
                reply = PICKLED + pickle.dumps(("ok", result), pickle.HIGHEST_PROTOCOL)
            write_frame(fd, reply)
        except (EOFError, OSError, BrokenPipeError):
            return
        except BaseException as exc:  # noqa: BLE001 - errors go back over the pipe
            try:
                write_frame(fd, PICKLED + pickle.dumps(("err", type(exc).__name__, f"{exc}")))
            except OSError:
                return


def _serve(sim: Any, method: str, kw: dict[str, Any]) -> Any:
    """Run one call on the child's Simulation."""
    if method == "steps":
        # One observation per command; the commands were validated (and their steps counted
        # against the per-message cap) by the caller.
        return [dict(sim.step(**command)) for command in kw["commands"]]
    if method.startswith("_"):
        raise SimulationError(f"unknown session method {method!r}")
    fn = getattr(sim, method, None)
    if fn is None or not callable(fn):
        raise SimulationError(f"unknown session method {method!r}")
    return fn(**kw)


def _shutdown(proc: Any, conn: Any, timeout: float) -> None:
    """Make sure ``proc`` is gone: polite close, then SIGTERM, then SIGKILL."""
    with contextlib.suppress(Exception):
        if proc.is_alive():
            conn.send_bytes(encode_request("close", {}, None, as_json=False))
    with contextlib.suppress(Exception):
        proc.join(timeout)
    if proc.is_alive():
        proc.terminate()
        proc.join(1.0)
    if proc.is_alive():
        proc.kill()
        proc.join(1.0)
    with contextlib.suppress(Exception):
        conn.close()


# Replies larger than this are unpickled in a thread rather than on the event loop.
_BIG_REPLY = 256 * 1024


# Error classes re-raised as themselves in the parent; anything else becomes SimulationError.
_ERRORS: dict[str, type[PersonaError]] = {
    "NotFound": NotFound,
    "SumoNotFound": SumoNotFound,
    "SimulationError": SimulationError,
    "InvalidInput": InvalidInput,
}


class SessionProcess:
    """Handle to one worker process running one :class:`Simulation`.

    Not thread-safe (one pipe): serialise calls per handle. Use :meth:`start` to create one.
    """

    def __init__(self, proc: Any, conn: Any, info: dict[str, Any]) -> None:
        self._proc = proc
        self._conn = conn
        self.info = info
        self._closed = False
        # Replies still in the pipe for calls whose caller went away (an awaiting coroutine
        # cancelled): read and dropped before the next call, so replies never shift by one.
        self._owed = 0
        self._reader: AsyncFrames | None = None
        self._finalizer = weakref.finalize(self, _shutdown, proc, conn, 1.0)

    @classmethod
    def start(
        cls,
        scenario: str,
        *,
        seed: int | None = None,
        step_length: float | None = None,
        ego: dict[str, Any] | None = None,
        leader_profile: Sequence[float] | None = None,
        controller: bytes | None = None,
        startup_timeout: float = 60.0,
    ) -> SessionProcess:
        """Start a worker with the scenario loaded and the ego inserted (blocks until ready).

        Arguments are those of :class:`~service.sim.simulation.Simulation` (``controller``: a
        serialized controller artifact that drives steps given without a command).

        Raises :class:`~service.errors.NotFound` for an unknown scenario and
        :class:`~service.errors.SimulationError` (with the worker's message) if SUMO fails.
        """
        get_scenario(scenario)  # fail fast, in this process, with NotFound
        kwargs = {
            "scenario": scenario,
            "seed": seed,
            "step_length": step_length,
            "ego": ego,
            "leader_profile": list(leader_profile) if leader_profile is not None else None,
            "controller": controller,
        }
        parent_conn, child_conn = _CTX.Pipe(duplex=True)
        proc = _CTX.Process(
            target=_child_main,
            args=(child_conn, os.getpid(), kwargs),
            name=f"persona-sim-{scenario}",
            daemon=True,
        )
        proc.start()
        # Only the child may hold its end: then its death shows up here as EOF, and ours there.
        child_conn.close()
        try:
            if not parent_conn.poll(startup_timeout):
                raise SimulationError(
                    f"SUMO worker for {scenario!r} not ready within {startup_timeout:.0f} s"
                )
            reply = parent_conn.recv()
        except SimulationError:
            _shutdown(proc, parent_conn, 0.5)
            raise
        except (EOFError, OSError) as exc:
            _shutdown(proc, parent_conn, 0.5)
            raise SimulationError(
                f"SUMO worker for {scenario!r} died during start-up (exit code {proc.exitcode})"
            ) from exc
        if reply[0] != "ok":
            _shutdown(proc, parent_conn, 2.0)
            error = _ERRORS.get(reply[1], SimulationError)
            # Bad input keeps its own message (it names the field); SUMO failures say where.
            raise error(reply[2] if error is InvalidInput else f"SUMO worker failed: {reply[2]}")
        return cls(proc, parent_conn, reply[1])

    # ---------------------------------------------------------------- calls
    def call(self, method: str, **kwargs: Any) -> Any:
        """Call ``Simulation.<method>(**kwargs)`` in the worker and return its result."""
        return self._decode(self._call(encode_request(method, kwargs, None, as_json=False)))

    def call_json(self, method: str, fields: tuple[str, ...] | None = None, **kwargs: Any) -> bytes:
        """:meth:`call` for ``step``/``observe``/``steps``: the result as JSON bytes, limited
        to ``fields`` (:mod:`service.sim.encoding`)."""
        return self._json(self._call(encode_request(method, kwargs, fields, as_json=True)))

    def _call(self, request: bytes) -> bytes:
        if self._closed:
            raise SimulationError("the session process is closed")
        if self._reader is not None and self._reader.attached:
            raise SimulationError("this session is driven by an event loop: use acall")
        try:
            while self._owed:
                self._conn.recv_bytes()
                self._owed -= 1
            self._conn.send_bytes(request)
            return self._conn.recv_bytes()
        except (EOFError, OSError, BrokenPipeError) as exc:
            self.close(timeout=0.5)
            raise SimulationError(
                f"the SUMO worker died (exit code {self._proc.exitcode})"
            ) from exc

    async def acall(self, method: str, **kwargs: Any) -> Any:
        """:meth:`call` without blocking the running event loop (and without a thread).

        The request must be small (it is written at once; the pipe is empty between calls).
        Callers serialise calls per handle, as for :meth:`call`. Once used, the handle stays
        with this loop: :meth:`detach` on the loop before :meth:`close` from elsewhere.
        """
        frame = await self._acall(encode_request(method, kwargs, None, as_json=False))
        if len(frame) > _BIG_REPLY:
            return await asyncio.to_thread(self._decode, frame)
        return self._decode(frame)

    async def acall_json(
        self, method: str, fields: tuple[str, ...] | None = None, **kwargs: Any
    ) -> bytes:
        """:meth:`call_json` on the event loop, as :meth:`acall`: the bytes are not decoded."""
        return self._json(await self._acall(encode_request(method, kwargs, fields, as_json=True)))

    async def _acall(self, request: bytes) -> bytes:
        if self._closed:
            raise SimulationError("the session process is closed")
        loop = asyncio.get_running_loop()
        reader = self._reader
        if reader is None or not reader.attached or reader.loop is not loop:
            reader = self._reader = AsyncFrames(self._conn.fileno(), loop)
        try:
            while self._owed:
                await reader.next()
                self._owed -= 1
            reader.write(request)
            self._owed += 1
            frame = await reader.next()
            self._owed -= 1
        except (EOFError, OSError, BrokenPipeError) as exc:
            self.detach()
            await asyncio.to_thread(self.close, 0.5)
            raise SimulationError(
                f"the SUMO worker died (exit code {self._proc.exitcode})"
            ) from exc
        return frame

    def detach(self) -> None:
        """Stop the event loop watching this handle's pipe (call it on the loop's thread)."""
        if self._reader is not None:
            self._reader.detach()

    @staticmethod
    def _decode(frame: bytes) -> Any:
        if frame[:1] == JSON:
            return orjson.loads(frame[1:])
        reply = pickle.loads(frame[1:])
        if reply[0] == "ok":
            return reply[1]
        raise _ERRORS.get(reply[1], SimulationError)(reply[2])

    @classmethod
    def _json(cls, frame: bytes) -> bytes:
        if frame[:1] == JSON:
            return frame[1:]
        # An error (or a result that is not an observation): raised or returned as JSON.
        return orjson.dumps(cls._decode(frame))

    def step(self, **command: Any) -> dict[str, Any]:
        """One (or ``steps``) simulation steps; see :meth:`Simulation.step`."""
        return self.call("step", **command)

    def steps(self, commands: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """One step per command in one round trip; the observation after each."""
        return self.call("steps", commands=list(commands))

    def observe(self) -> dict[str, Any]:
        return self.call("observe")

    def recording(self) -> dict[str, list[Any]]:
        return self.call("recording")

    # ---------------------------------------------------------------- lifecycle
    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return (not self._closed) and self._proc.is_alive()

    def close(self, timeout: float = 5.0) -> None:
        """End the worker (polite, then terminate, then kill). Idempotent, never raises."""
        if self._closed:
            return
        self._closed = True
        self._finalizer.detach()
        _shutdown(self._proc, self._conn, timeout)

    def __enter__(self) -> SessionProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "alive" if self.alive else "closed"
        return f"<SessionProcess {self.info.get('scenario')} pid={self.pid} {state}>"
