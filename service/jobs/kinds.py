"""What the job machinery needs of a job kind, and a registry of kinds.

A kind is a :class:`JobKind`: ``request_model`` validates the request body (the API turns it
into OpenAPI), ``normalize`` adds the validation a model cannot express and returns what the
job stores, ``authorize`` checks ownership inside the API's transaction (404 for another
account's objects), the optional ``admit`` refuses a request the service's settings rule out
(e.g. too few drivers for a population) in the same transaction, and ``run`` does the work
in the job's own process. ``run`` does its slow
work outside any transaction and returns a *commit* function; the worker calls it inside the
transaction that marks the job succeeded, so a job's results and its status are committed
together or not at all.

This package knows no kind by name: the domain defines the kinds and lists them in one
:class:`KindRegistry` (``service.domain.kinds.KINDS``), which the service hands to its
executor; the executor hands it to every attempt (see ``docs/jobs.md``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any, Protocol

from pydantic import BaseModel, ValidationError
from sqlalchemy.orm import Session

from service.errors import InvalidInput
from service.storage.blobs import BlobStore
from service.storage.models import Account

Commit = Callable[[Session], dict[str, Any]]


class Cancelled(Exception):
    """Raised inside a job when its cancel was requested; the job ends ``cancelled``."""


class JobContext(Protocol):
    """What a running job sees (implemented by :class:`service.jobs.worker.Attempt`)."""

    job_id: str
    account_id: str
    attempt: int
    blobs: BlobStore

    @property
    def settings(self) -> Any: ...

    def tx(self) -> AbstractContextManager[Session]: ...

    def read(self) -> AbstractContextManager[Session]:
        """A read-only transaction (loading inputs): takes no write lock."""
        ...

    def progress(
        self,
        phase: str,
        fraction: float,
        iteration: int = 0,
        loss: float | None = None,
        message: str = "",
    ) -> None: ...

    def log(self, message: str, level: str = "info") -> None: ...


@dataclass(frozen=True)
class JobKind:
    name: str
    # The body's model; its ``kind`` field is a ``Literal[name]`` (the union's discriminator).
    request_model: type[BaseModel]
    # Extra validation beyond the model (e.g. the algorithm's config); returns what is stored.
    normalize: Callable[[BaseModel], dict[str, Any]]
    # Ownership checks in the API transaction; returns the job's driver id (or None).
    authorize: Callable[[Session, Account, dict[str, Any]], str | None]
    run: Callable[[JobContext, dict[str, Any]], Commit]
    # Checks that need the settings (``service.config.Settings``), after ``authorize``.
    admit: Callable[[Session, Account, dict[str, Any], Any], None] | None = None


def validation_message(exc: ValidationError) -> str:
    """``field: message; ...`` -- the one-line detail of a 422."""
    parts = []
    for error in exc.errors():
        where = ".".join(str(p) for p in error.get("loc", ())) or "body"
        parts.append(f"{where}: {error.get('msg')}")
    return "; ".join(parts)


class KindRegistry:
    """The kinds a service runs, by name. Built once from an explicit list; immutable.

    Its kinds are module-level objects, so a registry pickles by reference: the local
    executor's spawned processes and Ray's workers receive it with every attempt and import
    the kinds' modules while unpickling it.
    """

    def __init__(self, kinds: Iterable[JobKind]) -> None:
        by_name: dict[str, JobKind] = {}
        for kind in kinds:
            if kind.name in by_name:
                raise ValueError(f"job kind {kind.name!r} is listed twice")
            by_name[kind.name] = kind
        self._by_name = by_name

    def __iter__(self) -> Iterator[JobKind]:
        return iter(self._by_name.values())

    def names(self) -> list[str]:
        return sorted(self._by_name)

    def get(self, name: str) -> JobKind:
        kind = self._by_name.get(name)
        if kind is None:
            known = ", ".join(self.names())
            raise InvalidInput(f"unknown job kind {name!r}; known kinds: {known}")
        return kind

    def of(self, model: BaseModel) -> JobKind:
        """The kind whose request model ``model`` is."""
        for kind in self._by_name.values():
            if type(model) is kind.request_model:
                return kind
        raise InvalidInput(f"no job kind takes a {type(model).__name__}")

    def parse(self, body: Mapping[str, Any] | BaseModel) -> tuple[JobKind, dict[str, Any]]:
        """Validate a request fully (before anything is queued): a body as sent, or a model
        the API already validated. Returns the kind and what the job stores."""
        if isinstance(body, BaseModel):
            kind = self.of(body)
            return kind, kind.normalize(body)
        if not isinstance(body, Mapping):
            raise InvalidInput("the body must be a JSON object with a 'kind'")
        kind = self.get(str(body.get("kind", "")))
        try:
            model = kind.request_model.model_validate(dict(body))
        except ValidationError as exc:
            raise InvalidInput(validation_message(exc)) from exc
        return kind, kind.normalize(model)


def jsonable(value: Any) -> Any:
    """numpy scalars/arrays and non-finite floats into plain JSON."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return jsonable(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bool | int | str) or value is None:
        return value
    return str(value)
