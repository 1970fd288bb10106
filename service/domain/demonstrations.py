"""Demonstrations: immutable time series of one driver.

Bytes live in the blob store under their sha256 (canonical Parquet); the row in
the database holds the metadata. The blob is written before the row is
committed, so a crash leaves at worst an unreferenced blob, never a row without
its data.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from typing import Any

import pandas as pd
from sqlalchemy import delete as sql_delete
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.config import Settings
from service.domain import demo_format, drivers, minari_format
from service.domain.context import ServiceContext
from service.domain.ownership import get_owned, list_owned
from service.errors import InvalidDemonstration, PayloadTooLarge
from service.storage.blobs import BlobStore, release_unreferenced
from service.storage.models import Account, Demonstration, Driver, new_id


@dataclass(frozen=True)
class Quota:
    """Per-account storage caps (``PERSONA_MAX_ACCOUNT_*``)."""

    demonstrations: int
    rows: int
    bytes: int

    @classmethod
    def from_settings(cls, settings: Settings) -> Quota:
        return cls(
            demonstrations=settings.max_account_demonstrations,
            rows=settings.max_account_rows,
            bytes=settings.max_account_bytes,
        )


def usage(db: Session, account: Account) -> tuple[int, int, int]:
    """The account's stored demonstrations, rows and Parquet bytes: three aggregates over
    its rows (``meta.stored_bytes`` is written by :func:`_store`)."""
    count, rows, stored = db.execute(
        select(
            func.count(Demonstration.id),
            func.coalesce(func.sum(Demonstration.rows), 0),
            func.coalesce(func.sum(Demonstration.meta["stored_bytes"].as_integer()), 0),
        ).where(Demonstration.account_id == account.id)
    ).one()
    return int(count), int(rows), int(stored)


def check_quota(
    db: Session,
    account: Account,
    quota: Quota,
    *,
    demonstrations: int = 0,
    rows: int = 0,
    stored_bytes: int = 0,
) -> None:
    """Refuse (413) what would take the account over a cap, before anything is written."""
    have_demos, have_rows, have_bytes = usage(db, account)
    for what, have, add, cap in (
        ("demonstrations", have_demos, demonstrations, quota.demonstrations),
        ("rows", have_rows, rows, quota.rows),
        ("bytes", have_bytes, stored_bytes, quota.bytes),
    ):
        # ">= cap" with nothing to add: a full account is refused before its upload is parsed.
        if have + add > cap or (add == 0 and have >= cap):
            raise PayloadTooLarge(
                f"account quota: this would store {have + add} {what} "
                f"(the account has {have}, the limit is {cap}); delete demonstrations first"
            )


def _demonstration(
    driver: Driver,
    canonical: demo_format.CanonicalDemonstration,
    sha: str,
    *,
    source: str,
    name: str,
    meta: dict[str, Any],
) -> Demonstration:
    return Demonstration(
        id=new_id("dem"),
        account_id=driver.account_id,
        driver_id=driver.id,
        name=name,
        source=source,
        sha256=sha,
        rows=canonical.rows,
        dt=canonical.dt,
        duration_s=canonical.duration_s,
        columns=list(canonical.columns),
        stats=canonical.stats,
        meta={**meta, "stored_bytes": len(canonical.parquet)},
    )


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
    # Inside the write transaction: a deletion checks references under the same lock, so the
    # blob cannot be released between this put and the commit. When the caller put it
    # earlier (outside the lock, with its fsync), this is only a stat.
    sha = blobs.put(canonical.parquet)
    demo = _demonstration(driver, canonical, sha, source=source, name=name, meta=meta)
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
    quota: Quota | None = None,
) -> Demonstration:
    """Store a validated demonstration for one of the account's drivers."""
    driver = drivers.get(db, account, driver_id)
    if quota is not None:
        check_quota(
            db,
            account,
            quota,
            demonstrations=1,
            rows=canonical.rows,
            stored_bytes=len(canonical.parquet),
        )
    return _store(db, blobs, driver, canonical, source=source, name=name, meta=meta or {})


