"""A worker frozen while it holds SQLite's write lock is still found by its lease.

The job process here is real (spawned by the local executor's own machinery) and freezes
itself with SIGSTOP inside a write transaction: the state in which a supervisor that writes
first would wait on the lock for the whole busy timeout (30 s) instead of requeueing the job.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import update

from service.jobs import queue
from service.jobs.slots import (
    LOCK_WAIT_S,
    RETRY_BACKOFF_MAX_S,
    RETRY_EVERY_TICK,
    RETRY_LOCK_WAIT_S,
)
from service.jobs.worker import AttemptSpec
from service.state import Services
from service.storage import db as storage_db
from service.storage.models import Job
from tests.support import wait_until
from tests.unit.jobs.spawned import TargetExecutor, job_row, leased_services
from tests.unit.jobs.test_queue import add_job

# The bound checked below scales with the lease. (The spawned process's start-up, which
# once had to fit in it, is covered by the claim's start-up allowance now.)
pytestmark = pytest.mark.slow  # a real job process, frozen and requeued: seconds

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


@pytest.fixture
def services(tmp_path: Path) -> Iterator[Services]:
    with leased_services(tmp_path, LEASE_S) as services:
        yield services


def stopped(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "T"
    except FileNotFoundError:
        return False


# With a free slot the executor also looks for queued work every tick: that look must not
# wait on the frozen writer's lock either.
@pytest.mark.parametrize("workers", [1, 2])
def test_frozen_writer_is_killed_and_its_job_requeued(services: Services, workers: int) -> None:
    job_id = add_job(services)
    executor = TargetExecutor(services, freeze_inside_a_write, workers=workers).start()
    frozen_pid = None
    try:

        def frozen() -> int | None:
            pid = job_row(services, job_id).worker_pid
            return pid if pid and stopped(pid) else None

        frozen_pid = wait_until(frozen, 30, every=0.05)
        # Requeued and claimed again by its lease alone. The wait is bounded by a few leases,
        # well below the 30 s the lock's busy timeout would cost, so a requeue that had to
        # wait for the lock is not seen in time; how fast it really is belongs to the bench.
        try:
            wait_until(lambda: job_row(services, job_id).attempts >= 2, 4 * LEASE_S, every=0.05)
        except TimeoutError:
            pytest.fail("the frozen attempt was not requeued")
        job = wait_until(
            lambda: (row := job_row(services, job_id)).status == queue.SUCCEEDED and row,
            60,
            every=0.05,
        )
        assert job.attempts == 2
        assert not Path(f"/proc/{frozen_pid}").exists() or not stopped(frozen_pid)
    finally:
        if frozen_pid and stopped(frozen_pid):
            os.kill(frozen_pid, signal.SIGKILL)
        executor.stop()


class RecordingExecutor(TargetExecutor):
    """Launches nothing: records which jobs it would have started and killed; its attempts
    run until ``ended`` says how they ended."""

    def __init__(self, services: Services) -> None:
        super().__init__(services, freeze_inside_a_write, workers=1)
        self.launched: list[str] = []
        self.killed = 0
        self.ended: str | None = None

    def launch(self, spec: AttemptSpec) -> Any:
        self.launched.append(spec.job_id)
        return None

    def poll(self, handle: Any) -> str | None:
        return self.ended

    def kill(self, handle: Any) -> None:
        self.killed += 1


@contextmanager
def write_lock_held(services: Services) -> Iterator[None]:
    """SQLite's write lock held by another connection, as a frozen writer holds it."""
    holder = services.engine.connect()
    holder.begin()  # BEGIN IMMEDIATE
    try:
        yield
    finally:
        holder.rollback()
        holder.close()


def timed(call: Callable[[], object]) -> float:
    began = time.monotonic()
    call()
    return time.monotonic() - began


@contextmanager
def died_on_postgresql(
    tmp_path: Path, jobs: int = 1
) -> Iterator[tuple[Services, RecordingExecutor, list[str]]]:
    """A fresh PostgreSQL database whose ``jobs`` jobs a recording executor has claimed, in
    order, and whose attempts have all died (their releases are the next tick's writes)."""
    from tests.conftest import fresh_postgres_database

    with (
        fresh_postgres_database() as url,
        leased_services(tmp_path, LEASE_S, database_url=url) as services,
    ):
        ids = [add_job(services) for _ in range(jobs)]
        executor = RecordingExecutor(services)
        executor.workers = jobs
        executor._fill()
        executor.ended = "killed by signal 9"
        yield services, executor, ids


