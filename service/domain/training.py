"""Training a controller (the ``train`` job kind): validated in the API, fitted in a worker.

The job loads the named demonstrations, fits the algorithm of :mod:`service.irl` on them and
commits the controller, its lineage and the fit's history in the transaction that marks the
job succeeded.
"""

from __future__ import annotations

import json
from typing import Any

from persona_client.models import TrainRequest
from pydantic import BaseModel, ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain import controllers, demonstrations, drivers, populations
from service.errors import InvalidInput, PersonaError
from service.jobs.kinds import Commit, JobContext, JobKind, jsonable, validation_message
from service.storage.models import Account, Controller, Demonstration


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
        raise InvalidInput(f"config: {validation_message(exc)}") from exc
    except (ValueError, TypeError) as exc:
        raise InvalidInput(f"config: {exc}") from exc
    if model.population is not None:
        populations.check_train_request(model.algorithm, dict(model.config), config)
    request = model.model_dump(mode="json")
    # The resolved config (defaults filled in) is what the job runs and what it records.
    request["config"] = jsonable(config.model_dump(mode="json"))
    request["demonstration_ids"] = list(dict.fromkeys(model.demonstration_ids))
    return request


def _train_authorize(db: Session, account: Account, request: dict[str, Any]) -> str | None:
    driver = drivers.get(db, account, request["driver_id"])
    for demo_id in request["demonstration_ids"]:
        demo = demonstrations.get(db, account, demo_id)
        if demo.driver_id != driver.id:
            raise InvalidInput(
                f"demonstration {demo_id} belongs to driver {demo.driver_id}, not to {driver.id}"
            )
    if request.get("population"):
        # Stored as the id it names ("default": pop_default), so the job reads that one.
        request["population"] = populations.resolve(db, account, request["population"])
    return driver.id


def _sumo_version() -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-sumo")
    except PackageNotFoundError:
        return None


def _lineage(
    ctx: JobContext, request: dict[str, Any], demos: list[Demonstration]
) -> dict[str, Any]:
    return {
        "job_id": ctx.job_id,
        "attempt": ctx.attempt,
        "demonstration_ids": request["demonstration_ids"],
        "algorithm": request["algorithm"],
        "config": request["config"],
        "train_fraction": request.get("train_fraction"),
        # Where the demonstrations were driven, and with which SUMO: a controller learned
        # from simulated driving is only comparable under the same engine.
        "scenarios": sorted({str(d.meta.get("scenario")) for d in demos if d.meta.get("scenario")}),
        "sumo_version": _sumo_version(),
    }


def _with_population(
    lineage: dict[str, Any], population: populations.Loaded | None, episodes: list[Any]
) -> dict[str, Any]:
    """The lineage whose config carries the population's prior for these episodes: the
    config the fit runs, and the controller records, names the model as its source."""
    if population is None:
        return lineage
    prior = population.model.intent_prior(episodes, source=population.id)
    return {
        **lineage,
        "config": populations.with_intent_prior(lineage["config"], prior),
        "population_id": population.id,
        "population": population.lineage(),
    }


def _fit_progress(ctx: JobContext) -> Any:
    def on_progress(event: Any) -> None:
        ctx.progress(
            str(getattr(event, "phase", "fit")),
            float(getattr(event, "fraction", 0.0)),
            int(getattr(event, "iteration", 0) or 0),
            getattr(event, "loss", None),
            str(getattr(event, "message", "") or ""),
        )

    return on_progress


def _train_run(ctx: JobContext, request: dict[str, Any]) -> Commit:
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
        # Deleted or unreadable since the job was queued: the job fails, saying which.
        population = (
            populations.load(db, ctx.blobs, ctx.account_id, request["population"])
            if request.get("population")
            else None
        )

    from service.irl import fit, make_config

    ctx.progress("loading", 0.0, message=f"{len(demos)} demonstration(s)")
    episodes = demonstrations.episodes(ctx.blobs, demos, request.get("train_fraction"))
    lineage = _with_population(_lineage(ctx, request, demos), population, episodes)
    config = make_config(algorithm, dict(lineage["config"]))
    fitted = fit(algorithm, episodes, config, progress=_fit_progress(ctx))
    controller = fitted.controller
    # which form the controller took (GBIRL's is a Q-policy, or Krauss on overwhelming evidence)
    lineage = {**lineage, "controller_kind": controller.kind}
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
            lineage=lineage,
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
        result = {**controllers.result_links(row), "artifacts": [artifact.id]}
        if population is not None:
            result["population_id"] = population.id
        return result

    return commit


KIND = JobKind(
    name="train",
    request_model=TrainRequest,
    normalize=_train_normalize,
    authorize=_train_authorize,
    run=_train_run,
)
