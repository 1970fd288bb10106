"""Jobs: submitting, reading, listing, cancelling, and their event log.

A job row is committed before any executor can see it (executors only claim from the
database), so accepting a job and losing it are impossible at the same time. Validation
(request shape, the algorithm's config, ownership, quotas) happens before the row exists.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping
from typing import Any

from persona_client.models import JobEventPublic, JobPublic, JobWorker
from pydantic import BaseModel
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.domain.context import ServiceContext
from service.domain.ownership import get_owned, page
from service.errors import Conflict, InvalidInput, NotFound, TooManyRequests
from service.jobs import queue
from service.jobs.kinds import KindRegistry
from service.storage.models import Account, Job, JobEvent, new_id

log = logging.getLogger("persona.jobs")

MAX_IDEMPOTENCY_KEY = 200


def request_hash(body: Mapping[str, Any]) -> str:
    """Canonical JSON of the body as sent: key order and whitespace do not matter."""
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()


def _by_key(db: Session, account: Account, key: str) -> Job | None:
    return db.scalar(select(Job).where(Job.account_id == account.id, Job.idempotency_key == key))


def _replay(job: Job, digest: str, key: str) -> Job:
    if job.request_hash != digest:
        raise Conflict(
            f"Idempotency-Key {key!r} was already used for job {job.id} with a different "
            "body; use a new key for a new job"
        )
    return job


def _check_quota(db: Session, services: ServiceContext, account: Account) -> None:
    settings = services.settings
    # Concurrent submissions of one account count one after the other (PostgreSQL; SQLite's
    # write transactions are serial anyway), so none slips past the limit.
    db.execute(select(Account.id).where(Account.id == account.id).with_for_update())
    counts = dict(
        db.execute(
            select(Job.status, func.count())
            .where(Job.account_id == account.id, Job.status.in_(queue.ACTIVE))
            .group_by(Job.status)
        ).all()
    )
    queued, running = counts.get(queue.QUEUED, 0), counts.get(queue.RUNNING, 0)
    queued_limit = settings.max_queued_jobs_per_account
    running_limit = settings.max_running_jobs_per_account
    active_limit = settings.max_active_jobs_per_account
    # Running jobs beyond the running quota cannot exist (claims skip such accounts), so the
    # queued and the active (queued + running) quotas are what a submission can exceed.
    if queued >= queued_limit or queued + running >= active_limit:
        raise TooManyRequests(
            f"this account already has {queued} queued job(s) (limit {queued_limit}) and "
            f"{running} running (limit {running_limit}), {queued + running} active "
            f"(limit {active_limit}, PERSONA_MAX_ACTIVE_JOBS_PER_ACCOUNT); wait for some "
            "to finish or cancel them"
        )


def _as_sent(kinds: KindRegistry, body: Mapping[str, Any] | BaseModel) -> Mapping[str, Any]:
    if isinstance(body, BaseModel):
        # The fields the caller gave (defaults they left out stay out), plus the kind.
        return {**body.model_dump(mode="json", exclude_unset=True), "kind": kinds.of(body).name}
    return body


def submit(
    services: ServiceContext,
    account: Account,
    body: Mapping[str, Any] | BaseModel,
    *,
    idempotency_key: str | None = None,
    as_sent: Mapping[str, Any] | None = None,
) -> tuple[Job, bool]:
    """Validate and queue a job. Returns ``(job, created)``; ``created`` is False when the
    Idempotency-Key named an earlier job with the same body.

    ``body`` is a body as sent (validated here) or a request model the API already
    validated; ``as_sent`` is then the JSON body it was read from. The Idempotency-Key
    compares bodies as sent, so a replay matches jobs submitted before the API typed its
    bodies, and a body that differs only in ``1`` against ``1.0`` is another body, as ever."""
    if idempotency_key is not None:
        idempotency_key = idempotency_key.strip()
        if not idempotency_key or len(idempotency_key) > MAX_IDEMPOTENCY_KEY:
            raise InvalidInput(f"Idempotency-Key must be 1..{MAX_IDEMPOTENCY_KEY} characters")
    digest = request_hash(as_sent if as_sent is not None else _as_sent(services.kinds, body))
    if idempotency_key:
        with services.tx() as db:
            earlier = _by_key(db, account, idempotency_key)
            if earlier is not None:
                return _replay(earlier, digest, idempotency_key), False
    # Slow validation (the algorithm's config, scenario files) before the write lock is taken.
    kind, request = services.kinds.parse(body)
    try:
        with services.tx() as db:
            if idempotency_key:
                earlier = _by_key(db, account, idempotency_key)
                if earlier is not None:
                    return _replay(earlier, digest, idempotency_key), False
            driver_id = kind.authorize(db, account, request)
            if kind.admit is not None:
                kind.admit(db, account, request, services.settings)
            _check_quota(db, services, account)
            job = Job(
                id=new_id("job"),
                account_id=account.id,
                kind=kind.name,
                status=queue.QUEUED,
                driver_id=driver_id,
                request=request,
                idempotency_key=idempotency_key,
                request_hash=digest,
                max_attempts=services.settings.max_attempts,
                progress=0.0,
                phase="",
                iteration=0,
                attempts=0,
                cancel_requested=False,
                result={},
                created_at=queue.now(),
            )
            db.add(job)
            db.flush()
            queue.add_event(db, job.id, "status", {"status": queue.QUEUED, "attempts": 0})
    except IntegrityError:
        # A concurrent request with the same key won the race (PostgreSQL; SQLite serializes).
        if not idempotency_key:
            raise
        with services.tx() as db:
            earlier = _by_key(db, account, idempotency_key)
            if earlier is None:
                raise
            return _replay(earlier, digest, idempotency_key), False
    log.info("job.queued id=%s kind=%s account=%s", job.id, job.kind, account.id)
    executor = services.executor
    if executor is not None and hasattr(executor, "wake"):
        executor.wake()
    return job, True


def get(db: Session, account: Account, job_id: str) -> Job:
    return get_owned(db, Job, account, job_id, "job")


def list_(
    db: Session,
    account: Account,
    *,
    status: str | None = None,
    kind: str | None = None,
    driver_id: str | None = None,
    offset: int = 0,
    limit: int = 100,
) -> tuple[list[Job], int]:
    query = select(Job).where(Job.account_id == account.id)
    if status:
        if status not in queue.STATUSES:
            raise InvalidInput(f"unknown status {status!r}; use one of {', '.join(queue.STATUSES)}")
        query = query.where(Job.status == status)
    if kind:
        query = query.where(Job.kind == kind)
    if driver_id:
        query = query.where(Job.driver_id == driver_id)
    return page(db, query, Job.created_at.desc(), Job.id.desc(), offset=offset, limit=limit)


def cancel(services: ServiceContext, account: Account, job_id: str) -> Job:
    """A queued job is cancelled at once; a running one is flagged and its executor ends
    its process (within a few seconds) and marks it cancelled. Cancelling a cancelled job
    is a no-op; a job that already succeeded or failed cannot be cancelled (409)."""
    with services.tx() as db:
        job = get(db, account, job_id)
        if job.status == queue.CANCELLED:
            return job
        if job.status in queue.TERMINAL:
            raise Conflict(f"job {job_id} already {job.status}; it cannot be cancelled")
        job.cancel_requested = True
        if job.status == queue.QUEUED:
            queue._close(db, job, queue.CANCELLED, error="cancelled by request")
        else:
            queue.add_event(db, job.id, "log", {"level": "info", "message": "cancel requested"})
        db.flush()
    log.info("job.cancel_requested id=%s status=%s", job.id, job.status)
    executor = services.executor
    if executor is not None and hasattr(executor, "wake"):
        executor.wake()
    return job


def events(db: Session, job_id: str, *, after: int = 0, limit: int = 500) -> list[JobEventPublic]:
    rows = db.scalars(
        select(JobEvent)
        .where(JobEvent.job_id == job_id, JobEvent.id > after)
        .order_by(JobEvent.id)
        .limit(limit)
    )
    return [JobEventPublic.model_validate(r) for r in rows]


def public(job: Job) -> JobPublic:
    links = {"self": f"/v1/jobs/{job.id}", "events": f"/v1/jobs/{job.id}/events"}
    for key in ("controller", "demonstration", "population"):
        value = (job.result or {}).get(key)
        if isinstance(value, str):
            links[key] = value
    worker = (
        JobWorker(host=job.worker_host, pid=job.worker_pid) if job.worker_pid is not None else None
    )
    return JobPublic(
        id=job.id,
        kind=job.kind,
        status=job.status,
        driver_id=job.driver_id,
        progress=job.progress,
        phase=job.phase,
        iteration=job.iteration,
        loss=job.loss,
        attempts=job.attempts,
        max_attempts=job.max_attempts,
        cancel_requested=job.cancel_requested,
        error=job.error,
        request=job.request,
        result=job.result or {},
        worker=worker,
        links=links,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
        heartbeat_at=job.heartbeat_at,
        lease_expires_at=job.lease_expires_at,
    )


def submit_as(
    services: ServiceContext,
    account: Account,
    body: Any,
    kind: str,
    *,
    idempotency_key: str | None = None,
    as_sent: Mapping[str, Any] | None = None,
) -> tuple[Job, bool]:
    """Submit through a per-kind endpoint (``/v1/runs``, ``/v1/evaluations``): the body may
    omit ``kind``, and must not name another one. ``body`` and ``as_sent`` as in
    :func:`submit`."""
    if isinstance(body, BaseModel):
        if services.kinds.of(body).name != kind:
            raise InvalidInput(f"kind: this endpoint only takes {kind!r} jobs (omit kind)")
        given = as_sent if as_sent is not None else _as_sent(services.kinds, body)
        sent = {**given, "kind": kind}
        return submit(services, account, body, idempotency_key=idempotency_key, as_sent=sent)
    if not isinstance(body, Mapping):
        raise InvalidInput("the body must be a JSON object")
    if body.get("kind", kind) != kind:
        raise InvalidInput(f"kind: this endpoint only takes {kind!r} jobs (omit kind)")
    return submit(services, account, {**body, "kind": kind}, idempotency_key=idempotency_key)


def get_of_kind(db: Session, account: Account, job_id: str, kind: str, what: str) -> Job:
    job = get(db, account, job_id)
    if job.kind != kind:
        raise NotFound(f"{what} {job_id} not found")
    return job