def test_a_claim_waits_briefly_for_a_held_write_lock(services: Services) -> None:
    """Queued work and a write lock held elsewhere (a frozen worker): the claim gives up
    within about its lock wait, changes nothing, and claims once the lock is free."""
    job_id = add_job(services)
    executor = RecordingExecutor(services)
    with write_lock_held(services):
        waited = timed(executor._tick)
    assert waited < LOCK_WAIT_S + 3, waited  # not the 30-s busy timeout
    assert executor.launched == [] and job_row(services, job_id).status == queue.QUEUED
    executor._tick()
    assert executor.launched == [job_id]
    assert job_row(services, job_id).status == queue.RUNNING


@pytest.mark.parametrize("event", ["worker died", "cancel requested"])
def test_a_tick_behind_a_held_write_lock_defers_its_writes(services: Services, event: str) -> None:
    """What a tick decides while the write lock is held elsewhere (an attempt that died, a
    cancel) is not lost and does not stall the tick: it is written on a later tick."""
    job_id = add_job(services)
    executor = RecordingExecutor(services)
    executor._fill()
    assert job_row(services, job_id).status == queue.RUNNING
    if event == "worker died":
        executor.ended = "killed by signal 9"
    else:
        with services.tx() as db:
            db.execute(update(Job).where(Job.id == job_id).values(cancel_requested=True))
    with write_lock_held(services):
        waited = timed(executor._tick)
    assert waited < LOCK_WAIT_S + 3, waited  # not the 30-s busy timeout
    assert not executor.running and job_row(services, job_id).status == queue.RUNNING
    assert executor.killed == (1 if event == "cancel requested" else 0)
    executor.workers = 0  # so that the requeued job is not claimed again on the next tick
    executor._tick()
    expected = queue.QUEUED if event == "worker died" else queue.CANCELLED
    assert job_row(services, job_id).status == expected and not executor._deferred


def test_one_busy_lock_costs_a_tick_one_wait(services: Services) -> None:
    """Two attempts died while the lock is held elsewhere: the tick waits for the lock once,
    not once per write, and both releases are made on a later tick."""
    jobs = [add_job(services), add_job(services)]
    executor = RecordingExecutor(services)
    executor.workers = 2
    executor._fill()
    executor.ended = "killed by signal 9"
    with write_lock_held(services):
        waited = timed(executor._tick)
    assert waited < 1.8 * LOCK_WAIT_S, waited
    assert len(executor._deferred) == 2
    executor.workers = 0
    executor._tick()
    assert [job_row(services, j).status for j in jobs] == [queue.QUEUED, queue.QUEUED]


def test_what_a_tick_could_not_write_is_written_at_shutdown(services: Services) -> None:
    job_id = add_job(services)
    executor = RecordingExecutor(services)
    executor._fill()
    executor.ended = "killed by signal 9"
    with write_lock_held(services):
        executor._tick()
    assert executor._deferred
    executor._shutdown_attempts()
    assert job_row(services, job_id).status == queue.QUEUED and not executor._deferred


def test_a_stop_behind_a_held_write_lock_kills_first_and_releases_after(
    services: Services,
) -> None:
    """Stopping while the write lock is held (by an attempt frozen inside a write, which only
    its kill frees): the releases wait for the lock once, briefly, the attempts are killed
    while it is still held, and the jobs are given back once it is free."""
    jobs = [add_job(services), add_job(services)]
    executor = RecordingExecutor(services)
    executor.workers = 2
    executor._fill()
    assert [job_row(services, j).status for j in jobs] == [queue.RUNNING] * 2
    stopping = threading.Thread(target=executor._shutdown_attempts)
    with write_lock_held(services):
        began = time.monotonic()
        stopping.start()
        try:
            wait_until(lambda: executor.killed == 2, 10, every=0.02)
        except TimeoutError:
            pytest.fail("the attempts were not killed while the lock was held")
        assert time.monotonic() - began < 1.8 * LOCK_WAIT_S + 1  # one wait, not one per job
    stopping.join(30)
    assert not stopping.is_alive()
    rows = [job_row(services, j) for j in jobs]
    assert [r.status for r in rows] == [queue.QUEUED] * 2
    assert [r.attempts for r in rows] == [0, 0]  # a stop uses up no retry
    assert not executor._deferred


