"""Engine, sessions and migrations.

SQLite (the embedded default) runs in WAL mode with a busy timeout, so the API
and the worker processes can read while one of them writes. PostgreSQL works by
URL alone, with a lock timeout as long as SQLite's busy timeout.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS_DIR = Path(__file__).with_name("migrations")
READ_ONLY = "persona_read_only"
LOCK_WAIT_MS = "persona_lock_wait_ms"
BUSY_TIMEOUT_MS = 30_000


def make_engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        engine = create_engine(
            url, connect_args={"check_same_thread": False, "timeout": BUSY_TIMEOUT_MS / 1000}
        )

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection, _record):
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
            cursor.close()
            # Let SQLAlchemy, not pysqlite, decide when a transaction begins.
            dbapi_connection.isolation_level = None

        # A transaction that may write takes the write lock up front. A deferred
        # BEGIN that reads and then writes can fail with SQLITE_BUSY when another
        # process wrote in between (the busy timeout does not help there);
        # IMMEDIATE waits its turn instead. Read-only transactions (see
        # ``read_only``) begin deferred: in WAL mode they never wait for a writer.
        # A transaction given a lock wait (see ``transaction``) waits that long for the
        # write lock instead of the whole busy timeout.
        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn):
            options = conn.get_execution_options()
            if options.get(READ_ONLY):
                conn.exec_driver_sql("BEGIN")
                return
            wait_ms = options.get(LOCK_WAIT_MS)
            if wait_ms is None:
                conn.exec_driver_sql("BEGIN IMMEDIATE")
                return
            conn.exec_driver_sql(f"PRAGMA busy_timeout={int(wait_ms)}")
            try:
                conn.exec_driver_sql("BEGIN IMMEDIATE")
            finally:
                conn.exec_driver_sql(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")

        return engine
    engine = create_engine(url, pool_pre_ping=True)
    if engine.dialect.name == "postgresql":
        # PostgreSQL waits for a lock without a bound by default; SQLite gives up after its
        # busy timeout. The same bound on both (a transaction's lock_wait_s lowers it). Set
        # per connection rather than as a startup option, which poolers such as PgBouncer
        # refuse.
        @event.listens_for(engine, "connect")
        def _postgres_lock_timeout(dbapi_connection, _record):
            cursor = dbapi_connection.cursor()
            cursor.execute(f"SET lock_timeout = {BUSY_TIMEOUT_MS}")
            cursor.close()
            dbapi_connection.commit()

    return engine


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def migrate(url: str) -> None:
    """Bring the database at ``url`` to the newest schema (Alembic ``upgrade head``)."""
    from alembic import command
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    command.upgrade(config, "head")


@contextmanager
def transaction(
    factory: sessionmaker[Session], *, lock_wait_s: float | None = None
) -> Iterator[Session]:
    """One transaction that may write. ``lock_wait_s`` bounds how long it waits for a lock:
    SQLite's write lock (``OperationalError`` SQLITE_BUSY after it) or, on PostgreSQL, each row
    or table lock (``lock_timeout`` for this transaction alone; ``OperationalError`` with
    SQLSTATE 55P03 after it). :func:`busy_lock` tells either from other failures."""
    with factory() as session, session.begin():
        if lock_wait_s is not None:
            # at least 1 ms: PostgreSQL's lock_timeout 0 means no bound at all
            wait_ms = max(1, math.ceil(lock_wait_s * 1000))
            conn = session.connection(execution_options={LOCK_WAIT_MS: wait_ms})
            if conn.dialect.name == "postgresql":
                # set_config(..., true) is SET LOCAL: it ends with the transaction
                conn.execute(
                    text("SELECT set_config('lock_timeout', :wait, true)"), {"wait": f"{wait_ms}ms"}
                )
        yield session


def busy_lock(exc: OperationalError) -> Literal["database", "row"] | None:
    """Which lock :func:`transaction`'s ``lock_wait_s`` gave up waiting for, if ``exc`` says
    one: SQLite's write lock (``"database"``: no other write can be made until it is free) or
    a PostgreSQL row or table lock (``"row"``: SQLSTATE 55P03, lock_not_available; writes
    elsewhere can go on)."""
    orig = exc.orig
    sqlstate = getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)  # psycopg 3, 2
    if getattr(orig, "sqlite_errorname", "") == "SQLITE_BUSY":
        return "database"
    return "row" if sqlstate == "55P03" else None


@contextmanager
def read_only(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A transaction that only reads: on SQLite it takes no write lock. Closing the session
    ends it (the pool rolls the connection back) and keeps the loaded objects readable."""
    with factory() as session:
        session.connection(execution_options={READ_ONLY: True})
        yield session
