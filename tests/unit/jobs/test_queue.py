"""The database queue: claims, leases, fencing, requeues, recovery, one controller per job."""

from __future__ import annotations

import os
import secrets
import socket
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path

import pytest
import sqlalchemy as sa
from sqlalchemy import func, select

from service.config import Settings
from service.domain import accounts, controllers, drivers
from service.domain.jobs import events as job_events
from service.domain.jobs import request_hash
from service.domain.kinds import KINDS
from service.errors import InvalidInput
from service.jobs import queue, worker
from service.jobs.worker import Attempt, AttemptSpec, run_attempt
from service.state import Services
from service.storage.models import Controller, Job, JobEvent, new_id


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def services(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Services]:
    """SQLite always; PostgreSQL (a fresh database per test) with PERSONA_TEST_POSTGRES_URL."""
    database_url = None
    admin = None
    if request.param == "postgres":
        base = os.environ.get("PERSONA_TEST_POSTGRES_URL")
        if not base:
            pytest.skip("PERSONA_TEST_POSTGRES_URL is not set")
        name = f"persona_jobs_{secrets.token_hex(4)}"
        admin = sa.create_engine(base, isolation_level="AUTOCOMMIT")
        with admin.connect() as conn:
            conn.execute(sa.text(f"CREATE DATABASE {name}"))
        database_url = sa.make_url(base).set(database=name).render_as_string(hide_password=False)
    settings = Settings.model_validate(
        {
            "data_dir": tmp_path,
            "executor": "none",
            "admin_key": "admin-key-for-tests",
            "database_url": database_url,
        }
    )
    services = Services.create(settings)
    yield services
    services.engine.dispose()
    if admin is not None:
        with admin.connect() as conn:
            conn.execute(sa.text(f"DROP DATABASE {name} WITH (FORCE)"))
        admin.dispose()


def add_job(services: Services, account_id: str | None = None, **fields: object) -> str:
    with services.tx() as db:
        if account_id is None:
            account_id = accounts.create_account(db, new_id("acct"))[0].id
        job = Job(
            id=new_id("job"),
            account_id=account_id,
            kind="record",
            status="queued",
            request={"kind": "record"},
            request_hash="x",
            created_at=queue.now(),
            max_attempts=fields.pop("max_attempts", 3),
            attempts=0,
            progress=0.0,
            phase="",
            iteration=0,
            cancel_requested=False,
            result={},
            **fields,
        )
        db.add(job)
        db.flush()
        return job.id


def expire(services: Services, job_id: str) -> None:
    with services.tx() as db:
        job = db.get(Job, job_id)
        assert job is not None
        job.lease_expires_at = queue.now() - timedelta(seconds=1)


def test_claim_takes_the_oldest_and_leases_it(services: Services) -> None:
    first, second = add_job(services), add_job(services)
    with services.tx() as db:
        job = queue.claim(db, "me", lease_seconds=10)
        assert job is not None and job.id == first
        assert job.status == "running" and job.attempts == 1
        assert job.lease_owner == f"me/{first}/1"
        assert job.lease_expires_at is not None
    with services.tx() as db:
        assert queue.claim(db, "me", lease_seconds=10).id == second  # type: ignore[union-attr]
        assert queue.claim(db, "me", lease_seconds=10) is None


def test_claim_respects_running_quota_per_account(services: Services) -> None:
    a = add_job(services)
    with services.tx() as db:
        account_id = db.get(Job, a).account_id  # type: ignore[union-attr]
    b = add_job(services, account_id)
    c = add_job(services)  # another account
    with services.tx() as db:
        assert queue.claim(db, "w", lease_seconds=10, max_running_per_account=1).id == a  # type: ignore[union-attr]
        # The same account is at its limit: the other account's job goes first.
        assert queue.claim(db, "w", lease_seconds=10, max_running_per_account=1).id == c  # type: ignore[union-attr]
        assert queue.claim(db, "w", lease_seconds=10, max_running_per_account=1) is None
    assert b


def test_lost_lease_fences_the_old_attempt(services: Services) -> None:
    job_id = add_job(services)
    with services.tx() as db:
        owner = queue.claim(db, "w", lease_seconds=10).lease_owner  # type: ignore[union-attr]
    with services.tx() as db:
        assert queue.heartbeat(db, job_id, owner, lease_seconds=10) == (True, False)
    expire(services, job_id)
    with services.tx() as db:
        assert queue.requeue_expired(db) == [(job_id, "queued")]
    with services.tx() as db:
        new_owner = queue.claim(db, "w2", lease_seconds=10).lease_owner  # type: ignore[union-attr]
    assert new_owner != owner
    with services.tx() as db:
        assert queue.heartbeat(db, job_id, owner, lease_seconds=10) == (False, False)
        assert not queue.progress(
            db, job_id, owner, lease_seconds=10, phase="x", fraction=0.5, iteration=1, loss=None
        )
        assert queue.finish(db, job_id, owner, "succeeded", result={}) is None
    with services.tx() as db:
        job = queue.finish(db, job_id, new_owner, "succeeded", result={"ok": 1})
        assert job is not None and job.status == "succeeded" and job.attempts == 2


