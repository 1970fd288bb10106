"""Job kinds: what a job of each kind validates in the API and runs in a worker.

A kind is a :class:`JobKind`: ``parse`` turns the request body into a validated wire model
(raising :class:`~service.errors.InvalidInput`), ``authorize`` checks ownership inside the
API's transaction (404 for another account's objects) and ``run`` does the work in the job's
own process. ``run`` does its slow work outside any transaction and returns a *commit*
function; the worker calls it inside the transaction that marks the job succeeded, so a
job's results and its status are committed together or not at all.

Extension point: another module adds a kind (``evaluate``, ``run``) with
``register(JobKind(...))`` at import time and lists itself in :data:`KIND_MODULES`, which the
API and the workers import before they look a kind up.
"""

from __future__ import annotations

import importlib
import json
import math
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from pydantic import BaseModel, Field, ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain.schemas import Model, PersonaRecord
from service.errors import InvalidInput, PersonaError
from service.storage.blobs import BlobStore
from service.storage.models import Account, Demonstration

Commit = Callable[[Session], dict[str, Any]]

# Modules that register further kinds (imported lazily: an absent one never breaks the rest).
KIND_MODULES: list[str] = ["service.domain.evaluations", "service.domain.runs"]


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
    request_model: type[BaseModel]
    # Extra validation beyond the model (e.g. the algorithm's config); returns what is stored.
    normalize: Callable[[BaseModel], dict[str, Any]]
    # Ownership checks in the API transaction; returns the job's driver id (or None).
    authorize: Callable[[Session, Account, dict[str, Any]], str | None]
    run: Callable[[JobContext, dict[str, Any]], Commit]


_KINDS: dict[str, JobKind] = {}


def register(kind: JobKind) -> None:
    _KINDS[kind.name] = kind


def _load_extensions() -> None:
    for module in KIND_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            # Only a kind whose module is absent is optional; a kind that fails to import
            # is a bug and must say so rather than vanish from the list of kinds.
            if exc.name != module:
                raise


def kinds() -> list[str]:
    _load_extensions()
    return sorted(_KINDS)


def get_kind(name: str) -> JobKind:
    _load_extensions()
    kind = _KINDS.get(name)
    if kind is None:
        raise InvalidInput(f"unknown job kind {name!r}; known kinds: {', '.join(kinds())}")
    return kind


def _validation_message(exc: ValidationError) -> str:
    parts = []
    for error in exc.errors():
        where = ".".join(str(p) for p in error.get("loc", ())) or "body"
        parts.append(f"{where}: {error.get('msg')}")
    return "; ".join(parts)


def parse_request(body: dict[str, Any]) -> tuple[JobKind, dict[str, Any]]:
    """Validate a request body fully (before anything is queued)."""
    if not isinstance(body, dict):
        raise InvalidInput("the body must be a JSON object with a 'kind'")
    kind = get_kind(str(body.get("kind", "")))
    try:
        model = kind.request_model.model_validate(body)
    except ValidationError as exc:
        raise InvalidInput(_validation_message(exc)) from exc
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


# Train ----------------------------------------------------------------------------------------


class TrainRequest(Model):
    kind: Literal["train"]
    driver_id: str
    demonstration_ids: list[str] = Field(min_length=1, max_length=1000)
    algorithm: str = Field("gbirl", min_length=1, max_length=40)
    config: dict[str, Any] = Field(default_factory=dict)
    train_fraction: float | None = Field(
        None,
        gt=0,
        lt=1,
        description="Train on the first fraction of each demonstration only (the 70/30 "
        "protocol: evaluate the rest with an evaluation of split 0.7).",
    )


def _train_normalize(model: BaseModel) -> dict[str, Any]:
    assert isinstance(model, TrainRequest)
    try:
        from service.irl import ALGORITHMS, make_config
    except ImportError as exc:  # the library is optional in a stripped-down install
        raise PersonaError(f"training is not available here: {exc}", 503) from exc

    if model.algorithm not in ALGORITHMS:
        raise InvalidInput(
            f"unknown algorithm {model.algorithm!r}; known: {', '.join(sorted(ALGORITHMS))}"
        )
    try:
        config = make_config(model.algorithm, dict(model.config))
    except ValidationError as exc:
        raise InvalidInput(f"config: {_validation_message(exc)}") from exc
    except (ValueError, TypeError) as exc:
        raise InvalidInput(f"config: {exc}") from exc
    request = model.model_dump(mode="json")
    # The resolved config (defaults filled in) is what the job runs and what it records.
    request["config"] = jsonable(config.model_dump(mode="json"))
    request["demonstration_ids"] = list(dict.fromkeys(model.demonstration_ids))
    return request


def _train_authorize(db: Session, account: Account, request: dict[str, Any]) -> str | None:
    from service.domain import demonstrations, drivers

    driver = drivers.get(db, account, request["driver_id"])
    for demo_id in request["demonstration_ids"]:
        demo = demonstrations.get(db, account, demo_id)
        if demo.driver_id != driver.id:
            raise InvalidInput(
                f"demonstration {demo_id} belongs to driver {demo.driver_id}, not to {driver.id}"
            )
    return driver.id


EPISODE_COLUMNS = ("t", "speed", "gap", "leader_speed", "accel")


def _sumo_version() -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-sumo")
    except PackageNotFoundError:
        return None


