"""The job queue is the database: claims, leases, heartbeats, requeues, results.

Every state change of a job goes through this module, so the rules live in one place:

- ``queued -> running`` only by :func:`claim`, which sets a fresh lease owner (a token
  unique to this attempt), ``attempts += 1`` and a lease expiry. PostgreSQL claims with
  ``SELECT ... FOR UPDATE SKIP LOCKED``; SQLite transactions are ``BEGIN IMMEDIATE``
  (see :mod:`service.storage.db`), so a claim there is single-writer anyway.
- Whoever holds the lease keeps it alive with :func:`heartbeat` (and with every progress
  write). Every write of an attempt is *fenced* by its owner token: once a lease was taken
  away (requeued by the supervisor, cancelled, recovered after a restart) the old attempt's
  writes match no row and are dropped, so a zombie can never finish a job twice.
- :func:`requeue_expired` (the supervisor) puts jobs whose lease expired back in the
  queue, up to ``max_attempts``, then fails them with the reason.
- A job's results are written by the caller inside the same transaction as
  :func:`finish`, so a succeeded job always has its results and a failed one has none.

Functions take an open ``Session`` and never commit: the caller's transaction decides.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from typing import Any, NamedTuple

from sqlalchemy import ColumnElement, Select, and_, func, select, update
from sqlalchemy.orm import Session

from service.storage.models import Job, JobEvent

log = logging.getLogger("persona.jobs")

QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED = (
    "queued",
    "running",
    "succeeded",
    "failed",
    "cancelled",
)
ACTIVE = (QUEUED, RUNNING)
TERMINAL = (SUCCEEDED, FAILED, CANCELLED)
STATUSES = (*ACTIVE, *TERMINAL)


def now() -> datetime:
    return datetime.now(UTC)


def instance_id() -> str:
    """``host/pid``: names the process that owns leases (used to recover after a restart)."""
    return f"{socket.gethostname()}/{os.getpid()}"


def add_event(db: Session, job_id: str, kind: str, data: dict[str, Any]) -> None:
    db.add(JobEvent(job_id=job_id, kind=kind, data=data, at=now()))


def _status_event(db: Session, job: Job, message: str = "") -> None:
    data: dict[str, Any] = {"status": job.status, "attempts": job.attempts}
    if message:
        data["message"] = message
    add_event(db, job.id, "status", data)


def _claimable(
    query: Select[Any], max_running_per_account: int | None, kinds: Sequence[str] | None
) -> Select[Any]:
    """``query`` narrowed to the jobs :func:`claim` may take."""
    query = query.where(Job.status == QUEUED, Job.cancel_requested.is_(False))
    if kinds:
        query = query.where(Job.kind.in_(list(kinds)))
    if max_running_per_account is not None:
        busy = (
            select(Job.account_id)
            .where(Job.status == RUNNING)
            .group_by(Job.account_id)
            .having(func.count() >= max_running_per_account)
        )
        query = query.where(Job.account_id.not_in(busy))
    return query


def has_claimable(
    db: Session,
    *,
    max_running_per_account: int | None = None,
    kinds: Sequence[str] | None = None,
) -> bool:
    """Whether :func:`claim` would find a job (a read: the executor looks before it takes
    the write lock, which a worker frozen inside a write transaction may hold)."""
    query = _claimable(select(Job.id), max_running_per_account, kinds).limit(1)
    return db.execute(query).first() is not None


def claim(
    db: Session,
    owner_prefix: str,
    *,
    lease_seconds: float,
    startup_seconds: float = 0.0,
    max_running_per_account: int | None = None,
    kinds: Sequence[str] | None = None,
) -> Job | None:
    """Take the oldest queued job with a lease, or return None when there is none.

    The first lease lasts ``startup_seconds`` longer: the attempt's process cannot heartbeat
    before it has started, and a slow start is not a hung worker. Its first heartbeat
    shortens the lease to the ordinary ``lease_seconds``.

    Accounts already at their running quota are skipped, so one account's backlog cannot
    take every worker slot (their jobs stay queued, in order, until a slot of theirs frees).
    """
    query = _claimable(select(Job), max_running_per_account, kinds)
    query = query.order_by(Job.created_at, Job.id).limit(1)
    # SKIP LOCKED lets concurrent claimers on PostgreSQL pass over each other's rows;
    # SQLite ignores it (its BEGIN IMMEDIATE already serializes writers).
    job = db.scalars(query.with_for_update(skip_locked=True)).first()
    if job is None:
        return None
    at = now()
    job.status = RUNNING
    job.attempts += 1
    job.lease_owner = f"{owner_prefix}/{job.id}/{job.attempts}"
    job.lease_expires_at = at + timedelta(seconds=lease_seconds + startup_seconds)
    job.heartbeat_at = at
    job.started_at = job.started_at or at
    job.worker_host = None
    job.worker_pid = None
    job.error = None
    _status_event(db, job, f"attempt {job.attempts} of {job.max_attempts}")
    db.flush()
    log.info(
        "job.claimed id=%s kind=%s attempt=%d owner=%s",
        job.id,
        job.kind,
        job.attempts,
        job.lease_owner,
    )
    return job


def lock_owned(db: Session, job_id: str, owner: str) -> Job | None:
    """The job, row-locked, if ``owner`` still holds its lease (an attempt about to commit
    its results takes this first; see :func:`service.domain.drivers.delete`)."""
    return _owned(db, job_id, owner)


def _owned(db: Session, job_id: str, owner: str) -> Job | None:
    job = db.get(Job, job_id, with_for_update=True, populate_existing=True)
    if job is None or job.status != RUNNING or job.lease_owner != owner:
        return None
    return job


def heartbeat(
    db: Session,
    job_id: str,
    owner: str,
    *,
    lease_seconds: float,
    worker: tuple[str, int] | None = None,
) -> tuple[bool, bool]:
    """Extend the lease. Returns ``(still_owned, cancel_requested)``."""
    at = now()
    values: dict[str, Any] = {
        "heartbeat_at": at,
        "lease_expires_at": at + timedelta(seconds=lease_seconds),
    }
    if worker is not None:
        values["worker_host"], values["worker_pid"] = worker
    result = db.execute(
        update(Job)
        .where(Job.id == job_id, Job.lease_owner == owner, Job.status == RUNNING)
        .values(**values)
        .returning(Job.cancel_requested)
    ).first()
    if result is None:
        return False, False
    return True, bool(result[0])


def progress(
    db: Session,
    job_id: str,
    owner: str,
    *,
    lease_seconds: float,
    phase: str,
    fraction: float,
    iteration: int,
    loss: float | None,
    message: str = "",
) -> bool:
    """Record progress (job columns + one ``progress`` event); also a heartbeat."""
    fraction = min(1.0, max(0.0, float(fraction)))
    at = now()
    result = db.execute(
        update(Job)
        .where(Job.id == job_id, Job.lease_owner == owner, Job.status == RUNNING)
        .values(
            progress=fraction,
            phase=phase[:40],
            iteration=int(iteration),
            loss=loss,
            heartbeat_at=at,
            lease_expires_at=at + timedelta(seconds=lease_seconds),
        )
    )
    if not result.rowcount:  # type: ignore[attr-defined]
        return False
    data: dict[str, Any] = {
        "phase": phase,
        "progress": fraction,
        "iteration": int(iteration),
        "loss": loss,
    }
    if message:
        data["message"] = message
    add_event(db, job_id, "progress", data)
    return True


def log_line(db: Session, job_id: str, owner: str, message: str, level: str = "info") -> bool:
    if _owned(db, job_id, owner) is None:
        return False
    add_event(db, job_id, "log", {"level": level, "message": message[:2000]})
    return True


def finish(
    db: Session,
    job_id: str,
    owner: str,
    status: str,
    *,
    result: dict[str, Any] | None = None,
    error: str | None = None,
) -> Job | None:
    """End an attempt that still holds its lease. Returns None when the lease was lost
    (the caller must then roll back whatever results it added to the transaction)."""
    assert status in TERMINAL
    job = _owned(db, job_id, owner)
    if job is None:
        return None
    _close(db, job, status, result=result, error=error)
    return job


def _close(
    db: Session,
    job: Job,
    status: str,
    *,
    result: dict[str, Any] | None = None,
    error: str | None = None,
) -> None:
    job.status = status
    job.finished_at = now()
    job.lease_owner = None
    job.lease_expires_at = None
    if result is not None:
        job.result = result
    if status == SUCCEEDED:
        job.progress = 1.0
        job.error = None
    else:
        job.error = error
    _status_event(db, job, error or "")
    db.flush()
    log.info(
        "job.%s id=%s kind=%s attempts=%d%s",
        status,
        job.id,
        job.kind,
        job.attempts,
        f" error={error!r}" if error else "",
    )


def cancel_for(db: Session, job: Job, reason: str) -> None:
    """Cancel an active job because something it needs went away (its driver was deleted).

    A queued job ends now. A running one is flagged: its executor ends the process within
    a second and marks it cancelled, and if the attempt reaches its commit first, the commit
    sees the flag (see :mod:`service.jobs.worker`) and stores nothing.
    """
    if job.status not in ACTIVE:
        return
    job.cancel_requested = True
    if job.status == QUEUED:
        _close(db, job, CANCELLED, error=reason)
    else:
        add_event(db, job.id, "log", {"level": "warning", "message": f"cancelling: {reason}"})
        db.flush()


def release(db: Session, job: Job, reason: str, *, count_attempt: bool = True) -> str:
    """Take a running job away from its (lost) attempt: requeue it while attempts remain,
    else fail it with the reason. A job whose cancel was requested ends cancelled instead.

    ``count_attempt=False`` is for a graceful shutdown: the attempt was interrupted by us,
    not by the job, so it does not use up the job's retries.
    """
    if job.status != RUNNING:
        return job.status
    if job.cancel_requested:
        _close(db, job, CANCELLED, error="cancelled")
        return CANCELLED
    if not count_attempt:
        job.attempts = max(0, job.attempts - 1)
    if job.attempts >= job.max_attempts:
        _close(db, job, FAILED, error=f"{reason}; gave up after {job.attempts} attempts")
        return FAILED
    job.status = QUEUED
    job.lease_owner = None
    job.lease_expires_at = None
    job.worker_host = None
    job.worker_pid = None
    job.progress = 0.0
    job.phase = ""
    job.iteration = 0
    job.loss = None
    _status_event(db, job, f"requeued: {reason}")
    db.flush()
    log.warning("job.requeued id=%s attempts=%d reason=%s", job.id, job.attempts, reason)
    return QUEUED


def release_owned(
    db: Session, job_id: str, owner: str, reason: str, *, count_attempt: bool = True
) -> str | None:
    """:func:`release` if ``owner`` still holds the lease (the executor saw its worker die)."""
    job = _owned(db, job_id, owner)
    if job is None:
        return None
    return release(db, job, reason, count_attempt=count_attempt)


def _lease_expired() -> ColumnElement[bool]:
    """A running job whose lease ran out without a heartbeat (evaluated by the database)."""
    return and_(Job.status == RUNNING, Job.lease_expires_at < now())


def requeue_expired(db: Session) -> list[tuple[str, str]]:
    """The supervisor: every running job whose lease expired lost its worker."""
    jobs = db.scalars(select(Job).where(_lease_expired()).with_for_update(skip_locked=True)).all()
    return [
        (job.id, release(db, job, "worker lost: lease expired without a heartbeat")) for job in jobs
    ]


def recover_orphans(db: Session) -> list[tuple[str, str]]:
    """On start: running jobs leased by a dead service on this host are released now,
    without waiting for their leases to expire. Leases of live processes (another
    instance, possibly on another host) are left to expire on their own."""
    host = socket.gethostname()
    me = os.getpid()
    released = []
    for job in db.scalars(select(Job).where(Job.status == RUNNING)).all():
        owner_host, _, rest = (job.lease_owner or "").partition("/")
        pid_text = rest.partition("/")[0]
        if owner_host != host or not pid_text.isdigit():
            continue
        pid = int(pid_text)
        if pid != me and _alive(pid):
            continue
        released.append((job.id, release(db, job, "service restarted while the job ran")))
    return released


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Lease(NamedTuple):
    """What the executor needs to know about one of its attempts' jobs."""

    status: str
    owner: str | None
    cancel_requested: bool
    expired: bool  # running, and the lease ran out without a heartbeat
    worker_host: str | None
    worker_pid: int | None


def leases_of(db: Session, job_ids: Sequence[str]) -> dict[str, Lease]:
    """The lease of each of the executor's attempts' jobs (a read: takes no write lock)."""
    if not job_ids:
        return {}
    rows = db.execute(
        select(
            Job.id,
            Job.status,
            Job.lease_owner,
            Job.cancel_requested,
            # compared in SQL, as the supervisor does: no time-zone handling on this side
            _lease_expired(),
            Job.worker_host,
            Job.worker_pid,
        ).where(Job.id.in_(list(job_ids)))
    )
    return {
        job_id: Lease(status, owner, bool(cancel), bool(expired), host, pid)
        for job_id, status, owner, cancel, expired, host, pid in rows
    }


def has_expired_leases(db: Session) -> bool:
    """Whether the supervisor has anything to requeue (a read, so it can look first)."""
    row = db.execute(select(Job.id).where(_lease_expired()).limit(1)).first()
    return row is not None