def test_a_stop_gives_its_last_writes_a_deadline(
    services: Services, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A lock still busy after the kills (held by what the executor cannot kill) must not
    keep a stop past its deadline: what it could not write is left to the jobs' leases."""
    from service.jobs import slots

    monkeypatch.setattr(slots, "STOP_WRITES_S", 1.0)
    jobs = [add_job(services), add_job(services)]
    executor = RecordingExecutor(services)
    executor.workers = 2
    executor._fill()
    with write_lock_held(services):
        waited = timed(executor._shutdown_attempts)
    assert executor.killed == 2
    # one brief wait before the kills, then the deadline: not the 30-s busy timeout
    assert waited < LOCK_WAIT_S + 1.0 + 2, f"the stop took {waited:.1f} s"
    assert [job_row(services, j).status for j in jobs] == [queue.RUNNING] * 2
    assert len(executor._deferred) == 2


def test_a_lost_attempts_release_is_logged_only_once_it_is_committed(
    services: Services, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A release whose commit finds the lock busy is rolled back and kept: the log must not
    say the job was requeued until a later tick's commit really did it."""
    import sqlite3

    from sqlalchemy.exc import OperationalError

    job_id = add_job(services)
    executor = RecordingExecutor(services)
    executor._fill()
    executor.ended = "killed by signal 9"
    real_tx = services.tx

    @contextmanager
    def commit_finds_the_lock_busy(*, lock_wait_s: float | None = None) -> Iterator[Any]:
        busy = sqlite3.OperationalError("database is locked")
        busy.sqlite_errorname = "SQLITE_BUSY"  # type: ignore[attr-defined]
        with real_tx(lock_wait_s=lock_wait_s) as db:
            yield db
            raise OperationalError("COMMIT", {}, busy)  # inside the real one: rolled back

    monkeypatch.setattr(services, "tx", commit_finds_the_lock_busy)
    with caplog.at_level("WARNING", logger="service.jobs.slots"):
        executor._tick()
        assert "job.worker_lost" not in caplog.text
        assert job_row(services, job_id).status == queue.RUNNING and executor._deferred
        monkeypatch.setattr(services, "tx", real_tx)
        executor.workers = 0
        executor._tick()
    assert job_row(services, job_id).status == queue.QUEUED and not executor._deferred
    assert caplog.text.count("job.worker_lost") == 1


@pytest.mark.postgres
def test_a_tick_behind_a_held_row_lock_on_postgresql_defers_its_writes(tmp_path: Path) -> None:
    """PostgreSQL waits for a row lock without a bound: a worker frozen while it holds its
    job's row (inside a write) would stall the executor's release of that job for good. The
    release gives up within about its lock wait, changes nothing, and is made once the row
    is free."""
    from sqlalchemy import select

    with died_on_postgresql(tmp_path) as (services, executor, (job_id,)):
        ticking = threading.Thread(target=executor._tick, daemon=True)
        with services.engine.connect() as holder:
            try:
                holder.begin()
                holder.execute(select(Job.id).where(Job.id == job_id).with_for_update())
                began = time.monotonic()
                ticking.start()
                ticking.join(LOCK_WAIT_S + 10)
                waited = time.monotonic() - began
            finally:
                holder.rollback()  # frees the row: a stalled tick ends, and the test with it
        ticking.join(30)
        assert not ticking.is_alive(), "the tick did not end once the row was free"
        assert waited < LOCK_WAIT_S + 3, f"the tick waited {waited:.1f} s on the row lock"
        assert job_row(services, job_id).status == queue.RUNNING and executor._deferred
        executor.workers = 0
        executor._tick()
        assert job_row(services, job_id).status == queue.QUEUED and not executor._deferred


@pytest.mark.postgres
def test_a_busy_row_on_postgresql_holds_back_only_its_own_jobs_writes(tmp_path: Path) -> None:
    """On PostgreSQL a worker frozen while it holds its job's row locks that row alone: the
    release of that job waits for it, but the tick still releases the other jobs and claims
    (a frozen Ray worker on another host, which the executor cannot kill, would otherwise
    hold back every write and claim of the instance until it died)."""
    from sqlalchemy import select

    with died_on_postgresql(tmp_path, jobs=2) as (services, executor, (frozen, other)):
        # reaped in this order, so the other job's release comes after the busy one
        assert list(executor.running) == [frozen, other]
        executor.workers = 1
        with services.engine.connect() as holder:
            try:
                holder.begin()
                holder.execute(select(Job.id).where(Job.id == frozen).with_for_update())
                waited = timed(executor._tick)
                # one wait for the busy row, not one per write of the tick
                assert waited < 2 * LOCK_WAIT_S, f"the tick waited {waited:.1f} s"
                assert job_row(services, frozen).status == queue.RUNNING  # its row is busy
                assert len(executor._deferred) == 1  # the frozen job's release alone
                # the other job was given back and claimed again in the same tick
                assert executor.launched[-1] == other
                assert job_row(services, other).attempts == 2
                # the row still busy a tick later: the kept release tries again briefly
                executor.ended = None
                waited = timed(executor._tick)
                assert waited < RETRY_LOCK_WAIT_S + 0.5 < LOCK_WAIT_S, f"waited {waited:.1f} s"
                assert len(executor._deferred) == 1
            finally:
                holder.rollback()
        executor._tick()  # the new attempt of the other job runs on
        assert job_row(services, frozen).status == queue.QUEUED and not executor._deferred
        assert job_row(services, other).status == queue.RUNNING


@pytest.mark.postgres
def test_a_row_busy_for_good_is_tried_again_ever_less_often(tmp_path: Path) -> None:
    """A job's row that stays busy (a frozen Ray worker on another host, which the executor
    cannot kill) costs its kept write's short retry every tick at first, then ever less often,
    so that many such jobs do not slow every tick; once the row is free the write is made
    within the longest pause, and the job's later writes still come after it."""
    from sqlalchemy import select

    with died_on_postgresql(tmp_path) as (services, executor, (job_id,)):
        executor.workers = 0  # nothing claimed again: the tick's writes are the release alone
        tries: list[float] = []
        try_write = executor._try_write

        def counted(*args: Any, **kwargs: Any) -> bool:
            tries.append(time.monotonic())
            return try_write(*args, **kwargs)

        executor._try_write = counted  # type: ignore[method-assign]
        with services.engine.connect() as holder:
            try:
                holder.begin()
                holder.execute(select(Job.id).where(Job.id == job_id).with_for_update())
                began = time.monotonic()
                ticks = 0
                while time.monotonic() - began < 4.0:
                    executor._tick()
                    ticks += 1
                    time.sleep(0.02)
                assert job_row(services, job_id).status == queue.RUNNING
                assert len(executor._deferred) == 1
                # every tick for the first tries, then pauses of 0.2, 0.4, 0.8, 1.6 s ...
                assert RETRY_EVERY_TICK < len(tries) <= RETRY_EVERY_TICK + 5, (tries, ticks)
                assert ticks > 2 * len(tries), f"{len(tries)} tries in {ticks} ticks"
                gaps = [b - a for a, b in zip(tries, tries[1:], strict=False)]
                assert max(gaps) <= RETRY_BACKOFF_MAX_S + 1.0
            finally:
                holder.rollback()
        freed = time.monotonic()
        while executor._deferred and time.monotonic() - freed < RETRY_BACKOFF_MAX_S + 2:
            executor._tick()
            time.sleep(0.05)
        assert not executor._deferred, "the kept release was never made"
        assert job_row(services, job_id).status == queue.QUEUED


def test_a_write_backs_off_at_most_the_longest_pause_however_long_its_row_stays_busy() -> None:
    from service.jobs.slots import _KeptWrite

    kept = _KeptWrite("release", lambda db: None, None, "job")
    pauses = []
    for _ in range(5000):  # hours of a frozen row at one try per pause
        kept.found_row_busy(100.0)
        pauses.append(kept.not_before - 100.0 if kept.not_before else 0.0)
    assert pauses[: RETRY_EVERY_TICK - 1] == [0.0] * (RETRY_EVERY_TICK - 1)
    assert max(pauses) == RETRY_BACKOFF_MAX_S == pauses[-1]
