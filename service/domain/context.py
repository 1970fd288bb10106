"""What use cases need of the running service, as a protocol.

:class:`service.state.Services` implements it. The domain names this protocol instead of
that class because ``service.state`` assembles the service out of the domain (the session
pool, the job kinds): importing it back from here would close a cycle.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Any, Protocol

from sqlalchemy.orm import Session

from service.config import Settings
from service.domain.sessions import SessionPool
from service.jobs.kinds import KindRegistry
from service.storage.blobs import BlobStore


class ServiceContext(Protocol):
    @property
    def settings(self) -> Settings: ...

    @property
    def blobs(self) -> BlobStore: ...

    @property
    def sessions(self) -> SessionPool: ...

    @property
    def kinds(self) -> KindRegistry:
        """The job kinds the service accepts (``service.domain.kinds.KINDS``)."""
        ...

    @property
    def executor(self) -> Any:
        """The running executor (it has ``wake()``), or None when this process runs no jobs."""
        ...

    def tx(self) -> AbstractContextManager[Session]:
        """One transaction: committed when the block ends, rolled back on an error."""
        ...

    def read(self) -> AbstractContextManager[Session]:
        """A read-only transaction: never waits for SQLite's writer."""
        ...