def _train_run(ctx: JobContext, request: dict[str, Any]) -> Commit:
    from service.domain import controllers
    from service.domain.demonstrations import read_frame
    from service.storage.models import Controller

    job_id, driver_id, algorithm = ctx.job_id, request["driver_id"], request["algorithm"]
    with ctx.read() as db:
        # A retried job whose controller was already committed must not make another.
        existing = db.scalar(select(Controller).where(Controller.job_id == job_id))
        if existing is not None:
            found = existing

            def commit_existing(db: Session) -> dict[str, Any]:
                return controllers.result_links(found)

            return commit_existing
        demos = []
        for demo_id in request["demonstration_ids"]:
            demo = db.get(Demonstration, demo_id)
            if demo is None:
                raise InvalidInput(f"demonstration {demo_id} was deleted before training")
            demos.append(demo)

    from service.irl import Episode, fit, make_config

    ctx.progress("loading", 0.0, message=f"{len(demos)} demonstration(s)")
    episodes = []
    for demo in demos:
        frame = read_frame(ctx.blobs, demo)
        if request.get("train_fraction"):
            frame = frame.iloc[: int(request["train_fraction"] * len(frame))]
        columns = {c: frame[c].to_numpy(dtype=float) for c in EPISODE_COLUMNS if c in frame}
        episodes.append(Episode.from_columns(columns, name=demo.id, driver=driver_id))
    config = make_config(algorithm, dict(request["config"]))

    def on_progress(event: Any) -> None:
        ctx.progress(
            str(getattr(event, "phase", "fit")),
            float(getattr(event, "fraction", 0.0)),
            int(getattr(event, "iteration", 0) or 0),
            getattr(event, "loss", None),
            str(getattr(event, "message", "") or ""),
        )

    fitted = fit(algorithm, episodes, config, progress=on_progress)
    controller = fitted.controller
    blob = controller.to_bytes()
    metrics = jsonable(dict(fitted.metrics or {}))
    history = jsonable(dict(fitted.history or {}))
    history_bytes = json.dumps(history).encode()
    parameters = jsonable(dict(getattr(controller, "parameters", {}) or {}))
    ctx.progress("storing", 1.0, message="storing the controller")

    def commit(db: Session) -> dict[str, Any]:
        # The blobs are written inside the transaction that references them: a deletion
        # checks references under the same write lock, so it cannot remove bytes that this
        # commit is about to point at (identical bytes share one blob).
        sha = ctx.blobs.put(blob)
        history_sha = ctx.blobs.put(history_bytes)
        row = controllers.create_for_job(
            db,
            account_id=ctx.account_id,
            driver_id=driver_id,
            job_id=job_id,
            algorithm=str(getattr(controller, "algorithm", algorithm)),
            sha256=sha,
            parameters=parameters,
            metrics=metrics,
            lineage={
                "job_id": job_id,
                "attempt": ctx.attempt,
                "demonstration_ids": request["demonstration_ids"],
                "algorithm": algorithm,
                "config": request["config"],
                "train_fraction": request.get("train_fraction"),
                # Where the demonstrations were driven, and with which SUMO: a controller
                # learned from simulated driving is only comparable under the same engine.
                "scenarios": sorted(
                    {str(d.meta.get("scenario")) for d in demos if d.meta.get("scenario")}
                ),
                "sumo_version": _sumo_version(),
            },
        )
        artifact = controllers.add_artifact(
            db,
            account_id=ctx.account_id,
            job_id=job_id,
            name="history.json",
            media_type="application/json",
            sha256=history_sha,
            size=len(history_bytes),
        )
        return {**controllers.result_links(row), "artifacts": [artifact.id]}

    return commit


register(
    JobKind(
        name="train",
        request_model=TrainRequest,
        normalize=_train_normalize,
        authorize=_train_authorize,
        run=_train_run,
    )
)


# Record (a synthetic persona) ------------------------------------------------------------------


class RecordRequest(PersonaRecord):
    kind: Literal["record"]
    driver_id: str


def _record_normalize(model: BaseModel) -> dict[str, Any]:
    assert isinstance(model, RecordRequest)
    from service.sim.scenarios import get_scenario

    try:
        get_scenario(model.scenario)
    except PersonaError as exc:
        raise InvalidInput(exc.message) from exc
    return model.model_dump(mode="json")


def _record_authorize(db: Session, account: Account, request: dict[str, Any]) -> str | None:
    from service.domain import drivers

    return drivers.get(db, account, request["driver_id"]).id


def _record_run(ctx: JobContext, request: dict[str, Any]) -> Commit:
    from service.domain import demo_format, demonstrations, personas

    body = PersonaRecord.model_validate(
        {k: v for k, v in request.items() if k not in ("kind", "driver_id")}
    )
    ctx.progress("simulating", 0.0, message=f"{body.model} for {body.duration_s:g} s")
    frame = personas.record_columns(body)
    canonical = demo_format.validate(frame, max_rows=ctx.settings.max_demonstration_rows)
    ctx.progress("storing", 1.0, message=f"{canonical.rows} rows")

    def commit(db: Session) -> dict[str, Any]:
        account = db.get(Account, ctx.account_id)
        assert account is not None
        demo = demonstrations.store(
            db,
            ctx.blobs,
            account,
            request["driver_id"],
            canonical,
            source="persona",
            name=body.name or f"{body.model} persona",
            meta={
                "persona": {"model": body.model, "params": body.params},
                "scenario": body.scenario,
                "seed": body.seed,
                "duration_s": body.duration_s,
                "job_id": ctx.job_id,
            },
        )
        return {"demonstration_id": demo.id, "demonstration": f"/v1/demonstrations/{demo.id}"}

    return commit


register(
    JobKind(
        name="record",
        request_model=RecordRequest,
        normalize=_record_normalize,
        authorize=_record_authorize,
        run=_record_run,
    )
)


def iter_kinds() -> Iterator[JobKind]:
    _load_extensions()
    yield from _KINDS.values()
