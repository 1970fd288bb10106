from __future__ import annotations

from fastapi import APIRouter, Body, Header, Response
from persona_client.models import JobPublic

from service.api.deps import AccountDep, ServicesDep
from service.api.routes.jobs import BodyAsSent, accepted
from service.domain import jobs
from service.domain.evaluations import EvaluationRequest

router = APIRouter(prefix="/v1/evaluations", tags=["evaluations"])


@router.post("", status_code=202)
def create_evaluation(
    account: AccountDep,
    services: ServicesDep,
    response: Response,
    as_sent: BodyAsSent,
    body: EvaluationRequest = Body(  # noqa: B008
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
    job, created = jobs.submit_as(
        services, account, body, "evaluate", idempotency_key=idempotency_key, as_sent=as_sent
    )
    return accepted(response, job, created, f"/v1/evaluations/{job.id}")


@router.get("/{job_id}")
def get_evaluation(job_id: str, account: AccountDep, services: ServicesDep) -> JobPublic:
    with services.read() as db:
        return jobs.public(jobs.get_of_kind(db, account, job_id, "evaluate", "evaluation"))