def same_content(db: Session, driver_id: str, sha256: str) -> Demonstration | None:
    """The driver's demonstration with exactly these canonical bytes, if it has one."""
    return db.scalar(
        select(Demonstration)
        .where(Demonstration.driver_id == driver_id, Demonstration.sha256 == sha256)
        .order_by(Demonstration.created_at, Demonstration.id)
        .limit(1)
    )


def store_once(
    db: Session,
    blobs: BlobStore,
    account: Account,
    driver_id: str,
    canonical: demo_format.CanonicalDemonstration,
    *,
    source: str,
    name: str = "",
    meta: dict[str, Any] | None = None,
    quota: Quota | None = None,
) -> tuple[Demonstration, bool]:
    """Like :func:`store`, but content the driver already has (the same sha256 of the
    canonical bytes) is not stored twice: returns (the existing demonstration, False)."""
    driver = drivers.get(db, account, driver_id)
    existing = same_content(db, driver.id, hashlib.sha256(canonical.parquet).hexdigest())
    if existing is not None:
        return existing, False
    demo = store(
        db, blobs, account, driver_id, canonical, source=source, name=name, meta=meta, quota=quota
    )
    return demo, True


def prepare_upload(
    data: bytes, *, fmt: str, max_rows: int, max_json_bytes: int | None = None
) -> demo_format.CanonicalDemonstration:
    """Parse and validate an upload (slow work: done before any transaction opens)."""
    if fmt == "minari":
        raise InvalidDemonstration(
            "a Minari dataset holds several episodes: import it with "
            "POST /v1/demonstrations/import?format=minari"
        )
    frame = demo_format.read_table(data, fmt, max_rows=max_rows, max_json_bytes=max_json_bytes)
    if any(c in frame.columns for c in demo_format.MULTI_DRIVER_KEYS):
        raise InvalidDemonstration(
            "this file has driver_id/episode_id columns: "
            "import it with POST /v1/demonstrations/import"
        )
    return demo_format.validate(frame, max_rows=max_rows)


PreparedImport = list[tuple[str, str, demo_format.CanonicalDemonstration]]
EXPORT_FORMATS = ("parquet", "csv", "minari")
MAX_MINARI_UNZIPPED = 256 * 1024 * 1024

# Rows per write transaction of an import: each batch holds SQLite's write lock for a few
# milliseconds, so other accounts' writes interleave with a 10,000-episode import.
IMPORT_BATCH = 200


def import_format(content_type: str | None) -> str:
    """An import's format from its Content-Type: a zip is a Minari dataset."""
    if "zip" in (content_type or "").lower():
        return "minari"
    return demo_format.guess_format(None, content_type)


def prepare_import(
    data: bytes, *, fmt: str, max_rows: int, max_json_bytes: int | None = None
) -> PreparedImport:
    """Validate every episode of a multi-driver file (or every episode of a zipped Minari
    dataset, ``fmt="minari"``) before anything is stored."""
    if fmt == "minari":
        # Unpacked, a dataset may take no more than an upload of its rows could.
        return minari_format.read_zip(data, max_rows=max_rows, max_bytes=MAX_MINARI_UNZIPPED)
    frame = demo_format.read_table(data, fmt, max_rows=max_rows, max_json_bytes=max_json_bytes)
    if len(frame) > max_rows:
        raise PayloadTooLarge(f"{len(frame)} rows is more than the limit of {max_rows}")
    prepared: PreparedImport = []
    for driver_name, episode, columns in demo_format.split_multi_driver(frame):
        rows = len(columns["t"]) if "t" in columns else 0
        try:
            canonical = demo_format.validate_columns(columns, rows=rows, max_rows=max_rows)
        except InvalidDemonstration as exc:
            raise InvalidDemonstration(
                f"driver {driver_name!r}, episode {episode!r}: {exc.message} "
                "(rows count within the episode)"
            ) from exc
        prepared.append((driver_name, episode, canonical))
    return prepared


