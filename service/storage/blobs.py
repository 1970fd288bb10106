"""Content-addressed blob store: a file's name is the sha256 of its bytes.

Identical bytes are stored once, and a stored blob never changes, which is what
makes demonstrations immutable. Writes go to a temporary file first and are
renamed into place, so a crash never leaves a half-written blob under a valid name.

Because identical bytes share one blob, deleting a row must not delete its blob while
another row still points at it: :func:`release_unreferenced` checks every table that holds
a blob's sha256 (demonstrations, controllers, artifacts, population models) inside the
deleting transaction.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import secrets
import tempfile
from collections.abc import Iterable
from pathlib import Path

from sqlalchemy import event, select, union
from sqlalchemy.orm import Session

from service.errors import NotFound
from service.storage.models import Artifact, Controller, Demonstration, Population

log = logging.getLogger("persona.blobs")

# Every column that names a blob. A new table that stores a sha256 must be listed here, or
# deleting another row with the same bytes would take its blob away.
BLOB_COLUMNS = (Demonstration.sha256, Controller.sha256, Artifact.sha256, Population.sha256)


class BlobStore:
    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def path(self, sha256: str) -> Path:
        return self.root / sha256[:2] / sha256

    def put(self, data: bytes) -> str:
        sha = hashlib.sha256(data).hexdigest()
        target = self.path(sha)
        if target.exists():
            return sha
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".tmp-")
        try:
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return sha

    def get(self, sha256: str) -> bytes:
        try:
            return self.path(sha256).read_bytes()
        except FileNotFoundError:
            pass
        # A deletion moved it aside and the process died before its transaction ended (so
        # the rows still exist): the bytes are intact under the trash name. Content-addressed,
        # so bringing them back is always right.
        for moved in sorted(self.path(sha256).parent.glob(f".trash-{sha256}-*")):
            with contextlib.suppress(FileNotFoundError):
                os.replace(moved, self.path(sha256))
                break
        try:
            return self.path(sha256).read_bytes()
        except FileNotFoundError as exc:
            raise NotFound(f"blob {sha256} is missing from the store") from exc

    def exists(self, sha256: str) -> bool:
        return self.path(sha256).exists()

    def trash(self, sha256: str) -> Path | None:
        """Move a blob out of its name (still on disk): undone by :meth:`restore`."""
        source = self.path(sha256)
        target = source.with_name(f".trash-{sha256}-{secrets.token_hex(4)}")
        try:
            os.replace(source, target)
        except FileNotFoundError:
            return None
        return target


def referenced(db: Session, shas: Iterable[str]) -> set[str]:
    """Which of ``shas`` some row still points at (after the caller's deletes were flushed)."""
    wanted = sorted(set(shas))
    if not wanted:
        return set()
    query = union(*(select(column).where(column.in_(wanted)) for column in BLOB_COLUMNS))
    return {row[0] for row in db.execute(query)}


def release_unreferenced(db: Session, blobs: BlobStore, shas: Iterable[str]) -> list[str]:
    """Delete the blobs of ``shas`` that no row points at any more, once ``db`` commits.

    Call it inside the deleting transaction, after the deletes. The blobs are moved aside now
    and unlinked after the commit; a rollback puts them back, so a failed deletion never
    leaves rows without their bytes. On SQLite the transaction holds the write lock, and
    every writer stores its blob inside its own write transaction, so no new reference can
    appear between the check and the commit.
    """
    db.flush()
    candidates = sorted(set(shas) - referenced(db, shas))
    moved = [(sha, path) for sha in candidates if (path := blobs.trash(sha)) is not None]
    if not moved:
        return []
    ended: list[str] = []  # the first of commit and rollback decides; the other is a no-op

    def unlink(_: Session) -> None:
        if ended:
            return
        ended.append("commit")
        for _sha, path in moved:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        log.info("blobs.deleted count=%d", len(moved))

    def restore(_: Session, _previous: object = None) -> None:
        if ended:
            return
        ended.append("rollback")
        for sha, path in moved:
            with contextlib.suppress(FileNotFoundError):
                os.replace(path, blobs.path(sha))

    event.listen(db, "after_commit", unlink, once=True)
    event.listen(db, "after_soft_rollback", restore, once=True)
    return [sha for sha, _ in moved]
