"""How long a transaction waits for a lock, on both databases: SQLite's busy timeout and
PostgreSQL's lock_timeout, bounded alike, lowered for one transaction by ``lock_wait_s``."""

from __future__ import annotations

import sqlite3
from types import SimpleNamespace

import pytest
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

from service.storage import db
from tests.conftest import fresh_postgres_database


@pytest.mark.postgres
def test_postgres_waits_for_a_lock_as_long_as_sqlite_and_a_transaction_may_wait_less() -> None:
    with fresh_postgres_database() as url:
        engine = db.make_engine(url)
        factory = db.make_session_factory(engine)
        try:
            with factory() as session:
                assert session.execute(text("SHOW lock_timeout")).scalar() == "30s"
            with db.transaction(factory, lock_wait_s=1.0) as session:
                assert session.execute(text("SHOW lock_timeout")).scalar() == "1s"
            # never 0, which on PostgreSQL means no bound at all
            with db.transaction(factory, lock_wait_s=0.0001) as session:
                assert session.execute(text("SHOW lock_timeout")).scalar() == "1ms"
            with factory() as session:  # the connection back in the pool: its own bound again
                assert session.execute(text("SHOW lock_timeout")).scalar() == "30s"
        finally:
            engine.dispose()


def _error(orig: object) -> OperationalError:
    return OperationalError("UPDATE jobs", {}, orig)  # type: ignore[arg-type]


def test_sqlites_busy_lock_is_the_databases_and_postgresqls_a_rows() -> None:
    busy = sqlite3.OperationalError("database is locked")
    busy.sqlite_errorname = "SQLITE_BUSY"  # type: ignore[attr-defined]
    assert db.busy_lock(_error(busy)) == "database"
    assert db.busy_lock(_error(SimpleNamespace(sqlstate="55P03"))) == "row"
    assert db.busy_lock(_error(SimpleNamespace(pgcode="55P03"))) == "row"
    assert db.busy_lock(_error(SimpleNamespace(sqlstate="57014"))) is None  # statement timeout
    assert db.busy_lock(_error(sqlite3.OperationalError("disk I/O error"))) is None
