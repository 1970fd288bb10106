"""Runs: controllers driving vehicles among SUMO traffic. A run is a job of kind ``run``; these
routes are its own door (same queue, same Idempotency-Key semantics as ``POST /v1/jobs``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Header, Query, Response
from fastapi.openapi.models import Example
from persona_client.models import JobPublic, JobsPublic

from service.api.deps import AccountDep, Limit, Offset, ServicesDep
from service.api.download import attachment
from service.api.routes.jobs import BodyAsSent, accepted
from service.domain import jobs, runs
from service.domain.runs import RunRequest

router = APIRouter(prefix="/v1/runs", tags=["runs"])

RUN_EXAMPLES: dict[str, Example] = {
    "ring_road": {
        "value": {
            "scenario": "ring_road",
            "controller_ids": ["ctl_..."],
            "count": 5,
            "duration_s": 300,
            "seed": 0,
        }
    },
    "highway_share": {
        "value": {
            "scenario": "highway_straight",
            "controller_ids": ["ctl_...", "ctl_..."],
            "share": 0.2,
            "duration_s": 600,
        }
    },
}


@router.post("", status_code=202)
def create_run(
    account: AccountDep,
    services: ServicesDep,
    response: Response,
    as_sent: BodyAsSent,
    body: RunRequest = Body(..., openapi_examples=RUN_EXAMPLES),  # noqa: B008
    idempotency_key: str | None = Header(None, alias="Idempotency-Key"),
) -> JobPublic:
    """Queue a run: ``count`` vehicles (or a ``share`` of the flow) driven by the controllers
    for ``duration_s``. The finished job's ``result`` holds ``metrics``, ``vehicles``, the
    ``artifacts`` ids and ``fcd`` (download link of SUMO's FCD output)."""
    job, created = jobs.submit_as(
        services, account, body, "run", idempotency_key=idempotency_key, as_sent=as_sent
    )
    return accepted(response, job, created, f"/v1/runs/{job.id}")


@router.get("")
def list_runs(
    account: AccountDep,
    services: ServicesDep,
    status: str | None = Query(
        None, max_length=100, description="queued|running|succeeded|failed|cancelled"
    ),
    offset: Offset = 0,
    limit: Limit = 100,
) -> JobsPublic:
    with services.read() as db:
        rows, count = jobs.list_(db, account, status=status, kind="run", offset=offset, limit=limit)
        return JobsPublic(data=[jobs.public(r) for r in rows], count=count)


@router.get("/{job_id}")
def get_run(job_id: str, account: AccountDep, services: ServicesDep) -> JobPublic:
    with services.read() as db:
        return jobs.public(jobs.get_of_kind(db, account, job_id, "run", "run"))


BUNDLE_FILE: dict[int | str, dict[str, Any]] = {
    200: {
        "content": {"application/zip": {}},
        "description": "bundle.sumocfg, net.net.xml, routes.rou.xml (the run's vehicles), "
        "fcd.xml and metrics.json: `sumo-gui -c bundle.sumocfg` replays the run.",
    }
}


@router.get("/{job_id}/bundle", response_class=Response, responses=BUNDLE_FILE)
def get_run_bundle(job_id: str, account: AccountDep, services: ServicesDep) -> Response:
    """A succeeded run as a SUMO replay bundle (409 while it is not succeeded)."""
    with services.read() as db:
        data = runs.bundle(db, services.blobs, account, job_id)
    return attachment(data, "application/zip", f"{job_id}-bundle.zip")
