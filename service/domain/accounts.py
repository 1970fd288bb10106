"""Accounts and API keys.

A key is ``pk_<random>``; only its sha256 is stored. The admin key comes from
``PERSONA_ADMIN_KEY`` or, when that is unset, is generated once into
``<data_dir>/admin.key`` (mode 0600) so that ``persona`` commands on the same
machine find it without any configuration. When ``PERSONA_ADMIN_KEY`` is set it is the
only admin key: every other admin key is revoked at start-up, so rotating the variable
and restarting locks the old key out.

Keys are listed, created and revoked per account; a revoked key answers 401 on its next
request. Rotation is: create a new key, then revoke the old one.

A working key's account is remembered for a couple of seconds (:class:`KeyCache`), because a
client stepping a session over REST sends hundreds of requests a second and the two lookups
were most of a step's cost in the API. Revoking through this process forgets the key at once;
another API process sharing the database notices within the cache's lifetime.
"""

from __future__ import annotations

import hashlib
import logging
import os
import secrets
import threading
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.errors import Conflict, NotFound, Unauthorized
from service.storage.models import Account, ApiKey, new_id, utcnow

log = logging.getLogger("persona.accounts")

ADMIN_ACCOUNT = "admin"
# Working keys per account: enough for one per machine or pipeline, and a bound on what a
# loop of POST /v1/me/keys can store.
MAX_ACTIVE_KEYS = 20


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def generate_key() -> str:
    return "pk_" + secrets.token_urlsafe(32)


def _store_key(db: Session, account: Account, key: str) -> ApiKey:
    row = ApiKey(id=new_id("key"), account_id=account.id, key_hash=hash_key(key), prefix=key[:10])
    db.add(row)
    return row


def ensure_admin(db: Session, admin_key: str | None, key_file: Path) -> str | None:
    """Make sure an admin account and key exist; return a newly generated key, if any."""
    admin = db.scalar(select(Account).where(Account.name == ADMIN_ACCOUNT))
    if admin is None:
        admin = Account(id=new_id("acc"), name=ADMIN_ACCOUNT, is_admin=True)
        db.add(admin)
        db.flush()
    if admin_key:
        _make_only_admin_key(db, admin, admin_key, key_file)
        return None
    if key_file.exists():
        existing = key_file.read_text().strip()
        if db.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(existing))) is not None:
            return None
    key = generate_key()
    _store_key(db, admin, key)
    key_file.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(key + "\n")
    return key


def _make_only_admin_key(db: Session, admin: Account, admin_key: str, key_file: Path) -> None:
    """The key from the environment works, and no other admin key does."""
    row = db.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(admin_key)))
    if row is None:
        row = _store_key(db, admin, admin_key)
        db.flush()
    else:
        # The operator named this key as the admin key: it works, whatever happened to it.
        row.account_id, row.revoked, row.revoked_at = admin.id, False, None
    admin_ids = select(Account.id).where(Account.is_admin.is_(True))
    others = db.scalars(
        select(ApiKey).where(
            ApiKey.account_id.in_(admin_ids), ApiKey.revoked.is_(False), ApiKey.id != row.id
        )
    ).all()
    for other in others:
        other.revoked, other.revoked_at = True, utcnow()
    if others:
        log.warning("accounts.admin_keys_revoked count=%d (PERSONA_ADMIN_KEY is set)", len(others))
    # A generated key left in the data directory no longer works; a stale file would only
    # make local ``persona`` commands fail with 401 instead of asking for a key.
    if key_file.exists() and key_file.read_text().strip() != admin_key:
        key_file.unlink()


def _account_of_hash(db: Session, key_hash: str) -> Account:
    row = db.scalar(select(ApiKey).where(ApiKey.key_hash == key_hash, ApiKey.revoked.is_(False)))
    if row is None:
        raise Unauthorized("unknown or revoked API key")
    account = db.get(Account, row.account_id)
    if account is None:
        raise Unauthorized("the key's account no longer exists")
    return account


def create_account(db: Session, name: str) -> tuple[Account, str]:
    if db.scalar(select(Account).where(Account.name == name)) is not None:
        raise Conflict(f"an account named {name!r} exists already")
    account = Account(id=new_id("acc"), name=name, is_admin=False)
    db.add(account)
    try:
        db.flush()
    except IntegrityError as exc:
        raise Conflict(f"an account named {name!r} exists already") from exc
    key = generate_key()
    _store_key(db, account, key)
    return account, key


def _account(db: Session, account_id: str) -> Account:
    account = db.get(Account, account_id)
    if account is None:
        raise NotFound(f"account {account_id} not found")
    return account


