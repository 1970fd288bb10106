"""Drivers: the people (or synthetic personas) whose style is learned."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain.ownership import get_owned, page
from service.storage.models import Account, Driver, new_id


def create(db: Session, account: Account, name: str, description: str = "") -> Driver:
    driver = Driver(id=new_id("drv"), account_id=account.id, name=name, description=description)
    db.add(driver)
    db.flush()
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


def delete(db: Session, account: Account, driver_id: str) -> None:
    db.delete(get(db, account, driver_id))
