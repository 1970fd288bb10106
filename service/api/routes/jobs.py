from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Header, Query, Request, Response
from fastapi.openapi.models import Example
from fastapi.responses import StreamingResponse
from persona_client.models import JobPublic, JobsPublic
from starlette.concurrency import run_in_threadpool

from service.api.deps import AccountDep, AfterEventId, LastEventId, Limit, Offset, ServicesDep
from service.domain import jobs
from service.domain.kinds import JobRequest
from service.jobs import queue

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

SUBMIT_EXAMPLES: dict[str, Example] = {
    "train": {
        "value": {
            "kind": "train",
            "driver_id": "drv_...",
            "demonstration_ids": ["dem_..."],
            "algorithm": "gbirl",
            "config": {},
        }
    },
    "record": {
        "value": {
            "kind": "record",
            "driver_id": "drv_...",
            "scenario": "leader_replay",
            "model": "IDM",
            "params": {"tau": 1.2},
            "duration_s": 120,
        }
    },
    "population": {"value": {"kind": "population", "name": "fleet"}},
}


async def _body_as_sent(request: Request) -> dict[str, Any]:
    # FastAPI has read (and cached) the body to validate it; the Idempotency-Key compares
    # bodies as sent, not as the model reads them (defaults, 1 against 1.0).
    try:
        body = json.loads(await request.body())
    except ValueError:
        return {}  # empty or not JSON: the body's own validation answers 422
    return body if isinstance(body, dict) else {}


BodyAsSent = Annotated[dict[str, Any], Depends(_body_as_sent)]


@router.post("", status_code=202)
def create_job(
    account: AccountDep,
    services: ServicesDep,
    response: Response,
    as_sent: BodyAsSent,
    body: JobRequest = Body(..., discriminator="kind", openapi_examples=SUBMIT_EXAMPLES),  # noqa: B008
    idempotency_key: str | None = Header(None, alias="Idempotency-Key"),
) -> JobPublic:
    """Queue a job (``kind``: train | record | evaluate | run | population). 202 with the
    new job; 200 with the earlier job when the same Idempotency-Key comes with the same body
    (409 with another body)."""
    job, created = jobs.submit(
        services, account, body, idempotency_key=idempotency_key, as_sent=as_sent
    )
    return accepted(response, job, created, f"/v1/jobs/{job.id}")


def accepted(response: Response, job: Any, created: bool, location: str) -> JobPublic:
    """202 for a new job, 200 for the earlier one an Idempotency-Key names again."""
    response.status_code = 202 if created else 200
    response.headers["Location"] = location
    return jobs.public(job)


@router.get("")
def list_jobs(
    account: AccountDep,
    services: ServicesDep,
    status: str | None = Query(
        None, max_length=100, description="queued|running|succeeded|failed|cancelled"
    ),
    kind: str | None = Query(None, max_length=100),
    driver_id: str | None = Query(None, max_length=100),
    offset: Offset = 0,
    limit: Limit = 100,
) -> JobsPublic:
    with services.read() as db:
        rows, count = jobs.list_(
            db, account, status=status, kind=kind, driver_id=driver_id, offset=offset, limit=limit
        )
        return JobsPublic(data=[jobs.public(r) for r in rows], count=count)


@router.get("/{job_id}")
def get_job(job_id: str, account: AccountDep, services: ServicesDep) -> JobPublic:
    with services.read() as db:
        return jobs.public(jobs.get(db, account, job_id))


@router.post("/{job_id}/cancel")
def cancel_job(job_id: str, account: AccountDep, services: ServicesDep) -> JobPublic:
    """Cancel: a queued job at once, a running one within seconds (no retry)."""
    return jobs.public(jobs.cancel(services, account, job_id))


@router.get(
    "/{job_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def job_events(
    job_id: str,
    account: AccountDep,
    services: ServicesDep,
    after: AfterEventId = 0,
    follow: bool = Query(True, description="Keep streaming until the job finishes."),
    timeout_s: float = Query(600.0, gt=0, le=3600, description="Longest the stream stays open."),
    last_event_id: LastEventId = None,
) -> StreamingResponse:
    """Server-sent events (``status``, ``progress``, ``log``), each with its event id;
    ends with an ``end`` event once the job finished (or when ``timeout_s`` ran out)."""

    def read(since: int) -> tuple[list[Any], str]:
        with services.read() as db:
            job = jobs.get(db, account, job_id)
            return jobs.events(db, job_id, after=since), job.status

    if last_event_id is not None:
        after = max(after, last_event_id)
    first = await run_in_threadpool(read, after)  # 404 before the stream starts

    async def stream() -> AsyncIterator[bytes]:
        since = after
        batch, status = first
        deadline = time.monotonic() + timeout_s
        last_sent = time.monotonic()
        while True:
            for event in batch:
                since = event.id
                yield _sse(event.kind, event.model_dump_json(), event.id)
            if batch:
                last_sent = time.monotonic()
            if len(batch) < 500 and (status in queue.TERMINAL or not follow):
                break
            if time.monotonic() > deadline:
                break
            if time.monotonic() - last_sent > 15:
                yield b": keep-alive\n\n"  # proxies close silent connections
                last_sent = time.monotonic()
            if len(batch) < 500:
                await asyncio.sleep(0.5)
            batch, status = await run_in_threadpool(read, since)
        yield _sse("end", json.dumps({"job_id": job_id, "status": status}), None)

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


def _sse(event: str, data: str, event_id: int | None) -> bytes:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {data}\n\n".encode()