@dataclass
class ImportedDemonstrations:
    """What an import stored (or found already stored) for one driver."""

    driver: Driver
    demonstrations: list[Demonstration]
    new: int = 0  # how many of them this import stored; the rest the driver already had

    def __iter__(self) -> Any:  # unpacks as (driver, demonstrations), as before
        return iter((self.driver, self.demonstrations))


def store_import(
    services: ServiceContext, account: Account, prepared: PreparedImport, *, fmt: str
) -> list[ImportedDemonstrations]:
    """One driver per ``driver_id`` (reused when the account has one of that name),
    one demonstration per episode. An episode whose content the driver already has (the
    same sha256, from an earlier import or upload or earlier in this file) is not stored
    again: the existing demonstration is listed instead.

    Nothing is written unless the whole import fits the account's quota. Rows then go in
    short transactions of :data:`IMPORT_BATCH` (one long one held SQLite's write lock for
    18 s on 10,000 episodes, and other writers fail after 30 s); if a batch fails, what the
    earlier batches stored is deleted again, so an import still lands whole or not at all.
    """
    blobs = services.blobs
    quota = Quota.from_settings(services.settings)
    names = list(dict.fromkeys(driver_name for driver_name, _, _ in prepared))
    shas = [hashlib.sha256(canonical.parquet).hexdigest() for _, _, canonical in prepared]
    with services.tx() as db:
        existing, known = _already_stored(db, account, names, shas)
        fresh = _fresh_episodes(prepared, shas, known)
        check_quota(
            db,
            account,
            quota,
            demonstrations=len(fresh),
            rows=sum(prepared[i][2].rows for i in fresh),
            stored_bytes=sum(len(prepared[i][2].parquet) for i in fresh),
        )
    # The blobs' writes (an fsync each) happen outside any transaction; _store's put inside
    # the batch is then a stat (and rewrites a blob a concurrent deletion released).
    written = [blobs.put(prepared[i][2].parquet) for i in fresh]
    created: list[str] = []
    stored: list[str] = []
    result: dict[str, ImportedDemonstrations] = {}
    try:
        with services.tx() as db:
            for driver_name in names:
                driver = existing.get(driver_name)
                if driver is None:
                    driver = drivers.create(
                        db, account, driver_name, "imported from a multi-driver car-following file"
                    )
                    created.append(driver.id)
                result[driver_name] = ImportedDemonstrations(driver, [])
        for start in range(0, len(prepared), IMPORT_BATCH):
            with services.tx() as db:
                for offset, (driver_name, episode, canonical) in enumerate(
                    prepared[start : start + IMPORT_BATCH]
                ):
                    entry = result[driver_name]
                    sha = shas[start + offset]
                    demo = known.get((driver_name, sha))
                    if demo is None:
                        meta = {"format": fmt, "episode_id": episode, "driver_id": driver_name}
                        demo = _store(
                            db,
                            blobs,
                            entry.driver,
                            canonical,
                            source="upload",
                            name=episode,
                            meta=meta,
                        )
                        known[(driver_name, sha)] = demo
                        stored.append(demo.id)
                        entry.new += 1
                    entry.demonstrations.append(demo)
    except BaseException:
        _undo_import(services, stored, created, written)
        raise
    return list(result.values())


def _already_stored(
    db: Session, account: Account, names: list[str], shas: list[str]
) -> tuple[dict[str, Driver], dict[tuple[str, str], Demonstration]]:
    """The account's drivers of these names, and (driver name, sha256) -> the earliest
    demonstration of that content such a driver already has."""
    existing = {
        d.name: d
        for d in db.scalars(
            select(Driver).where(Driver.account_id == account.id, Driver.name.in_(names))
        )
    }
    known: dict[tuple[str, str], Demonstration] = {}
    by_driver = {d.id: name for name, d in existing.items()}
    if by_driver:
        for earlier in db.scalars(
            select(Demonstration)
            .where(
                Demonstration.driver_id.in_(list(by_driver)),
                Demonstration.sha256.in_(sorted(set(shas))),
            )
            .order_by(Demonstration.created_at, Demonstration.id)
        ):
            known.setdefault((by_driver[earlier.driver_id], earlier.sha256), earlier)
    return existing, known


