"""Engine, sessions and migrations.

SQLite (the embedded default) runs in WAL mode with a busy timeout, so the API
and the worker processes can read while one of them writes. PostgreSQL works by
URL alone.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS_DIR = Path(__file__).with_name("migrations")
READ_ONLY = "persona_read_only"


def make_engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection, _record):
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA busy_timeout=30000")
            cursor.close()
            # Let SQLAlchemy, not pysqlite, decide when a transaction begins.
            dbapi_connection.isolation_level = None

        # A transaction that may write takes the write lock up front. A deferred
        # BEGIN that reads and then writes can fail with SQLITE_BUSY when another
        # process wrote in between (the busy timeout does not help there);
        # IMMEDIATE waits its turn instead. Read-only transactions (see
        # ``read_only``) begin deferred: in WAL mode they never wait for a writer.
        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn):
            readonly = conn.get_execution_options().get(READ_ONLY)
            conn.exec_driver_sql("BEGIN" if readonly else "BEGIN IMMEDIATE")

        return engine
    return create_engine(url, pool_pre_ping=True)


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
def transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    with factory() as session, session.begin():
        yield session


@contextmanager
def read_only(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A transaction that only reads: on SQLite it takes no write lock. Closing the session
    ends it (the pool rolls the connection back) and keeps the loaded objects readable."""
    with factory() as session:
        session.connection(execution_options={READ_ONLY: True})
        yield session
