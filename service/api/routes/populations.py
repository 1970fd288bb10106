from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Header, Response
from persona_client.models import JobPublic, PopulationPublic, PopulationsPublic

from service.api.deps import AccountDep, Limit, Offset, ServicesDep
from service.api.download import attachment
from service.api.routes.jobs import BodyAsSent, accepted
from service.domain import jobs, populations
from service.domain.populations import PopulationRequest

router = APIRouter(prefix="/v1/populations", tags=["populations"])

POPULATION_FILE: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/json": {}}, "description": "The population model's JSON."}
}


@router.post("", status_code=202)
def create_population(
    account: AccountDep,
    services: ServicesDep,
    response: Response,
    as_sent: BodyAsSent,
    body: PopulationRequest = Body(  # noqa: B008
        ..., examples=[{"name": "fleet", "driver_ids": ["drv_...", "drv_..."]}]
    ),
    idempotency_key: str | None = Header(None, alias="Idempotency-Key"),
) -> JobPublic:
    """Learn a population model from the account's drivers (a job of kind ``population``);
    its result names the model. Refused (422) below PERSONA_POPULATION_MIN_DRIVERS drivers
    with demonstrations, before any work."""
    job, created = jobs.submit_as(
        services, account, body, "population", idempotency_key=idempotency_key, as_sent=as_sent
    )
    return accepted(response, job, created, f"/v1/jobs/{job.id}")


@router.get("")
def list_populations(
    account: AccountDep, services: ServicesDep, offset: Offset = 0, limit: Limit = 100
) -> PopulationsPublic:
    """The shipped default (``pop_default``, where installed) and the account's models."""
    with services.read() as db:
        rows, count = populations.list_(db, account, offset=offset, limit=limit)
        return PopulationsPublic(data=rows, count=count)


@router.get("/{population_id}")
def get_population(
    population_id: str, account: AccountDep, services: ServicesDep
) -> PopulationPublic:
    with services.read() as db:
        return populations.show(db, account, population_id)


@router.get("/{population_id}/artifact", response_class=Response, responses=POPULATION_FILE)
def population_artifact(population_id: str, account: AccountDep, services: ServicesDep) -> Response:
    """The model as JSON (what :meth:`PopulationModel.from_dict` reads)."""
    with services.read() as db:
        data = populations.artifact(db, services.blobs, account, population_id)
    return attachment(data, "application/json", f"{population_id}.json")


@router.delete("/{population_id}", status_code=204)
def delete_population(population_id: str, account: AccountDep, services: ServicesDep) -> Response:
    """Delete one of the account's models (the shipped default is read-only: 409)."""
    with services.tx() as db:
        populations.delete(db, services.blobs, account, population_id)
    return Response(status_code=204)
