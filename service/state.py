"""What the running service holds: settings, database, blobs, live sessions, jobs.

This is where the service is put together from its layers; the domain sees it through
:class:`service.domain.context.ServiceContext` and the executors through
:class:`service.jobs.slots.ExecutorHost`, so neither imports this module.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.domain.accounts import KeyCache
from service.domain.kinds import KINDS
from service.domain.sessions import SessionPool
from service.jobs.kinds import KindRegistry
from service.storage import db as storage_db
from service.storage.blobs import BlobStore


@dataclass
class Services:
    settings: Settings
    engine: Engine
    factory: sessionmaker[Session]
    blobs: BlobStore
    sessions: SessionPool
    executor: Any = None
    keys: KeyCache = field(default_factory=lambda: KeyCache(0.0))
    extras: dict[str, Any] = field(default_factory=dict)
    # The job kinds this service accepts and its executor runs (the domain's list).
    kinds: KindRegistry = field(default_factory=lambda: KINDS)

    @classmethod
    def create(cls, settings: Settings, *, migrate: bool = True) -> Services:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        url = settings.resolved_database_url
        if migrate:
            storage_db.migrate(url)
        engine = storage_db.make_engine(url)
        return cls(
            settings=settings,
            engine=engine,
            factory=storage_db.make_session_factory(engine),
            blobs=BlobStore(settings.blob_dir),
            keys=KeyCache(settings.auth_cache_s),
            sessions=SessionPool(
                max_sessions=settings.max_sessions,
                idle_timeout_s=settings.session_idle_timeout_s,
                startup_timeout_s=settings.session_startup_timeout_s,
                max_per_account=settings.sessions_per_account,
                max_streams_per_account=settings.max_streams_per_account,
                steps_per_s=settings.session_steps_per_s,
                steps_burst=settings.session_steps_burst,
                messages_per_s=settings.session_messages_per_s,
                messages_burst=settings.session_messages_burst,
            ),
        )

    @contextmanager
    def tx(self, *, lock_wait_s: float | None = None) -> Iterator[Session]:
        """One transaction: committed when the block ends, rolled back on an error.
        ``lock_wait_s``: see :func:`service.storage.db.transaction`."""
        with storage_db.transaction(self.factory, lock_wait_s=lock_wait_s) as session:
            yield session

    @contextmanager
    def read(self) -> Iterator[Session]:
        """A read-only transaction (polling, listing): never waits for SQLite's writer."""
        with storage_db.read_only(self.factory) as session:
            yield session
