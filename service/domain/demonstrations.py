"""Demonstrations: immutable time series of one driver.

Bytes live in the blob store under their sha256 (canonical Parquet); the row in
the database holds the metadata. The blob is written before the row is
committed, so a crash leaves at worst an unreferenced blob, never a row without
its data.
"""

from __future__ import annotations

import io
from typing import Any

import pandas as pd
from sqlalchemy.orm import Session

from service.domain import demo_format, drivers
from service.domain.ownership import get_owned, list_owned
from service.errors import InvalidDemonstration
from service.storage.blobs import BlobStore
from service.storage.models import Account, Demonstration, Driver, new_id


def _store(
    db: Session,
    blobs: BlobStore,
    driver: Driver,
    canonical: demo_format.CanonicalDemonstration,
    *,
    source: str,
    name: str,
    meta: dict[str, Any],
) -> Demonstration:
    sha = blobs.put(canonical.parquet)
    demo = Demonstration(
        id=new_id("dem"),
        account_id=driver.account_id,
        driver_id=driver.id,
        name=name,
        source=source,
        sha256=sha,
        rows=canonical.rows,
        dt=canonical.dt,
        duration_s=canonical.duration_s,
        columns=list(canonical.frame.columns),
        stats=canonical.stats,
        meta=meta,
    )
    db.add(demo)
    db.flush()
    return demo


def store(
    db: Session,
    blobs: BlobStore,
    account: Account,
    driver_id: str,
    canonical: demo_format.CanonicalDemonstration,
    *,
    source: str,
    name: str = "",
    meta: dict[str, Any] | None = None,
) -> Demonstration:
    """Store a validated demonstration for one of the account's drivers."""
    driver = drivers.get(db, account, driver_id)
    return _store(db, blobs, driver, canonical, source=source, name=name, meta=meta or {})


def prepare_upload(data: bytes, *, fmt: str, max_rows: int) -> demo_format.CanonicalDemonstration:
    """Parse and validate an upload (slow work: done before any transaction opens)."""
    frame = demo_format.read_table(data, fmt)
    if any(c in frame.columns for c in demo_format.MULTI_DRIVER_KEYS):
        raise InvalidDemonstration(
            "this file has driver_id/episode_id columns: "
            "import it with POST /v1/demonstrations/import"
        )
    return demo_format.validate(frame, max_rows=max_rows)


PreparedImport = list[tuple[str, str, demo_format.CanonicalDemonstration]]


def prepare_import(data: bytes, *, fmt: str, max_rows: int) -> PreparedImport:
    """Validate every episode of a multi-driver file before anything is stored."""
    frame = demo_format.read_table(data, fmt)
    if len(frame) > max_rows:
        demo_format.validate(frame, max_rows=max_rows)  # raises PayloadTooLarge
    prepared: PreparedImport = []
    for driver_name, episode, table in demo_format.split_multi_driver(frame):
        try:
            canonical = demo_format.validate(table, max_rows=max_rows)
        except InvalidDemonstration as exc:
            raise InvalidDemonstration(
                f"driver {driver_name!r}, episode {episode!r}: {exc.message} "
                "(rows count within the episode)"
            ) from exc
        prepared.append((driver_name, episode, canonical))
    return prepared


def store_import(
    db: Session, blobs: BlobStore, account: Account, prepared: PreparedImport, *, fmt: str
) -> list[tuple[Driver, list[Demonstration]]]:
    """One driver per ``driver_id`` (reused when the account has one of that name),
    one demonstration per episode."""
    result: dict[str, tuple[Driver, list[Demonstration]]] = {}
    for driver_name, episode, canonical in prepared:
        if driver_name not in result:
            driver = drivers.find_by_name(db, account, driver_name) or drivers.create(
                db, account, driver_name, "imported from a multi-driver car-following file"
            )
            result[driver_name] = (driver, [])
        driver, demos = result[driver_name]
        meta = {"format": fmt, "episode_id": episode, "driver_id": driver_name}
        demos.append(_store(db, blobs, driver, canonical, source="upload", name=episode, meta=meta))
    return list(result.values())


def get(db: Session, account: Account, demo_id: str) -> Demonstration:
    return get_owned(db, Demonstration, account, demo_id, "demonstration")


def list_(
    db: Session,
    account: Account,
    *,
    driver_id: str | None = None,
    offset: int = 0,
    limit: int = 100,
) -> tuple[list[Demonstration], int]:
    return list_owned(db, Demonstration, account, driver_id=driver_id, offset=offset, limit=limit)


def delete(db: Session, account: Account, demo_id: str) -> None:
    # The blob stays: another demonstration may share its bytes.
    db.delete(get(db, account, demo_id))


def read_parquet(blobs: BlobStore, demo: Demonstration) -> bytes:
    return blobs.get(demo.sha256)


def read_frame(blobs: BlobStore, demo: Demonstration) -> pd.DataFrame:
    return demo_format.from_parquet(blobs.get(demo.sha256))


def export(blobs: BlobStore, demo: Demonstration, fmt: str) -> tuple[bytes, str]:
    """The stored bytes for ``parquet``; a CSV rendering of them for ``csv``."""
    if fmt == "parquet":
        return read_parquet(blobs, demo), "application/vnd.apache.parquet"
    if fmt == "csv":
        buffer = io.StringIO()
        read_frame(blobs, demo).to_csv(buffer, index=False)
        return buffer.getvalue().encode(), "text/csv"
    raise InvalidDemonstration(f"unknown export format {fmt!r}; use parquet or csv")
