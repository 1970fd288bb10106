"""One attempt of one job, inside the job's own process (a spawned process or a Ray task).

The attempt talks to the database itself (it is given the settings, hence the DB URL):
it heartbeats its lease from a background thread, writes throttled progress, and commits
its results together with the final status. Every write is fenced by the attempt's lease
owner token (see :mod:`service.jobs.queue`); when the lease is gone the process exits at
once, because someone else now owns the job.

This module imports nothing heavy at the top: a spawned process starts by importing it,
and the job kind imports numpy/torch/SUMO only when it needs them. The kinds arrive with the
attempt (:attr:`AttemptSpec.kinds`), from the service that started the executor: this package
never names the domain that defines them.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.jobs.kinds import KindRegistry

log = logging.getLogger("persona.jobs.worker")

# At most ~4 progress writes per second per job: the database is shared by everything.
PROGRESS_INTERVAL_S = 0.25
EXIT_LEASE_LOST = 75


@dataclass(frozen=True)
class AttemptSpec:
    job_id: str
    owner: str
    settings: dict[str, Any]  # Settings.model_dump(mode="json"): the worker rebuilds them
    # The service's job kinds. Pickled by reference (module and name), so the job process
    # imports the modules that define them when it unpickles the spec.
    kinds: KindRegistry


class LeaseLost(Exception):
    pass


class Attempt:
    """The :class:`service.jobs.kinds.JobContext` of a running attempt."""

    def __init__(self, spec: AttemptSpec, *, exit_on_lost: bool) -> None:
        from service.config import Settings
        from service.storage import db as storage_db
        from service.storage.blobs import BlobStore

        self.spec = spec
        self.job_id = spec.job_id
        self.owner = spec.owner
        self._settings = Settings.model_validate(spec.settings)
        self.engine = storage_db.make_engine(self._settings.resolved_database_url)
        self.factory = storage_db.make_session_factory(self.engine)
        self.blobs = BlobStore(self._settings.blob_dir)
        self.account_id = ""
        self.attempt = int(spec.owner.rsplit("/", 1)[-1]) if "/" in spec.owner else 1
        self.exit_on_lost = exit_on_lost
        self.cancel_requested = threading.Event()
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._pending: dict[str, Any] | None = None
        # An update with a loss that a later one without a loss superseded before it was
        # written: it goes out first, so a loss curve keeps its last point.
        self._pending_loss: dict[str, Any] | None = None
        self._last_write = 0.0
        self._thread: threading.Thread | None = None

    @property
    def settings(self) -> Any:
        return self._settings

    @contextmanager
    def tx(self) -> Iterator[Any]:
        from service.storage import db as storage_db

        with storage_db.transaction(self.factory) as session:
            yield session

    @contextmanager
    def read(self) -> Iterator[Any]:
        """A read-only transaction: on SQLite it does not wait for (or block) the writer."""
        from service.storage import db as storage_db

        with storage_db.read_only(self.factory) as session:
            yield session

    # Lease --------------------------------------------------------------------------------

    def beat(self) -> None:
        from service.jobs import queue

        with self.tx() as db:
            owned, cancel = queue.heartbeat(
                db,
                self.job_id,
                self.owner,
                lease_seconds=self._settings.lease_seconds,
                worker=(socket.gethostname(), os.getpid()),
            )
        if cancel:
            self.cancel_requested.set()
        if not owned:
            self._lose()

    def _lose(self) -> None:
        self.lost.set()
        log.warning("job.lease_lost id=%s owner=%s", self.job_id, self.owner)
        if self.exit_on_lost:
            # Another attempt owns the job now; stop using CPU (and SUMO) for nothing.
            os._exit(EXIT_LEASE_LOST)

    def _heartbeat_loop(self) -> None:
        interval = self._settings.heartbeat_seconds
        next_beat = time.monotonic() + interval
        while not self._stop.wait(min(PROGRESS_INTERVAL_S, interval)):
            try:
                self._flush(force=False)
                if time.monotonic() >= next_beat:
                    self.beat()
                    next_beat = time.monotonic() + interval
            except Exception:  # a busy database must not kill the job; the lease has slack
                log.exception("job.heartbeat_failed id=%s", self.job_id)

    def start_heartbeat(self) -> None:
        self._thread = threading.Thread(
            target=self._heartbeat_loop, name=f"heartbeat-{self.job_id}", daemon=True
        )
        self._thread.start()

    def stop_heartbeat(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    # Progress -----------------------------------------------------------------------------

    def progress(
        self,
        phase: str,
        fraction: float,
        iteration: int = 0,
        loss: float | None = None,
        message: str = "",
    ) -> None:
        from service.jobs.kinds import Cancelled

        if self.cancel_requested.is_set():
            raise Cancelled("cancelled by request")
        if self.lost.is_set():
            raise LeaseLost(self.job_id)
        if loss is not None:
            loss = float(loss)
            if loss != loss or loss in (float("inf"), float("-inf")):
                loss = None
        update = {
            "phase": phase,
            "fraction": float(fraction),
            "iteration": int(iteration),
            "loss": loss,
            "message": message,
        }
        with self._lock:
            # Updates between writes are coalesced to the newest, but a loss is not thrown
            # away for an update that reports none (a fit's last loss, then "storing"): it
            # is kept, and written before the newest, each in its own write interval.
            superseded = self._pending
            if loss is not None:
                self._pending_loss = None
            elif superseded is not None and superseded["loss"] is not None:
                self._pending_loss = superseded
            self._pending = update
        self._flush(force=False)

    def _flush(self, *, force: bool) -> None:
        """Write the oldest pending update if a write interval has passed since the last.

        ``force`` (an attempt's end) writes everything pending: the first update at once, a
        second one an interval later, so a job's writes stay within the rate to its end."""
        from service.jobs import queue

        written = 0
        while True:
            with self._lock:
                update = self._pending_loss or self._pending
                if update is None:
                    return
                wait = self._last_write + PROGRESS_INTERVAL_S - time.monotonic()
                if wait <= 0 or (force and written == 0):
                    if update is self._pending_loss:
                        self._pending_loss = None
                    else:
                        self._pending = None
                    self._last_write = time.monotonic()
                    with self.tx() as db:
                        owned = queue.progress(
                            db,
                            self.job_id,
                            self.owner,
                            lease_seconds=self._settings.lease_seconds,
                            **update,
                        )
                    written += 1
                    if not owned:
                        break
                    continue
                if not force:
                    return
            time.sleep(wait)
        self._lose()

    def log(self, message: str, level: str = "info") -> None:
        from service.jobs import queue

        with self.tx() as db:
            queue.log_line(db, self.job_id, self.owner, message, level)


def run_attempt(spec: AttemptSpec, *, exit_on_lost: bool = True) -> str:
    """Run one attempt to its end; returns the final status it wrote (or ``lost``)."""
    from service.jobs import kinds, queue
    from service.storage.models import Job

    attempt = Attempt(spec, exit_on_lost=exit_on_lost)
    try:
        attempt.beat()  # records host/pid at once, so the job's worker is visible
        if attempt.lost.is_set():
            return "lost"
        with attempt.read() as db:
            job = db.get(Job, spec.job_id)
            assert job is not None
            attempt.account_id = job.account_id
            kind_name, request = job.kind, dict(job.request)
        attempt.start_heartbeat()
        log.info("job.started id=%s kind=%s pid=%d", spec.job_id, kind_name, os.getpid())
        status = queue.FAILED
        error: str | None = None
        commit: kinds.Commit | None = None
        try:
            kind = spec.kinds.get(kind_name)
            commit = kind.run(attempt, request)
            attempt._flush(force=True)
            status = queue.SUCCEEDED
            if attempt.cancel_requested.is_set():
                # Cancelled while the last stretch ran without progress calls: the user asked
                # for no result, so none is committed.
                commit, status, error = None, queue.CANCELLED, "cancelled by request"
        except kinds.Cancelled:
            status, error = queue.CANCELLED, "cancelled by request"
        except LeaseLost:
            return "lost"
        except Exception as exc:
            from service.errors import PersonaError

            message = exc.message if isinstance(exc, PersonaError) else str(exc)
            error = f"{type(exc).__name__}: {message}"[:4000]
            log.error("job.error id=%s %s\n%s", spec.job_id, error, traceback.format_exc())
        attempt.stop_heartbeat()
        return _finish(attempt, status, commit, error)
    finally:
        attempt.stop_heartbeat()
        attempt.engine.dispose()


def _finish(attempt: Attempt, status: str, commit: Any, error: str | None) -> str:
    """Commit the results with the final status, in one transaction, or end the job failed
    with the reason when the results can no longer be stored."""
    from sqlalchemy.exc import IntegrityError

    from service.errors import PersonaError
    from service.jobs import queue

    spec = attempt.spec
    try:
        with attempt.tx() as db:
            # The job row first: whoever deletes what the results point at (a driver) locks
            # it before deleting, so the two are ordered, and a cancel they set is seen here.
            job = queue.lock_owned(db, spec.job_id, spec.owner)
            if job is None:
                return "lost"  # someone else owns the job now; nothing is written
            if job.cancel_requested and status == queue.SUCCEEDED:
                # Cancelled (by request, or because its driver was deleted) after the last
                # progress call: the results are not wanted, and may point at deleted rows.
                commit, status, error = None, queue.CANCELLED, "cancelled by request"
            result = commit(db) if commit is not None else None
            if queue.finish(db, spec.job_id, spec.owner, status, result=result, error=error):
                return status
            # Lost the lease while finishing: undo the results with the transaction.
            db.rollback()
            return "lost"
    except (IntegrityError, PersonaError) as exc:
        # The results point at something deleted meanwhile. Retrying would fail the same
        # way, so the job ends failed now, with the reason, and nothing of it is stored.
        message = exc.message if isinstance(exc, PersonaError) else str(exc.orig)
        reason = f"{type(exc).__name__}: could not store the results: {message}"[:4000]
        log.error("job.commit_failed id=%s %s", spec.job_id, reason)
        with attempt.tx() as db:
            if queue.finish(db, spec.job_id, spec.owner, queue.FAILED, error=reason):
                return queue.FAILED
        return "lost"


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when the thread that spawned it goes away, so a killed
    service leaves no job processes behind (the restarted service requeues their jobs)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    except OSError:
        pass


def child_main(spec: AttemptSpec, parent_pid: int) -> None:
    """Entry point of a spawned job process (the local executor)."""
    # Own process group: cancelling kills the job *and* its SUMO children with one killpg.
    os.setsid()
    _die_with_parent()
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
    # One math thread per job: N workers on N cores must not oversubscribe them.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    status = run_attempt(spec)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0 if status != "lost" else EXIT_LEASE_LOST)


def ray_main(spec: AttemptSpec) -> str:
    """Entry point of a Ray task (the Ray executor)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    return run_attempt(spec, exit_on_lost=True)
