"""Where an environment's SUMO runs: a Persona session over its WebSocket (``remote``), or
libsumo in this process (``local``, provided by the server package).

A back end starts an episode (``start``), steps it with an acceleration (``step``) and
describes its scenario (``describe``: the ``GET /v1/scenarios/{name}`` answer, with the lane
``geometry``); observations are a session's observation dicts either way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from dataclasses import asdict
from typing import Any, Protocol

from persona_client._plugins import load_plugin
from persona_client.spaces import EgoLimits

__all__ = ["Backend", "RemoteBackend", "backend_class", "ego_limits"]

BACKEND_GROUP = "persona_client.backends"
LOCAL_FALLBACK = "service.sim.gym_backend:LocalBackend"


class Backend(Protocol):
    step_length: float
    limits: Mapping[str, float]

    def start(self, seed: int) -> dict[str, Any]: ...

    def step(self, acceleration: float) -> dict[str, Any]: ...

    def describe(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


class RemoteBackend:
    """One Persona session per episode, stepped in lock-step over its WebSocket.

    ``client``: a :class:`persona_client.Client`; else one is made from ``base_url`` and
    ``api_key`` (or ``PERSONA_URL`` / ``PERSONA_API_KEY`` and the user's config, as the client
    finds them). ``session_options`` go to ``create_session`` (``ego``, ``leader_profile``,
    ``step_length``, ``driver_id``). The ego's limits (the action box) are the ones the
    server's scenario description gives its sessions' ego (``ego.limits``).
    """

    def __init__(
        self,
        scenario: str,
        *,
        client: Any = None,
        base_url: str | None = None,
        api_key: str | None = None,
        **session_options: Any,
    ) -> None:
        from persona_client import Client

        self.scenario = scenario
        self._own_client = client is None
        self.client = client if client is not None else Client(base_url, api_key)
        self.options = session_options
        self.step_length = float(session_options.get("step_length") or 0.1)
        self._session_id: str | None = None
        self._stream_context: AbstractContextManager[Any] | None = None
        self._stream: Any = None
        self._description: dict[str, Any] | None = None
        try:
            self.limits: Mapping[str, float] = ego_limits(self.describe())
        except BaseException:
            if self._own_client:
                self.client.close()
            raise

    def start(self, seed: int) -> dict[str, Any]:
        self._end_session()
        session = self.client.create_session(self.scenario, seed=seed, **self.options)
        self._session_id = session.id
        self.step_length = float(session.step_length)
        self._stream_context = self.client.stream(session.id)
        self._stream = self._stream_context.__enter__()
        return dict(session.observation or {})

    def step(self, acceleration: float) -> dict[str, Any]:
        if self._stream is None:
            raise RuntimeError("the episode has not started: call reset() first")
        return dict(self._stream.step(acceleration=float(acceleration)))

    def describe(self) -> dict[str, Any]:
        if self._description is None:
            self._description = self.client.scenario(self.scenario)
        return self._description

    def _end_session(self) -> None:
        context, session_id = self._stream_context, self._session_id
        self._stream_context = self._stream = self._session_id = None
        if context is not None:
            context.__exit__(None, None, None)
        if session_id is not None:
            self.client.delete_session(session_id)

    def close(self) -> None:
        try:
            self._end_session()
        finally:
            if self._own_client:
                self.client.close()


def ego_limits(description: Mapping[str, Any]) -> dict[str, float]:
    """``max_accel``, ``max_decel`` and ``max_speed`` of the ego of a scenario description
    (``GET /v1/scenarios/{name}``); a server too old to describe them drove its sessions with
    :class:`~persona_client.spaces.EgoLimits`' defaults."""
    given = (description.get("ego") or {}).get("limits")
    if given is None:
        return asdict(EgoLimits())
    return {key: float(given[key]) for key in ("max_accel", "max_decel", "max_speed")}


def backend_class(name: str) -> Callable[..., Backend]:
    """The back end called ``name``: ``remote`` here, ``local`` from the server package."""
    if name == "remote":
        return RemoteBackend
    if name != "local":
        raise ValueError(f"backend must be 'local' or 'remote', got {name!r}")
    found: Callable[..., Backend] = load_plugin(
        BACKEND_GROUP,
        name,
        LOCAL_FALLBACK,
        "the local back end (libsumo in this process)",
    )
    return found
