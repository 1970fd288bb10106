"""Accounts and API keys.

A key is ``pk_<random>``; only its sha256 is stored. The admin key comes from
``PERSONA_ADMIN_KEY`` or, when that is unset, is generated once into
``<data_dir>/admin.key`` (mode 0600) so that ``persona`` commands on the same
machine find it without any configuration.
"""

from __future__ import annotations

import hashlib
import os
import secrets
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.errors import Conflict, NotFound, Unauthorized
from service.storage.models import Account, ApiKey, new_id

ADMIN_ACCOUNT = "admin"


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
        if db.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(admin_key))) is None:
            _store_key(db, admin, admin_key)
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


def authenticate(db: Session, key: str | None) -> Account:
    if not key:
        raise Unauthorized("missing API key: send 'Authorization: Bearer <key>'")
    row = db.scalar(
        select(ApiKey).where(ApiKey.key_hash == hash_key(key), ApiKey.revoked.is_(False))
    )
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


def create_key(db: Session, account_id: str) -> tuple[ApiKey, str]:
    account = db.get(Account, account_id)
    if account is None:
        raise NotFound(f"account {account_id} not found")
    key = generate_key()
    return _store_key(db, account, key), key


def list_accounts(db: Session) -> list[Account]:
    return list(db.scalars(select(Account).order_by(Account.created_at)))
