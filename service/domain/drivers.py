"""Drivers: the people (or synthetic personas) whose style is learned.

Deleting a driver deletes what was learned about them (see docs/jobs.md, "Deleting"):
demonstrations, controllers, the finished jobs of the driver with their artifacts and
events, and every blob nothing else points at. Queued and running jobs of the driver are
cancelled instead (their rows stay, so whoever polls them sees why they ended).
"""

from __future__ import annotations

import logging

from sqlalchemy import delete as sql_delete
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.domain.ownership import get_owned, page
from service.errors import Conflict
from service.jobs import queue
from service.storage.blobs import BlobStore, release_unreferenced
from service.storage.models import (
    Account,
    Artifact,
    Controller,
    Demonstration,
    Driver,
    Job,
    new_id,
)

log = logging.getLogger("persona.drivers")


def _name_taken(existing: Driver) -> Conflict:
    return Conflict(f"a driver named {existing.name!r} already exists: {existing.id}")


def create(db: Session, account: Account, name: str, description: str = "") -> Driver:
    """A new driver; names are unique per account (commands and the import find drivers by
    name, so two of one name made them pick one silently): an existing name is a 409."""
    existing = find_by_name(db, account, name)
    if existing is not None:
        raise _name_taken(existing)
    driver = Driver(id=new_id("drv"), account_id=account.id, name=name, description=description)
    db.add(driver)
    try:
        # A savepoint: a concurrent create of the same name fails here (the unique index),
        # and the caller's transaction stays usable.
        with db.begin_nested():
            db.flush()
    except IntegrityError:
        raced = find_by_name(db, account, name)
        if raced is None:
            raise
        raise _name_taken(raced) from None
    return driver


def get(db: Session, account: Account, driver_id: str) -> Driver:
    return get_owned(db, Driver, account, driver_id, "driver")


def find_by_name(db: Session, account: Account, name: str) -> Driver | None:
    return db.scalar(
        select(Driver).where(Driver.account_id == account.id, Driver.name == name).limit(1)
    )


def list_(
    db: Session, account: Account, *, offset: int = 0, limit: int = 100
) -> tuple[list[Driver], int]:
    query = select(Driver).where(Driver.account_id == account.id)
    return page(db, query, Driver.created_at, offset=offset, limit=limit)


def delete(db: Session, blobs: BlobStore, account: Account, driver_id: str) -> list[str]:
    """Delete the driver and everything learned from them; returns the ids of the jobs
    that were cancelled (the caller wakes the executor so that running ones end now)."""
    driver = get(db, account, driver_id)
    # Jobs first: a running attempt commits its results in a transaction that locks its job
    # row before it inserts rows pointing at the driver, so taking the job rows first orders
    # this deletion and that commit (on PostgreSQL, instead of deadlocking on the driver).
    jobs = list(
        db.scalars(
            select(Job)
            .where(Job.account_id == account.id, Job.driver_id == driver.id)
            .with_for_update()
        )
    )
    reason = f"driver {driver.id} was deleted"
    cancelled = [job.id for job in jobs if job.status in queue.ACTIVE]
    for job in jobs:
        if job.status in queue.ACTIVE:
            queue.cancel_for(db, job, reason)
    finished = [job.id for job in jobs if job.id not in cancelled]
    shas: list[str] = []
    if finished:
        shas += db.scalars(select(Artifact.sha256).where(Artifact.job_id.in_(finished)))
    shas += db.scalars(select(Demonstration.sha256).where(Demonstration.driver_id == driver.id))
    shas += db.scalars(select(Controller.sha256).where(Controller.driver_id == driver.id))
    # Explicit deletes rather than the foreign keys' ON DELETE CASCADE alone: jobs name their
    # driver without a foreign key (a cancelled job's row outlives its driver on purpose),
    # and the blob check below must see every row that pointed at a blob gone.
    if finished:
        db.execute(sql_delete(Job).where(Job.id.in_(finished)))  # events, artifacts cascade
    db.execute(sql_delete(Controller).where(Controller.driver_id == driver.id))
    db.execute(sql_delete(Demonstration).where(Demonstration.driver_id == driver.id))
    db.delete(driver)
    released = release_unreferenced(db, blobs, shas)
    log.info(
        "driver.deleted id=%s jobs_cancelled=%d jobs_deleted=%d blobs_deleted=%d",
        driver.id,
        len(cancelled),
        len(finished),
        len(released),
    )
    return cancelled