def create_key(db: Session, account_id: str) -> tuple[ApiKey, str]:
    """A new key for the account (shown once). Rotation: create, switch, revoke the old."""
    account = _account(db, account_id)
    active = db.scalar(
        select(func.count())
        .select_from(ApiKey)
        .where(ApiKey.account_id == account.id, ApiKey.revoked.is_(False))
    )
    if (active or 0) >= MAX_ACTIVE_KEYS:
        raise Conflict(
            f"account {account.id} already has {active} working keys (limit {MAX_ACTIVE_KEYS}); "
            "revoke one first (DELETE /v1/keys/{key_id})"
        )
    key = generate_key()
    return _store_key(db, account, key), key


def list_keys(db: Session, account_id: str) -> list[ApiKey]:
    """The account's keys, working and revoked, oldest first (never the keys themselves)."""
    account = _account(db, account_id)
    query = select(ApiKey).where(ApiKey.account_id == account.id)
    return list(db.scalars(query.order_by(ApiKey.created_at, ApiKey.id)))


def revoke_key(
    db: Session, actor: Account, key_id: str, *, env_admin_key: str | None = None
) -> ApiKey:
    """Revoke one of the actor's keys (the admin: anyone's). Revoking twice is a no-op.

    Refused (409): the key from ``PERSONA_ADMIN_KEY`` (it would come back at the next start;
    rotate it by changing the variable and restarting) and the admin's last working key
    (nobody could manage accounts any more).
    """
    row = db.get(ApiKey, key_id, with_for_update=True)
    if row is None or (row.account_id != actor.id and not actor.is_admin):
        raise NotFound(f"key {key_id} not found")
    if row.revoked:
        return row
    if env_admin_key and row.key_hash == hash_key(env_admin_key):
        raise Conflict(
            "this is the key from PERSONA_ADMIN_KEY; to rotate it, set a new value and restart"
        )
    owner = db.get(Account, row.account_id)
    if owner is not None and owner.is_admin:
        working = db.scalar(
            select(func.count())
            .select_from(ApiKey)
            .where(ApiKey.account_id == owner.id, ApiKey.revoked.is_(False))
        )
        if (working or 0) <= 1:
            raise Conflict("this is the admin's last working key; create another one first")
    row.revoked, row.revoked_at = True, utcnow()
    db.flush()
    log.info("accounts.key_revoked id=%s account=%s by=%s", row.id, row.account_id, actor.id)
    return row


def list_accounts(db: Session) -> list[Account]:
    return list(db.scalars(select(Account).order_by(Account.created_at)))


class KeyCache:
    """The accounts of recently authenticated keys, each for ``ttl_s`` seconds (0: off).

    Only working keys are remembered (an unknown key always reaches the database), at most
    ``max_entries`` of them, least recently used first out. :meth:`forget` is called when a
    key is revoked; it also bumps a generation so that a lookup which read the database
    *before* the revocation committed cannot put the key back afterwards.
    """

    def __init__(self, ttl_s: float, max_entries: int = 4096) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._entries: OrderedDict[str, tuple[float, Account]] = OrderedDict()
        self._generation = 0
        self._lock = threading.Lock()

    def cached(self, key: str | None) -> Account | None:
        """The key's account if it is remembered (raises 401 for no key at all)."""
        return self._lookup(key)[0]

    def _lookup(self, key: str | None) -> tuple[Account | None, str, int]:
        # (the cached account or None, the key's hash, the generation to remember it with)
        if not key:
            raise Unauthorized("missing API key: send 'Authorization: Bearer <key>'")
        key_hash = hash_key(key)
        now = time.monotonic()
        with self._lock:
            entry = self._entries.get(key_hash)
            if entry is not None and entry[0] > now:
                self._entries.move_to_end(key_hash)
                return entry[1], key_hash, self._generation
            if entry is not None:
                del self._entries[key_hash]
            return None, key_hash, self._generation

    def _remember(self, key_hash: str, account: Account, generation: int) -> None:
        if self.ttl_s <= 0:
            return
        with self._lock:
            if generation != self._generation:
                return  # a key was revoked while this one was being looked up
            self._entries[key_hash] = (time.monotonic() + self.ttl_s, account)
            self._entries.move_to_end(key_hash)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)

    def forget(self, key_hash: str) -> None:
        with self._lock:
            self._generation += 1
            self._entries.pop(key_hash, None)

    def authenticate(self, db_read: Any, key: str | None) -> Account:
        """:func:`authenticate`, from the cache when it can; ``db_read()`` opens a read."""
        account, key_hash, generation = self._lookup(key)
        if account is not None:
            return account
        with db_read() as db:
            account = _account_of_hash(db, key_hash)
        self._remember(key_hash, account, generation)
        return account
