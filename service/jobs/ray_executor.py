"""The Ray executor: each job attempt is one Ray task on an existing cluster.

``PERSONA_EXECUTOR=ray`` and ``PERSONA_RAY_ADDRESS=host:port``. Tasks run with
``num_cpus=1, max_retries=0, retry_exceptions=False``: retries are the database's
decision (leases and ``max_attempts``), never Ray's, or a job could run twice. The task
writes progress and results to the database itself, so the workers need the database
(and, for SQLite, the data directory) at the same path: use PostgreSQL for a cluster of
several machines. Cancellation is ``ray.cancel(force=True)``, which kills the worker
process.

``ray`` is imported lazily: the API process imports it only with this executor.

:func:`map_tasks` fans many independent function calls out over the same cluster (for
evaluations and benchmarks).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from service.jobs import queue
from service.jobs.slots import SlotExecutor
from service.jobs.worker import AttemptSpec, ray_main

log = logging.getLogger("persona.jobs")

T = TypeVar("T")
R = TypeVar("R")
NAMESPACE = "persona"
KILL_WAIT_S = 4.5


def connect(address: str | None) -> Any:
    """``ray.init`` on an existing cluster (idempotent); returns the ``ray`` module."""
    import ray

    if not ray.is_initialized():
        # ray.init replaces the main thread's SIGTERM handler with sys.exit, which cut the
        # service's graceful stop short: its running jobs were not given back and the next
        # start counted their attempts. The handler that was there (uvicorn's) is put back.
        on_main_thread = threading.current_thread() is threading.main_thread()
        sigterm = signal.getsignal(signal.SIGTERM) if on_main_thread else None
        ray.init(
            address=address or "auto",
            namespace=NAMESPACE,
            ignore_reinit_error=True,
            logging_level=logging.WARNING,
            log_to_driver=False,
            include_dashboard=False,
        )
        if on_main_thread and sigterm is not None:
            signal.signal(signal.SIGTERM, sigterm)
    return ray


class RayExecutor(SlotExecutor):
    name = "ray"

    def start(self) -> RayExecutor:
        ray = connect(self.settings.ray_address)
        self._ray = ray
        self._remote = ray.remote(num_cpus=1, max_retries=0, retry_exceptions=False)(ray_main)
        super().start()
        return self

    def launch(self, spec: AttemptSpec) -> Any:
        ref = self._remote.options(name=f"persona-job-{spec.job_id}").remote(spec)
        log.info("job.launched id=%s ray_task=%s", spec.job_id, ref.task_id().hex())
        return ref

    def poll(self, handle: Any) -> str | None:
        ray = self._ray
        ready, _ = ray.wait([handle], timeout=0)
        if not ready:
            return None
        try:
            ray.get(handle, timeout=5)
        except Exception as exc:  # WorkerCrashedError, TaskCancelledError, RayTaskError
            return f"ray task failed: {type(exc).__name__}: {str(exc).splitlines()[0][:300]}"
        return ""

    def idle(self, timeout: float) -> None:
        if not self.running or len(self.running) < self.workers:
            super().idle(timeout)
            return
        # All slots busy: return as soon as one task ends, so the next job starts at once.
        handles = [a.handle for a in self.running.values()]
        self._ray.wait(handles, num_returns=1, timeout=timeout)

    def kill(self, handle: Any) -> None:
        ray = self._ray
        try:
            ray.cancel(handle, force=True)
        except Exception:
            log.exception("job.ray_cancel_failed")
        deadline = time.monotonic() + KILL_WAIT_S
        while time.monotonic() < deadline:
            ready, _ = ray.wait([handle], timeout=0.2)
            if ready:
                return

    def kill_hung(self, handle: Any, lease: queue.Lease) -> None:
        # A frozen Ray worker cannot take part in ray.cancel's shutdown, so force-cancel
        # waits for it in vain. When it runs on this host, end the process directly (Ray
        # then sees a crashed worker, and the task has no retries).
        if lease.worker_host == socket.gethostname() and lease.worker_pid:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(lease.worker_pid, signal.SIGKILL)
        self.kill(handle)

    def stop(self) -> None:
        super().stop()
        try:
            self._ray.shutdown()
        except Exception:
            log.exception("executor.ray_shutdown_failed")


def map_tasks(
    fn: Callable[[T], R],
    items: Iterable[T],
    *,
    address: str | None = None,
    num_cpus: float = 1,
    max_in_flight: int | None = None,
) -> list[R]:
    """``[fn(item) for item in items]`` as Ray tasks on the cluster, results in order.

    ``fn`` must be importable by the workers (a module-level function). At most
    ``max_in_flight`` tasks are submitted at a time (default: no limit; Ray queues them),
    which bounds the memory of pending arguments. A task's exception is raised here.
    """
    if address is None:
        from service.config import get_settings

        address = get_settings().ray_address
    ray = connect(address)
    remote = ray.remote(num_cpus=num_cpus, max_retries=0, retry_exceptions=False)(fn)
    values = list(items)
    refs: list[Any] = []
    in_flight: list[Any] = []
    for value in values:
        if max_in_flight and len(in_flight) >= max_in_flight:
            _, in_flight = ray.wait(in_flight, num_returns=1)
        ref = remote.remote(value)
        refs.append(ref)
        in_flight.append(ref)
    return list(ray.get(refs))