def _fresh_episodes(
    prepared: PreparedImport, shas: list[str], known: dict[tuple[str, str], Demonstration]
) -> list[int]:
    """Only what is new counts against the quota (and is written): the first episode of
    each (driver, content) that the driver does not have yet."""
    fresh: list[int] = []
    seen = set(known)
    for i, (driver_name, _, _) in enumerate(prepared):
        if (driver_name, shas[i]) not in seen:
            seen.add((driver_name, shas[i]))
            fresh.append(i)
    return fresh


def _undo_import(
    services: ServiceContext, stored: list[str], created: list[str], shas: list[str]
) -> None:
    """Delete what a failed import stored: its rows, the drivers it created (unless another
    upload used them meanwhile) and the blobs it wrote that nothing else references."""
    with services.tx() as db:
        for start in range(0, len(stored), IMPORT_BATCH):
            chunk = stored[start : start + IMPORT_BATCH]
            db.execute(sql_delete(Demonstration).where(Demonstration.id.in_(chunk)))
        used = set(
            db.scalars(select(Demonstration.driver_id).where(Demonstration.driver_id.in_(created)))
        )
        unused = [driver_id for driver_id in created if driver_id not in used]
        if unused:
            db.execute(sql_delete(Driver).where(Driver.id.in_(unused)))
        release_unreferenced(db, services.blobs, shas)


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


def delete(db: Session, blobs: BlobStore, account: Account, demo_id: str) -> None:
    """Delete the row, and its blob once no other row shares those bytes (identical uploads,
    by this or another account, are one blob)."""
    demo = get(db, account, demo_id)
    sha = demo.sha256
    db.delete(demo)
    release_unreferenced(db, blobs, [sha])


def read_parquet(blobs: BlobStore, demo: Demonstration) -> bytes:
    return blobs.get(demo.sha256)


def read_frame(blobs: BlobStore, demo: Demonstration) -> pd.DataFrame:
    return demo_format.from_parquet(blobs.get(demo.sha256))


EPISODE_COLUMNS = ("t", "speed", "gap", "leader_speed", "accel")


def episodes(
    blobs: BlobStore, demos: list[Demonstration], train_fraction: float | None = None
) -> list[Any]:
    """The demonstrations as the IRL library's episodes (named by id, of their driver); with
    ``train_fraction``, only that first part of each (the 70/30 protocol)."""
    from service.irl import Episode

    loaded = []
    for demo in demos:
        frame = read_frame(blobs, demo)
        if train_fraction:
            frame = frame.iloc[: int(train_fraction * len(frame))]
        columns = {c: frame[c].to_numpy(dtype=float) for c in EPISODE_COLUMNS if c in frame}
        loaded.append(Episode.from_columns(columns, name=demo.id, driver=demo.driver_id))
    return loaded


def export(
    blobs: BlobStore, demo: Demonstration, fmt: str, *, driver_name: str = ""
) -> tuple[bytes, str]:
    """The stored bytes for ``parquet``; a CSV rendering of them for ``csv``; a zipped
    one-episode Minari dataset ``persona/<id>-v0`` for ``minari``."""
    if fmt == "minari":
        episode = minari_format.episode(
            read_frame(blobs, demo),
            driver_name=driver_name or demo.driver_id,
            name=demo.name or demo.id,
            demonstration_id=demo.id,
            meta=demo.meta,
        )
        return minari_format.dataset_zip(f"persona/{demo.id}-v0", [episode]), "application/zip"
    if fmt == "parquet":
        return read_parquet(blobs, demo), "application/vnd.apache.parquet"
    if fmt == "csv":
        buffer = io.StringIO()
        read_frame(blobs, demo).to_csv(buffer, index=False)
        return buffer.getvalue().encode(), "text/csv"
    raise InvalidDemonstration(
        f"unknown export format {fmt!r}; supported: {', '.join(EXPORT_FORMATS)}"
    )