def test_expired_lease_fails_after_max_attempts(services: Services) -> None:
    job_id = add_job(services, max_attempts=2)
    for attempt in (1, 2):
        with services.tx() as db:
            assert queue.claim(db, "w", lease_seconds=10).attempts == attempt  # type: ignore[union-attr]
        expire(services, job_id)
        with services.tx() as db:
            queue.requeue_expired(db)
    with services.tx() as db:
        job = db.get(Job, job_id)
        assert job is not None and job.status == "failed"
        assert "lease expired" in (job.error or "") and "after 2 attempts" in (job.error or "")
        kinds = db.scalars(select(JobEvent.kind).where(JobEvent.job_id == job_id)).all()
        assert kinds.count("status") == 4  # running, queued, running, failed


def test_cancel_requested_expired_job_ends_cancelled(services: Services) -> None:
    job_id = add_job(services)
    with services.tx() as db:
        queue.claim(db, "w", lease_seconds=10)
        db.get(Job, job_id).cancel_requested = True  # type: ignore[union-attr]
    expire(services, job_id)
    with services.tx() as db:
        assert queue.requeue_expired(db) == [(job_id, "cancelled")]


def test_graceful_release_keeps_the_retry(services: Services) -> None:
    job_id = add_job(services, max_attempts=1)
    with services.tx() as db:
        owner = queue.claim(db, "w", lease_seconds=10).lease_owner  # type: ignore[union-attr]
    with services.tx() as db:
        assert queue.release_owned(db, job_id, owner, "stop", count_attempt=False) == "queued"
        assert db.get(Job, job_id).attempts == 0  # type: ignore[union-attr]


def test_recover_orphans_only_takes_dead_owners(services: Services) -> None:
    host = socket.gethostname()
    dead = add_job(services)
    alive = add_job(services)
    elsewhere = add_job(services)
    dead_pid = 2**22 + 12345  # above any pid_max default: never a live process
    owners = {
        dead: f"{host}/{dead_pid}/{dead}/1",
        alive: f"{host}/1/{alive}/1",  # pid 1 is always alive
        elsewhere: f"another-host/{dead_pid}/{elsewhere}/1",
    }
    with services.tx() as db:
        for job_id, owner in owners.items():
            job = db.get(Job, job_id)
            assert job is not None
            job.status, job.lease_owner, job.attempts = "running", owner, 1
            job.lease_expires_at = queue.now() + timedelta(seconds=60)
    with services.tx() as db:
        assert queue.recover_orphans(db) == [(dead, "queued")]


def test_one_controller_per_job(services: Services) -> None:
    with services.tx() as db:
        account, _ = accounts.create_account(db, "owner")
        driver = drivers.create(db, account, "d")
        ids = {
            controllers.create_for_job(
                db,
                account_id=account.id,
                driver_id=driver.id,
                job_id="job_x",
                algorithm="idm",
                sha256="0" * 64,
                parameters={},
                metrics={},
                lineage={},
            ).id
            for _ in range(2)
        }
        assert len(ids) == 1
        assert db.scalar(select(func.count()).select_from(Controller)) == 1
        assert driver.current_controller_id in ids


def test_run_attempt_without_the_lease_writes_nothing(services: Services) -> None:
    job_id = add_job(services)
    with services.tx() as db:
        queue.claim(db, "w", lease_seconds=10)
    spec = AttemptSpec(
        job_id=job_id,
        owner="someone-else/1/x/1",
        settings={
            **services.settings.model_dump(mode="json"),
            "database_url": services.settings.resolved_database_url,
        },
        kinds=services.kinds,
    )
    assert run_attempt(spec, exit_on_lost=False) == "lost"
    with services.tx() as db:
        assert db.get(Job, job_id).status == "running"  # type: ignore[union-attr]


def test_request_hash_ignores_key_order() -> None:
    assert request_hash({"a": 1, "b": [1, 2]}) == request_hash({"b": [1, 2], "a": 1})
    assert request_hash({"a": 1}) != request_hash({"a": 2})


def test_unknown_kind_is_invalid_input() -> None:
    with pytest.raises(InvalidInput, match="unknown job kind"):
        KINDS.parse({"kind": "nope"})
    assert KINDS.names() == ["evaluate", "population", "record", "run", "train"]


