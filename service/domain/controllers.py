"""Controllers: the versioned result of training (what a train job creates).

Only what a job needs lives here for now; the controller routes add reading, listing and
activation. The blob (``controller.to_bytes()``) is written to the content-addressed store
before the row is committed, so a row never points at missing bytes.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain.ownership import get_owned, list_owned
from service.errors import NotFound
from service.storage.blobs import BlobStore, release_unreferenced
from service.storage.models import Account, Artifact, Controller, Driver, new_id


def for_job(db: Session, job_id: str) -> Controller | None:
    return db.scalar(select(Controller).where(Controller.job_id == job_id))


def create_for_job(
    db: Session,
    *,
    account_id: str,
    driver_id: str,
    job_id: str,
    algorithm: str,
    sha256: str,
    parameters: dict[str, Any],
    metrics: dict[str, Any],
    lineage: dict[str, Any],
) -> Controller:
    """The job's controller; an existing one is returned, never a second (job_id is unique)."""
    existing = for_job(db, job_id)
    if existing is not None:
        return existing
    driver = db.get(Driver, driver_id)
    if driver is None:
        # Deleted while the job trained: say so, instead of a foreign-key error.
        raise NotFound(f"driver {driver_id} was deleted; the controller was not stored")
    controller = Controller(
        id=new_id("ctl"),
        account_id=account_id,
        driver_id=driver_id,
        job_id=job_id,
        algorithm=algorithm,
        sha256=sha256,
        parameters=parameters,
        metrics=metrics,
        lineage=lineage,
    )
    db.add(controller)
    # A driver's first controller becomes the one that drives for them; later ones wait
    # to be activated explicitly, so retraining never silently changes a live persona.
    if driver.current_controller_id is None:
        driver.current_controller_id = controller.id
    db.flush()
    return controller


def add_artifact(
    db: Session,
    *,
    account_id: str,
    job_id: str,
    name: str,
    media_type: str,
    sha256: str,
    size: int,
) -> Artifact:
    artifact = Artifact(
        id=new_id("art"),
        account_id=account_id,
        job_id=job_id,
        name=name,
        media_type=media_type,
        sha256=sha256,
        size=size,
    )
    db.add(artifact)
    db.flush()
    return artifact


def result_links(controller: Controller) -> dict[str, Any]:
    """What a train job's ``result`` says about its controller."""
    return {
        "controller_id": controller.id,
        "controller": f"/v1/controllers/{controller.id}",
        "algorithm": controller.algorithm,
        "metrics": controller.metrics,
    }


def get(db: Session, account: Account, controller_id: str) -> Controller:
    return get_owned(db, Controller, account, controller_id, "controller")


def list_(
    db: Session,
    account: Account,
    *,
    driver_id: str | None = None,
    offset: int = 0,
    limit: int = 100,
) -> tuple[list[Controller], int]:
    return list_owned(db, Controller, account, driver_id=driver_id, offset=offset, limit=limit)


def activate(db: Session, account: Account, controller_id: str) -> Controller:
    """Make this controller the one that drives for its driver."""
    controller = get(db, account, controller_id)
    driver = db.get(Driver, controller.driver_id)
    assert driver is not None
    driver.current_controller_id = controller.id
    return controller


def delete(db: Session, blobs: BlobStore, account: Account, controller_id: str) -> None:
    """Delete the controller, and its blob once nothing else has the same bytes."""
    controller = get(db, account, controller_id)
    driver = db.get(Driver, controller.driver_id)
    if driver is not None and driver.current_controller_id == controller.id:
        # The newest remaining controller takes over, or none.
        newer = db.scalar(
            select(Controller)
            .where(Controller.driver_id == driver.id, Controller.id != controller.id)
            .order_by(Controller.created_at.desc())
            .limit(1)
        )
        driver.current_controller_id = newer.id if newer else None
    sha = controller.sha256
    db.delete(controller)
    release_unreferenced(db, blobs, [sha])


def is_current(db: Session, controller: Controller) -> bool:
    driver = db.get(Driver, controller.driver_id)
    return driver is not None and driver.current_controller_id == controller.id


def load_bytes(blobs: Any, controller: Controller) -> bytes:
    return blobs.get(controller.sha256)


def get_artifact(db: Session, account: Account, artifact_id: str) -> Artifact:
    return get_owned(db, Artifact, account, artifact_id, "artifact")


def artifacts_of_job(db: Session, account: Account, job_id: str) -> list[Artifact]:
    rows = db.scalars(
        select(Artifact)
        .where(Artifact.job_id == job_id, Artifact.account_id == account.id)
        .order_by(Artifact.created_at)
    )
    return list(rows)
