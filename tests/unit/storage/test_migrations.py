"""The Alembic migrations create exactly the schema the models describe."""

from __future__ import annotations

from pathlib import Path

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from service.storage import db
from service.storage.models import Base


def test_migrations_match_models(tmp_path: Path, database_url: str | None) -> None:
    url = database_url or f"sqlite:///{tmp_path / 'm.db'}"
    db.migrate(url)
    db.migrate(url)  # idempotent: a second start changes nothing
    engine = db.make_engine(url)
    try:
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    finally:
        engine.dispose()
    assert diff == []


def test_sqlite_runs_in_wal_mode(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'w.db'}"
    db.migrate(url)
    engine = db.make_engine(url)
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    engine.dispose()


def test_sqlite_reads_do_not_wait_for_a_writer(tmp_path: Path) -> None:
    from sqlalchemy import text

    url = f"sqlite:///{tmp_path / 'r.db'}"
    db.migrate(url)
    factory = db.make_session_factory(db.make_engine(url))
    with db.transaction(factory) as writer:
        writer.execute(
            text(
                "INSERT INTO accounts (id, name, is_admin, created_at) "
                "VALUES ('a', 'a', 0, '2026-01-01')"
            )
        )
        # The writer holds its lock right now, on this very thread, so a reader that had to
        # wait for it would wait until the busy timeout raises: reading at all, and seeing
        # the state before the write, is the check.
        with db.read_only(factory) as reader:
            assert reader.execute(text("SELECT count(*) FROM accounts")).scalar() == 0
    with db.read_only(factory) as reader:
        assert reader.execute(text("SELECT count(*) FROM accounts")).scalar() == 1
