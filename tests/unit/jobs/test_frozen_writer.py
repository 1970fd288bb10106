"""A worker frozen while it holds SQLite's write lock is still found by its lease.

The job process here is real (spawned by the local executor's own machinery) and freezes
itself with SIGSTOP inside a write transaction: the state in which a supervisor that writes
first would wait on the lock for the whole busy timeout (30 s) instead of requeueing the job.
"""

from __future__ import annotations

import os
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import update

from service.config import Settings
from service.jobs import queue
from service.jobs.local import LocalExecutor
from service.jobs.worker import AttemptSpec
from service.state import Services
from service.storage import db as storage_db
from service.storage.models import Job
from tests.unit.jobs.test_queue import add_job

# Long enough for a spawned job process to start and send its first heartbeat on a loaded
# 2-core machine (at 2 s, a rehearsal beside two benchmarks timed out every attempt before
# it could freeze); the bound checked below scales with it.
LEASE_S = 5.0


def freeze_inside_a_write(spec: AttemptSpec, database_url: str) -> None:
    """Attempt 1 records its pid, then stops itself holding the write lock; later ones finish."""
    factory = storage_db.make_session_factory(storage_db.make_engine(database_url))
    with storage_db.transaction(factory) as db:
        queue.heartbeat(
            db,
            spec.job_id,
            spec.owner,
            lease_seconds=LEASE_S,
            worker=(socket.gethostname(), os.getpid()),
        )
    if not spec.owner.endswith("/1"):
        with storage_db.transaction(factory) as db:
            queue.finish(db, spec.job_id, spec.owner, queue.SUCCEEDED, result={"ok": True})
        return
    with storage_db.transaction(factory) as db:  # BEGIN IMMEDIATE: the write lock is ours
        db.execute(update(Job).where(Job.id == spec.job_id).values(phase="frozen"))
        db.flush()
        os.kill(os.getpid(), signal.SIGSTOP)


class FreezingExecutor(LocalExecutor):
    def launch(self, spec: AttemptSpec) -> Any:
        process = self._context.Process(
            target=freeze_inside_a_write,
            args=(spec, self.settings.resolved_database_url),
            daemon=True,
        )
        process.start()
        return process


@pytest.fixture
def services(tmp_path: Path) -> Iterator[Services]:
    settings = Settings.model_validate(
        {
            "data_dir": tmp_path,
            "executor": "none",
            "admin_key": "admin-key-for-tests",
            "lease_seconds": LEASE_S,
            "heartbeat_seconds": 0.5,
        }
    )
    services = Services.create(settings)
    yield services
    services.engine.dispose()


def job_row(services: Services, job_id: str) -> Job:
    with services.read() as db:
        job = db.get(Job, job_id)
        assert job is not None
        return job


def stopped(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "T"
    except FileNotFoundError:
        return False


def test_frozen_writer_is_killed_and_its_job_requeued(services: Services) -> None:
    job_id = add_job(services)
    executor = FreezingExecutor(services, workers=1).start()
    frozen_pid = None
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            pid = job_row(services, job_id).worker_pid
            if pid and stopped(pid):
                frozen_pid = pid
                break
            time.sleep(0.05)
        assert frozen_pid is not None, "the first attempt never froze"
        # Requeued and claimed again by its lease alone. The wait is bounded by a few leases,
        # well below the 30 s the lock's busy timeout would cost, so a requeue that had to
        # wait for the lock is not seen in time; how fast it really is belongs to the bench.
        deadline = time.monotonic() + 4 * LEASE_S
        while time.monotonic() < deadline and job_row(services, job_id).attempts < 2:
            time.sleep(0.05)
        assert job_row(services, job_id).attempts >= 2, "the frozen attempt was not requeued"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and job_row(services, job_id).status != queue.SUCCEEDED:
            time.sleep(0.05)
        job = job_row(services, job_id)
        assert job.status == queue.SUCCEEDED, (job.status, job.error)
        assert job.attempts == 2
        assert not Path(f"/proc/{frozen_pid}").exists() or not stopped(frozen_pid)
    finally:
        if frozen_pid and stopped(frozen_pid):
            os.kill(frozen_pid, signal.SIGKILL)
        executor.stop()
