"""Drivers: the people (or synthetic personas) whose style is learned."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.errors import NotFound
from service.storage.models import Account, Driver, new_id


def create(db: Session, account: Account, name: str, description: str = "") -> Driver:
    driver = Driver(id=new_id("drv"), account_id=account.id, name=name, description=description)
    db.add(driver)
    db.flush()
    return driver


def get(db: Session, account: Account, driver_id: str) -> Driver:
    """Another account's driver is answered exactly like a missing one."""
    driver = db.get(Driver, driver_id)
    if driver is None or driver.account_id != account.id:
        raise NotFound(f"driver {driver_id} not found")
    return driver


def find_by_name(db: Session, account: Account, name: str) -> Driver | None:
    return db.scalar(
        select(Driver).where(Driver.account_id == account.id, Driver.name == name).limit(1)
    )


def list_(
    db: Session, account: Account, *, offset: int = 0, limit: int = 100
) -> tuple[list[Driver], int]:
    where = Driver.account_id == account.id
    count = db.scalar(select(func.count()).select_from(Driver).where(where)) or 0
    rows = db.scalars(
        select(Driver).where(where).order_by(Driver.created_at).offset(offset).limit(limit)
    )
    return list(rows), count


def delete(db: Session, account: Account, driver_id: str) -> None:
    db.delete(get(db, account, driver_id))
