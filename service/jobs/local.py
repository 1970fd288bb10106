"""The embedded executor: N worker slots, each job in a fresh spawned process.

Fresh processes because libsumo holds one simulation per process and is not thread-safe,
and because a finished job then gives all its memory back. ``spawn`` (not ``fork``): the
service process has threads and open database connections that a fork would copy.
No broker: the database is the queue.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
from multiprocessing.connection import wait
from multiprocessing.process import BaseProcess
from typing import Any

from service.jobs.slots import SlotExecutor
from service.jobs.worker import AttemptSpec, child_main

log = logging.getLogger("persona.jobs")

KILL_WAIT_S = 4.0


class LocalExecutor(SlotExecutor):
    name = "local"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._context = multiprocessing.get_context("spawn")

    def launch(self, spec: AttemptSpec) -> BaseProcess:
        process = self._context.Process(
            target=child_main,
            args=(spec, os.getpid()),
            name=f"persona-job-{spec.job_id}",
            daemon=False,  # a daemonic process may not start SUMO worker processes
        )
        process.start()
        log.info("job.launched id=%s pid=%s", spec.job_id, process.pid)
        return process

    def poll(self, handle: Any) -> str | None:
        process: BaseProcess = handle
        if process.is_alive():
            return None
        process.join(timeout=1)
        code = process.exitcode
        if code == 0:
            return ""
        if code is not None and code < 0:
            return f"worker process killed by signal {signal.Signals(-code).name}"
        return f"worker process exited with code {code}"

    def idle(self, timeout: float) -> None:
        if not self.running or len(self.running) < self.workers:
            # A free slot: a submission (wake) is what we wait for.
            super().idle(timeout)
            return
        # All slots busy: wake the moment a job process ends, so the next job starts at once.
        wait([a.handle.sentinel for a in self.running.values()], timeout)

    def kill(self, handle: Any) -> None:
        process: BaseProcess = handle
        pid = process.pid
        if pid is not None:
            # The job runs in its own process group (see worker.child_main): this ends
            # the job process and any SUMO it started in one go.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)
        with contextlib.suppress(Exception):
            process.kill()
        process.join(timeout=KILL_WAIT_S)