def test_retried_train_job_reuses_its_controller(services: Services) -> None:
    """An attempt that finds the job's controller already committed adds no second one."""
    import numpy as np

    from service.domain import demonstrations
    from service.domain import jobs as jobs_domain

    t = np.arange(300) * 0.1
    leader = 15 + 3 * np.sin(t / 4)
    speed = leader - 0.5
    gap = 20 + 2 * np.cos(t / 4)
    csv = "t,speed,gap,leader_speed\n" + "".join(
        f"{a:.2f},{b:.4f},{c:.4f},{d:.4f}\n"
        for a, b, c, d in zip(t, speed, gap, leader, strict=True)
    )
    canonical = demonstrations.prepare_upload(csv.encode(), fmt="csv", max_rows=10_000)
    with services.tx() as db:
        account, _ = accounts.create_account(db, "trainer")
        driver = drivers.create(db, account, "d")
        demo = demonstrations.store(
            db, services.blobs, account, driver.id, canonical, source="upload"
        )
    body = {
        "kind": "train",
        "driver_id": driver.id,
        "demonstration_ids": [demo.id],
        "algorithm": "idm_default",
        "config": {},
    }
    job, created = jobs_domain.submit(services, account, body)
    assert created
    with services.tx() as db:
        owner = queue.claim(db, "w", lease_seconds=30).lease_owner  # type: ignore[union-attr]
        earlier = controllers.create_for_job(
            db,
            account_id=account.id,
            driver_id=driver.id,
            job_id=job.id,
            algorithm="idm_default",
            sha256="0" * 64,
            parameters={},
            metrics={},
            lineage={},
        )
    spec = AttemptSpec(
        job_id=job.id,
        owner=owner,
        settings={
            **services.settings.model_dump(mode="json"),
            "database_url": services.settings.resolved_database_url,
        },
        kinds=services.kinds,
    )
    assert run_attempt(spec, exit_on_lost=False) == "succeeded"
    with services.tx() as db:
        finished = db.get(Job, job.id)
        assert finished is not None and finished.result["controller_id"] == earlier.id
        count = db.scalar(
            select(func.count()).select_from(Controller).where(Controller.job_id == job.id)
        )
        assert count == 1


def test_concurrent_claims_never_share_a_job(services: Services) -> None:
    from concurrent.futures import ThreadPoolExecutor

    job_ids = {add_job(services) for _ in range(20)}

    def claimer(n: int) -> list[str]:
        taken = []
        while True:
            with services.tx() as db:
                job = queue.claim(db, f"w{n}", lease_seconds=30)
                if job is None:
                    return taken
                taken.append(job.id)

    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(claimer, range(4)))
    claimed = [job_id for taken in results for job_id in taken]
    assert sorted(claimed) == sorted(job_ids)  # each exactly once


class FakeClock:
    """The worker's clock, moved by hand: write intervals without waiting for them."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.slept: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


def progress_attempt(
    services: Services, monkeypatch: pytest.MonkeyPatch
) -> tuple[str, Attempt, FakeClock]:
    """An attempt on a claimed job whose progress writes run on a fake clock (interval 1 s)."""
    clock = FakeClock()
    monkeypatch.setattr(worker, "time", clock)
    monkeypatch.setattr(worker, "PROGRESS_INTERVAL_S", 1.0)
    job_id = add_job(services)
    with services.tx() as db:
        owner = queue.claim(db, "w", lease_seconds=10).lease_owner  # type: ignore[union-attr]
    spec = AttemptSpec(
        job_id=job_id,
        owner=str(owner),
        settings={
            **services.settings.model_dump(mode="json"),
            "database_url": services.settings.resolved_database_url,
        },
        kinds=services.kinds,
    )
    return job_id, Attempt(spec, exit_on_lost=False), clock


def progress_events(services: Services, job_id: str) -> list[dict[str, object]]:
    with services.read() as db:
        return [e.data for e in job_events(db, job_id) if e.kind == "progress"]


def test_coalesced_progress_keeps_the_last_loss(
    services: Services, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Updates within one write interval are coalesced to the newest, but a loss is not
    dropped for a later update without one (a fast fit, then "storing")."""
    job_id, attempt, clock = progress_attempt(services, monkeypatch)
    try:
        attempt.progress("loading", 0.0)  # written: the first update of the attempt
        attempt.progress("calibrate", 0.4, 5, 2.0)  # within the interval: coalesced
        attempt.progress("calibrate", 0.9, 10, 1.5)
        attempt.progress("storing", 1.0)
        attempt._flush(force=True)
    finally:
        attempt.engine.dispose()
    events = progress_events(services, job_id)
    assert [(e["phase"], e["loss"]) for e in events] == [
        ("loading", None),
        ("calibrate", 1.5),
        ("storing", None),
    ]
    # The end's flush wrote the kept loss at once and "storing" one interval after it.
    assert clock.slept == [1.0]


def test_progress_alternating_with_and_without_a_loss_keeps_the_write_rate(
    services: Services, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A kept loss takes a write interval like any other update: a fit that alternates
    updates with and without a loss writes once per interval, not once per loss."""
    job_id, attempt, clock = progress_attempt(services, monkeypatch)
    try:
        attempt.progress("loading", 0.0)
        for i in range(50):  # all within one interval
            attempt.progress("fit", i / 50, i, 10.0 - i / 10)
            attempt.progress("fit", i / 50, i, message="checking")
        assert len(progress_events(services, job_id)) == 1
        clock.now += 1.0
        attempt.progress("fit", 1.0, 50, message="checking")  # the kept loss goes first
        clock.now += 1.0
        attempt._flush(force=False)
    finally:
        attempt.engine.dispose()
    events = progress_events(services, job_id)
    assert [(e["phase"], e["iteration"], e["loss"]) for e in events] == [
        ("loading", 0, None),
        ("fit", 49, pytest.approx(5.1)),
        ("fit", 50, None),
    ]
