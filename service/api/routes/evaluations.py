from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Header, Response

from service.api.deps import AccountDep, ServicesDep
from service.domain import jobs
from service.errors import NotFound
from service.jobs.schemas import JobPublic

router = APIRouter(prefix="/v1/evaluations", tags=["evaluations"])


@router.post("", status_code=202)
def create_evaluation(
    account: AccountDep,
    services: ServicesDep,
    response: Response,
    body: dict[str, Any] = Body(  # noqa: B008
        ...,
        examples=[
            {
                "controller_ids": ["ctl_..."],
                "demonstration_ids": ["dem_..."],
                "split": 0.7,
                "closed_loop": "sumo",
            }
        ],
    ),
    idempotency_key: str | None = Header(None, alias="Idempotency-Key"),
) -> JobPublic:
    """Evaluate controllers against demonstrations in closed loop (a job of kind
    ``evaluate``); its result holds the metrics, and its artifacts the plots."""
    job, created = jobs.submit(
        services, account, {**body, "kind": "evaluate"}, idempotency_key=idempotency_key
    )
    response.status_code = 202 if created else 200
    response.headers["Location"] = f"/v1/evaluations/{job.id}"
    return jobs.public(job)


@router.get("/{job_id}")
def get_evaluation(job_id: str, account: AccountDep, services: ServicesDep) -> JobPublic:
    with services.tx() as db:
        job = jobs.get(db, account, job_id)
        if job.kind != "evaluate":
            raise NotFound(f"evaluation {job_id} not found")
        return jobs.public(job)
