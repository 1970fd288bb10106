"""Executors run jobs the database hands them; the database decides everything else.

:class:`SlotExecutor` is the loop both executors share. One supervisor thread, every
fraction of a second:

1. reaps attempts whose process/task ended; an attempt that ended without writing its
   final status (killed, crashed) is released: requeued, or failed after ``max_attempts``;
2. ends attempts whose cancel was requested (status ``cancelled``, no retry), attempts
   over the wall-clock limit (``failed``, with the reason) and attempts that lost their
   lease (hung workers whose job was already requeued);
3. requeues jobs whose lease expired, whoever held them (another instance that died);
4. claims queued jobs while it has free slots and launches one attempt per job.

It reads before it writes, and its writes wait for a lock briefly (SQLite's write lock, a
PostgreSQL row lock), keeping what they could not write for the next tick
(:meth:`SlotExecutor._write`): a worker frozen inside a write transaction holds that lock
until this loop kills it.

On start, running jobs of a previous life of this service are released at once
(:func:`service.jobs.queue.recover_orphans`). A graceful stop kills the running attempts
and puts their jobs back in the queue without using up a retry.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, Protocol

from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from service.config import Settings
from service.jobs import queue
from service.jobs.kinds import KindRegistry
from service.jobs.worker import AttemptSpec
from service.storage.db import busy_lock

log = logging.getLogger("persona.jobs")

TICK_S = 0.2
CANCEL_POLL_S = 0.5
LOCK_WAIT_S = 1.0
# A write already kept once waits this long when it is tried again: its lock was busy a tick
# ago (a frozen writer, most likely still frozen), and on PostgreSQL each of several such jobs
# would otherwise cost the whole LOCK_WAIT_S every tick before the tick could police anything.
RETRY_LOCK_WAIT_S = 0.1
# A job's kept write whose row has stayed busy this many tries (about a second of ticks) is
# tried again only after a pause that doubles with each further try, up to RETRY_BACKOFF_MAX_S:
# a row frozen for good (a Ray worker on another host that the executor cannot kill) then
# costs the ticks RETRY_LOCK_WAIT_S every few seconds, not every tick, however many there are.
RETRY_EVERY_TICK = 5
RETRY_BACKOFF_MAX_S = 5.0
# How long a stop's last pass over the kept writes may take in all (Executor.stop joins the
# loop's thread for 30 s); what is left after it is the jobs' leases' to recover.
STOP_WRITES_S = 20.0


class ExecutorHost(Protocol):
    """What an executor needs of the service that starts it (``service.state.Services``)."""

    @property
    def settings(self) -> Settings: ...

    @property
    def kinds(self) -> KindRegistry:
        """The job kinds; every attempt receives them (see :class:`AttemptSpec`)."""
        ...

    def tx(self, *, lock_wait_s: float | None = None) -> AbstractContextManager[Session]: ...

    def read(self) -> AbstractContextManager[Session]: ...


@dataclass
class _KeptWrite:
    """A write to make: what it is (for the log), the change, what to do once it is
    committed, the one job whose row it writes (None: not one job's), and whether it has
    found its lock busy before."""

    what: str
    change: Callable[[Session], object]
    then: Callable[[object], None] | None
    job_id: str | None
    deferred: bool = False
    busy_tries: int = 0  # how many times its job's row was busy
    not_before: float = 0.0  # monotonic time of its next try, once it backs off

    def found_row_busy(self, now: float) -> None:
        """Count a try that found its job's row busy, and back off once it keeps doing so."""
        self.busy_tries += 1
        beyond = self.busy_tries - RETRY_EVERY_TICK
        if beyond >= 0:
            # the exponent capped: a row frozen for hours must not overflow the float
            self.not_before = now + min(RETRY_BACKOFF_MAX_S, TICK_S * 2.0 ** min(beyond, 32))


@dataclass
class RunningAttempt:
    job_id: str
    owner: str
    handle: Any
    started: float = field(default_factory=time.monotonic)


class SlotExecutor:
    name = "base"

    def __init__(self, services: ExecutorHost, *, workers: int | None = None) -> None:
        self.services = services
        self.settings = services.settings
        self.workers = workers or self.settings.workers
        self.prefix = queue.instance_id()
        self.running: dict[str, RunningAttempt] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_cancel_poll = 0.0
        self._last_supervise = 0.0
        # Writes that found a lock busy, tried again in order first thing each tick, oldest
        # first. Once SQLite's write lock was busy the rest of the tick waits for it no more
        # (_lock_was_busy); a busy PostgreSQL row holds back only the later writes of its own
        # job (_busy_jobs), so one frozen worker's row does not stall every other job.
        self._deferred: list[_KeptWrite] = []
        self._lock_was_busy = False
        self._busy_jobs: set[str] = set()

    # To implement ------------------------------------------------------------------------

    def launch(self, spec: AttemptSpec) -> Any:
        raise NotImplementedError

    def poll(self, handle: Any) -> str | None:
        """None while the attempt runs; afterwards a description of how it ended
        ("" for a normal end)."""
        raise NotImplementedError

    def kill(self, handle: Any) -> None:
        """End the attempt and everything it started; return when it is gone."""
        raise NotImplementedError

    def kill_hung(self, handle: Any, lease: queue.Lease) -> None:
        """End an attempt whose process may be frozen (it stopped heartbeating)."""
        self.kill(handle)

    def idle(self, timeout: float) -> None:
        """Wait until there is something to do (a wake-up, or at most ``timeout``)."""
        self._wake.wait(timeout)
        self._wake.clear()

    # Life cycle --------------------------------------------------------------------------

    def start(self) -> SlotExecutor:
        with self.services.tx() as db:
            for job_id, status in queue.recover_orphans(db):
                log.warning("job.recovered id=%s status=%s", job_id, status)
        self._thread = threading.Thread(target=self._loop, name=f"jobs-{self.name}", daemon=True)
        self._thread.start()
        log.info("executor.started kind=%s workers=%d", self.name, self.workers)
        return self

    def wake(self) -> None:
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        log.info("executor.stopped kind=%s", self.name)

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    self._tick()
                except Exception:  # keep supervising through a transient DB error
                    log.exception("executor.tick_failed")
                self.idle(TICK_S)
        finally:
            # Stop from this thread: a local attempt dies with the thread that spawned it.
            self._shutdown_attempts()

    def _shutdown_attempts(self) -> None:
        # Every job is given back first, then the attempts are killed: a kill can take
        # seconds (Ray's cancel on a loaded machine), and a stop that is cut short by a
        # SIGKILL must not have used up a retry of the jobs not yet released. A job given
        # back is fenced from its old attempt by the lease, as after any requeue. An attempt
        # frozen inside a write holds SQLite's lock until it is killed, so a release that
        # finds the lock busy waits LOCK_WAIT_S once (not the 30-s busy timeout per job) and
        # is made after the kills, with the rest of what the ticks kept.
        attempts = list(self.running.values())
        self._forget_busy_locks()
        for attempt in attempts:
            self._release(attempt.job_id, attempt.owner, "service stopped", count_attempt=False)
        for attempt in attempts:
            try:
                self.kill(attempt.handle)
            except Exception:
                log.exception("executor.shutdown_kill_failed id=%s", attempt.job_id)
        self.running.clear()
        # The attempts are dead now: what is left is worth the busy timeout once more (their
        # jobs' leases are the backstop).
        self._forget_busy_locks()
        self._write_deferred(
            lock_wait_s=None, retry_wait_s=None, until=time.monotonic() + STOP_WRITES_S
        )

    # One tick ----------------------------------------------------------------------------

    def _tick(self) -> None:
        self._forget_busy_locks()
        self._write_deferred()
        self._reap()
        clock = time.monotonic()
        if clock - self._last_cancel_poll >= CANCEL_POLL_S:
            self._last_cancel_poll = clock
            self._police()
        if clock - self._last_supervise >= min(1.0, self.settings.lease_seconds / 4):
            self._last_supervise = clock
            # Look before taking the write lock: a worker frozen inside a write transaction
            # holds it, and only killing that worker (in _police) releases it.
            with self.services.read() as db:
                expired = queue.has_expired_leases(db)
            if expired:
                self._police()
                self._write("requeue expired leases", queue.requeue_expired, keep=False)
        self._fill()

    # Writes ------------------------------------------------------------------------------

    def _forget_busy_locks(self) -> None:
        self._lock_was_busy = False
        self._busy_jobs.clear()

    def _write(
        self,
        what: str,
        change: Callable[[Session], object],
        *,
        job_id: str | None = None,
        keep: bool = True,
        then: Callable[[object], None] | None = None,
    ) -> None:
        """``change`` in a transaction that waits for a lock (SQLite's write lock, a
        PostgreSQL row lock) ``LOCK_WAIT_S`` at most. A worker frozen inside a write
        transaction holds that lock until the tick's kill (in ``_police``) ends it; a tick
        that waited out SQLite's busy timeout (30 s) on each write, or PostgreSQL's unbounded
        lock wait, would get there late or never. A change that found the lock busy is kept
        (``keep``) and made first thing next tick, in order; without ``keep`` it is dropped
        (the requeue of expired leases is decided again on the next supervise pass).
        ``job_id``: the one job whose row the change writes, if it is one job's (on
        PostgreSQL, a busy row then holds back only that job's later writes). ``then`` gets
        what ``change`` returned once it is committed (a log line that says what happened)."""
        if keep:
            self._deferred.append(_KeptWrite(what, change, then, job_id))
            self._write_deferred()
        elif not self._lock_was_busy and job_id not in self._busy_jobs:
            self._try_write(what, change, then=then, job_id=job_id)

    def _release(
        self,
        job_id: str,
        owner: str,
        reason: str,
        *,
        count_attempt: bool = True,
        then: Callable[[object], None] | None = None,
    ) -> None:
        """Give ``job_id`` back to the queue if ``owner`` still holds it (a kept write;
        ``then`` gets the job's new status, None if it was not ours, once committed)."""
        self._write(
            f"release {job_id}",
            functools.partial(
                queue.release_owned,
                job_id=job_id,
                owner=owner,
                reason=reason,
                count_attempt=count_attempt,
            ),
            job_id=job_id,
            then=then,
        )

    def _write_deferred(
        self,
        lock_wait_s: float | None = LOCK_WAIT_S,
        retry_wait_s: float | None = RETRY_LOCK_WAIT_S,
        until: float | None = None,
    ) -> None:
        """The kept writes, oldest first, until one finds SQLite's write lock busy; past a
        write that found a PostgreSQL row busy, only that job's later writes wait. Each waits
        for its lock ``lock_wait_s`` the first time, ``retry_wait_s`` once it has found it busy
        (None: the busy timeout), and none past the monotonic time ``until``."""
        i = 0
        while i < len(self._deferred) and not self._lock_was_busy:
            kept = self._deferred[i]
            if kept.job_id is not None and kept.job_id in self._busy_jobs:
                i += 1  # behind its own job's busy row: in order, next tick
                continue
            if until is None and kept.not_before > time.monotonic():
                if kept.job_id is not None:  # backing off: its job's later writes wait too
                    self._busy_jobs.add(kept.job_id)
                i += 1
                continue
            wait = retry_wait_s if kept.deferred else lock_wait_s
            if until is not None:
                left = until - time.monotonic()
                if left <= 0:
                    log.warning(
                        "executor.writes_left count=%d: their jobs' leases recover them",
                        len(self._deferred) - i,
                    )
                    return
                wait = left if wait is None else min(wait, left)
            try:
                done = self._try_write(kept.what, kept.change, wait, kept.then, kept.job_id)
            except Exception:
                # Dropped, so that the writes queued behind it still happen; the job's lease
                # is the backstop for what this one would have done.
                log.exception("executor.write_failed what=%r", kept.what)
                done = True
            if done:
                self._deferred.pop(i)
                continue
            kept.deferred = True
            if kept.job_id is None:  # no one job's writes to hold back: as SQLite's lock
                self._lock_was_busy = True
            else:
                if not self._lock_was_busy:  # its own row was busy, not SQLite's database
                    kept.found_row_busy(time.monotonic())
                i += 1

    def _try_write(
        self,
        what: str,
        change: Callable[[Session], object],
        lock_wait_s: float | None = LOCK_WAIT_S,
        then: Callable[[object], None] | None = None,
        job_id: str | None = None,
    ) -> bool:
        """Whether ``change`` was made (False: a lock it needed was busy)."""
        try:
            with self.services.tx(lock_wait_s=lock_wait_s) as db:
                result = change(db)
        except OperationalError as exc:
            busy = busy_lock(exc)
            if busy is None:
                raise
            if busy == "database":
                self._lock_was_busy = True
            elif job_id is not None:
                self._busy_jobs.add(job_id)
            # else a row of no one job's (a claim, the requeue of expired leases): this
            # write alone gives up, the others go on
            log.info("executor.write_deferred what=%r: a %s lock is busy", what, busy)
            return False
        if then is not None:
            then(result)
        return True

    def _reap(self) -> None:
        ended_attempts: dict[str, tuple[RunningAttempt, str]] = {}
        for job_id, attempt in list(self.running.items()):
            ended = self.poll(attempt.handle)
            if ended is not None:
                del self.running[job_id]
                ended_attempts[job_id] = (attempt, ended)
        if not ended_attempts:
            return
        # Look before taking the write lock: an attempt normally wrote its own end, and a
        # write transaction here per finished job (SQLite: the one write lock, which the
        # other workers' commits then wait for) would release nothing.
        with self.services.read() as db:
            leases = queue.leases_of(db, list(ended_attempts))
        for job_id, (attempt, ended) in ended_attempts.items():
            lease = leases.get(job_id)
            if lease is None or lease.status != queue.RUNNING or lease.owner != attempt.owner:
                continue  # finished by its attempt, or no longer this attempt's
            # No-op when the attempt wrote its own final status (the lease is gone). An
            # attempt that died while the service stops may have died of the stop (Ray
            # tears its workers down): that costs the job no retry.
            how = ended or "worker ended without a result"
            self._release(
                job_id,
                attempt.owner,
                how,
                count_attempt=not self._stop.is_set(),
                then=functools.partial(_log_lost, job_id, how),
            )

    def _police(self) -> None:
        if not self.running:
            return
        with self.services.read() as db:
            leases = queue.leases_of(db, list(self.running))
        limit = self.settings.job_timeout_s
        for job_id, attempt in list(self.running.items()):
            lease = leases.get(job_id)
            status = lease.status if lease else queue.QUEUED
            if status in queue.TERMINAL:
                continue  # it wrote its own end; its process is exiting (see _reap)
            if lease is None or lease.owner != attempt.owner:
                # The lease was taken away (expired and requeued, or the job was deleted):
                # this attempt is a zombie (hung, stopped); free its slot.
                log.warning("job.attempt_superseded id=%s owner=%s", job_id, attempt.owner)
                self.kill(attempt.handle)
                del self.running[job_id]
                continue
            cancel = lease.cancel_requested
            if lease.expired:
                # Our own attempt stopped heartbeating (hung, frozen). End it before its job
                # is requeued: it may hold the database's write lock (SQLite) or its row
                # lock (PostgreSQL), which only its death releases.
                log.warning("job.attempt_hung id=%s owner=%s", job_id, attempt.owner)
                self.kill_hung(attempt.handle, lease)
                del self.running[job_id]
                self._release(
                    job_id, attempt.owner, "worker hung: lease expired without a heartbeat"
                )
                continue
            overdue = time.monotonic() - attempt.started > limit
            if not cancel and not overdue:
                continue
            self.kill(attempt.handle)
            del self.running[job_id]
            status, error = (
                (queue.CANCELLED, "cancelled")
                if cancel
                else (queue.FAILED, f"timed out after {limit:g} s (PERSONA_JOB_TIMEOUT_S)")
            )
            self._write(
                f"finish {job_id}",
                functools.partial(
                    queue.finish, job_id=job_id, owner=attempt.owner, status=status, error=error
                ),
                job_id=job_id,
            )

    def _fill(self) -> None:
        while len(self.running) < self.workers and not self._stop.is_set():
            claimed = self._claim()
            if claimed is None:
                return
            job_id, owner = claimed
            stale = self.running.pop(job_id, None)
            if stale is not None:
                # Our own earlier attempt of this job lost its lease (hung) and the job came
                # straight back to us: end the old process before the new one starts.
                log.warning("job.attempt_superseded id=%s owner=%s", job_id, stale.owner)
                self.kill(stale.handle)
            spec = AttemptSpec(
                job_id=job_id,
                owner=owner,
                settings=_settings_dump(self.settings),
                kinds=self.services.kinds,
            )
            try:
                handle = self.launch(spec)
            except Exception as exc:
                log.exception("executor.launch_failed id=%s", job_id)
                first_line = (str(exc).strip().splitlines() or [""])[0][:300]
                self._release(job_id, owner, f"could not start a worker: {first_line}")
                return
            self.running[job_id] = RunningAttempt(job_id=job_id, owner=owner, handle=handle)

    def _claim(self) -> tuple[str, str] | None:
        """The next queued job's id and its new lease owner; None when there is nothing to
        claim or the write lock is busy (the next tick claims again). It looks first (a
        read), so that a tick with nothing to claim takes no write lock at all."""
        if self._lock_was_busy:
            return None
        settings = self.settings
        quota = settings.max_running_jobs_per_account
        with self.services.read() as db:
            if not queue.has_claimable(db, max_running_per_account=quota):
                return None
        claimed: list[tuple[str, str]] = []

        def claim(db: Session) -> None:
            job = queue.claim(
                db,
                self.prefix,
                lease_seconds=settings.lease_seconds,
                startup_seconds=settings.worker_startup_seconds,
                max_running_per_account=quota,
            )
            if job is not None:
                assert job.lease_owner is not None
                claimed.append((job.id, job.lease_owner))

        if not self._try_write("claim", claim):
            return None  # rolled back: what ``claim`` saw is not ours
        return claimed[0] if claimed else None


def _log_lost(job_id: str, how: str, status: object) -> None:
    """After a lost attempt's release is committed: what became of its job (None: the
    attempt had written its own end)."""
    if status is not None:
        log.warning("job.worker_lost id=%s how=%r now=%s", job_id, how, status)


def _settings_dump(settings: Any) -> dict[str, Any]:
    data: dict[str, Any] = settings.model_dump(mode="json")
    # The worker must use the same database even when the URL was derived from data_dir.
    data["database_url"] = settings.resolved_database_url
    return data
