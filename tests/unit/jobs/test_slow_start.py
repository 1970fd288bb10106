"""A job process that takes longer than a lease to start is not mistaken for a hung one.

A spawned job process heartbeats only once Python is up and the job kinds are imported
(torch, pandas, SUMO: seconds on a busy machine). The lease a claim grants has to cover that
start, or the supervisor kills a healthy worker as hung and the job spends a retry on it:
the restart test of the job suites saw exactly that (an extra attempt after a graceful
stop, when the restarted service spawned two workers at once on a loaded machine).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from datetime import UTC, timedelta
from pathlib import Path

import pytest

from service.jobs import queue
from service.jobs.worker import AttemptSpec
from service.state import Services
from service.storage import db as storage_db
from tests.support import wait_until
from tests.unit.jobs.spawned import TargetExecutor, job_row, leased_services
from tests.unit.jobs.test_queue import add_job

LEASE_S = 2.0
# Longer than the lease: what a start under load looks like to the supervisor.
START_S = 2.5 * LEASE_S


def start_slowly_then_finish(spec: AttemptSpec, database_url: str) -> None:
    """A worker whose start-up (imports, before the first heartbeat) outlasts a lease."""
    # The sleep stands for the slow start itself, which is what this test is about.
    time.sleep(START_S)
    factory = storage_db.make_session_factory(storage_db.make_engine(database_url))
    with storage_db.transaction(factory) as db:
        owned, _ = queue.heartbeat(
            db,
            spec.job_id,
            spec.owner,
            lease_seconds=LEASE_S,
            worker=(socket.gethostname(), os.getpid()),
        )
    if owned:
        with storage_db.transaction(factory) as db:
            queue.finish(db, spec.job_id, spec.owner, queue.SUCCEEDED, result={"ok": True})


@pytest.fixture
def services(tmp_path: Path) -> Iterator[Services]:
    with leased_services(tmp_path, LEASE_S, worker_startup_seconds=4 * START_S) as services:
        yield services


@pytest.mark.slow  # a real job process that takes seconds to start
def test_a_slow_start_uses_no_retry(services: Services) -> None:
    job_id = add_job(services)
    executor = TargetExecutor(services, start_slowly_then_finish, workers=1).start()
    try:
        final = wait_until(
            lambda: (job := job_row(services, job_id)).status in queue.TERMINAL and job,
            6 * START_S,
        )
    finally:
        executor.stop()
    assert final.status == queue.SUCCEEDED, (final.status, final.error)
    assert final.attempts == 1, final.error


def test_the_first_heartbeat_ends_the_start_up_allowance(services: Services) -> None:
    """Once the worker has beaten, its lease is the ordinary one: a worker that freezes
    after starting is still found within a lease."""
    job_id = add_job(services)
    with services.tx() as db:
        job = queue.claim(db, "w", lease_seconds=LEASE_S, startup_seconds=60.0)
        assert job is not None and job.lease_expires_at is not None
        owner = job.lease_owner
        assert job.lease_expires_at - queue.now() > timedelta(seconds=60)
    assert owner is not None
    with services.tx() as db:
        assert queue.heartbeat(db, job_id, owner, lease_seconds=LEASE_S) == (True, False)
    expires = job_row(services, job_id).lease_expires_at
    assert expires is not None
    expires = expires if expires.tzinfo else expires.replace(tzinfo=UTC)  # SQLite: naive UTC
    assert expires - queue.now() <= timedelta(seconds=LEASE_S)
