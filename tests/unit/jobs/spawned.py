"""What the tests that run real job processes share: a service with a short lease, an
executor whose attempts run a given function, and a look at the job's row."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from service.config import Settings
from service.jobs.local import LocalExecutor
from service.jobs.worker import AttemptSpec
from service.state import Services
from service.storage.models import Job

# What an attempt's process runs: the attempt and the database URL.
AttemptTarget = Callable[[AttemptSpec, str], None]


@contextmanager
def leased_services(tmp_path: Path, lease_seconds: float, **settings: Any) -> Iterator[Services]:
    """The service's state without an executor, with leases of ``lease_seconds``."""
    services = Services.create(
        Settings.model_validate(
            {
                "data_dir": tmp_path,
                "executor": "none",
                "admin_key": "admin-key-for-tests",
                "lease_seconds": lease_seconds,
                "heartbeat_seconds": 0.5,
                **settings,
            }
        )
    )
    try:
        yield services
    finally:
        services.engine.dispose()


class TargetExecutor(LocalExecutor):
    """The local executor, each attempt spawned as ``target(spec, database_url)``."""

    def __init__(self, services: Services, target: AttemptTarget, **options: Any) -> None:
        super().__init__(services, **options)
        self.target = target

    def launch(self, spec: AttemptSpec) -> Any:
        process = self._context.Process(
            target=self.target, args=(spec, self.settings.resolved_database_url), daemon=True
        )
        process.start()
        return process


def job_row(services: Services, job_id: str) -> Job:
    with services.read() as db:
        job = db.get(Job, job_id)
        assert job is not None
        return job
