"""What every account-owned object shares: lookup by id, and paginated listing."""

from __future__ import annotations

from typing import Any, TypeVar

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from service.errors import NotFound
from service.storage.models import Account

T = TypeVar("T")


def get_owned(db: Session, model: type[T], account: Account, object_id: str, what: str) -> T:
    """The account's object; another account's is answered exactly like a missing one."""
    row = db.get(model, object_id)
    if row is None or getattr(row, "account_id", None) != account.id:
        raise NotFound(f"{what} {object_id} not found")
    return row


def page(
    db: Session, query: Select[Any], *order: Any, offset: int, limit: int
) -> tuple[list[Any], int]:
    """One page of ``query`` in ``order`` and the total count of its rows."""
    count = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    return list(db.scalars(query.order_by(*order).offset(offset).limit(limit))), count


def list_owned(
    db: Session,
    model: Any,
    account: Account,
    *,
    driver_id: str | None = None,
    offset: int = 0,
    limit: int = 100,
) -> tuple[list[Any], int]:
    """The account's objects of ``model`` (those of one of its drivers), oldest first."""
    from service.storage.models import Driver

    query = select(model).where(model.account_id == account.id)
    if driver_id:
        get_owned(db, Driver, account, driver_id, "driver")
        query = query.where(model.driver_id == driver_id)
    return page(db, query, model.created_at, offset=offset, limit=limit)
